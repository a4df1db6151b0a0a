import math

import numpy as np
import pytest

from hoist_msgs_py.contract import RIG_MEASUREMENT
from hoist_observers.design_model import (TABLE2_DESIGN, DesignModel, DesignPlant,
                                          design_plant_kernel)

IDX = RIG_MEASUREMENT.index


def model(**over):
    d = dict(TABLE2_DESIGN)
    d.update(over)
    return DesignModel.from_scenario_dict(d)


def test_coefficients_follow_the_paper_with_the_notes_slip():
    m = model()
    assert m.theta1 == pytest.approx(1.88e-3 / 110.0)
    assert m.theta2 == pytest.approx(25000.0 / 110.0)
    assert m.theta3 == pytest.approx(1.5 / 110.0)            # (1 + sin gamma) / m, not 1 / m
    assert m.theta4 == pytest.approx(4 * 1.88e-3 * 6.9e8 / 0.38e-3)
    assert m.theta5 == pytest.approx(4 * 6.9e-13 * 6.9e8 / 0.38e-3)
    assert m.theta6 == pytest.approx(4 * 6.9e8 / 0.38e-3)


def test_theta_follows_the_wound_rope_and_sheave_velocity_the_drum_difference():
    m = model()
    y = np.zeros(len(RIG_MEASUREMENT.channels))
    y[IDX('drum_rope_position_1')] = 0.0
    y[IDX('drum_rope_position_2')] = 3.0
    th = m.theta(y)
    assert th[0] == pytest.approx(1.4e6 / 6.0 * 1.5)
    assert th[1] == pytest.approx(1.4e6 / 3.0 * 1.5)
    y[IDX('drum_rope_velocity_1')] = 0.51
    y[IDX('drum_rope_velocity_2')] = 0.49
    xpf = m.sheave_velocity(y)
    assert xpf[0] == pytest.approx(-0.01 / 1.5)
    assert xpf[1] == pytest.approx(0.01 / 1.5)
    assert xpf.sum() == pytest.approx(0.0)


def test_flow_voltage_map_is_7_and_its_inverse():
    m = model()
    # rated point: Q_r through the rated drop Delta p_r = p_s - P_L gives u_max
    assert m.flow_to_voltage(5e-4, 15e6 - 21e6) == pytest.approx(10.0)
    # the sign of the drop follows the sign of the flow
    assert m.flow_to_voltage(-5e-4, -(15e6 - 21e6)) == pytest.approx(-10.0)
    for q in (-3e-4, -1e-6, 2e-5, 4e-4):
        for p_l in (-5e6, 0.0, 1.5e6, 9e6):
            u = m.flow_to_voltage(q, p_l)
            assert m.voltage_to_flow(u, p_l) == pytest.approx(q, rel=1e-12)
    # a load pressure at the supply does not divide by zero
    assert math.isfinite(m.flow_to_voltage(1e-4, 15e6))


@pytest.mark.parametrize('key,value,rule', [
    ('piston_area_m2', 0.0, '> 0'), ('sin_gamma', 1.0, '[0, 1)'),
    ('leakage_m3_per_s_pa', -1e-13, '>= 0'), ('rope_ea_n', float('nan'), 'finite'),
])
def test_invalid_values_name_the_parameter(key, value, rule):
    with pytest.raises(ValueError) as err:
        model(**{key: value})
    assert key in str(err.value) and rule in str(err.value)


def test_missing_and_unknown_keys_are_named():
    d = dict(TABLE2_DESIGN)
    del d['stroke_m']
    with pytest.raises(ValueError, match='stroke_m'):
        DesignModel.from_scenario_dict(d)
    d = dict(TABLE2_DESIGN, rope_colour=1.0)
    with pytest.raises(ValueError, match='rope_colour'):
        DesignModel.from_scenario_dict(d)


def test_design_plant_rests_in_static_equilibrium():
    m = model(leakage_m3_per_s_pa=0.0)
    plant = DesignPlant(m, valve_bandwidth_hz=80.0, tension_n=981.0)
    y0 = plant.reset()
    for _ in range(500):
        y = plant.step(np.zeros(2))
    assert y[IDX('tension_1')] == pytest.approx(y0[IDX('tension_1')], abs=1e-6)
    assert abs(y[IDX('cylinder_velocity_1')]) < 1e-9
    # the load pressure carries the rope force (1 + sin gamma) and the moving mass's weight
    p_static = (981.0 * 1.5 + 110.0 * 9.81) / 1.88e-3
    assert y0[IDX('load_pressure_1')] == pytest.approx(p_static)


def test_design_plant_kernel_matches_its_class():
    m = model()
    a = DesignPlant(m, valve_bandwidth_hz=80.0, velocity_filter_hz=50.0)
    b = DesignPlant(m, valve_bandwidth_hz=80.0, velocity_filter_hz=50.0)
    a.reset()
    b.reset()
    y = np.zeros(len(RIG_MEASUREMENT.channels))
    truth = np.zeros(len(b.truth_buffer))
    for k in range(50):
        u = np.array([0.1 * math.sin(k), -0.05])
        ya = a.step(u)
        design_plant_kernel(b.state, b.params, b.noise[0], u, y, truth)
    np.testing.assert_array_equal(ya, y)


def test_design_plant_sinks_at_the_leakage_rate_with_closed_valves():
    m = model()
    plant = DesignPlant(m, valve_bandwidth_hz=80.0, tension_n=981.0)
    y0 = plant.reset()
    for _ in range(300):
        y = plant.step(np.zeros(2))
    v_leak = -m.leakage_m3_per_s_pa * y0[IDX('load_pressure_1')] / m.piston_area_m2
    assert y[IDX('cylinder_velocity_1')] == pytest.approx(v_leak, rel=0.1)


def test_the_design_keys_are_the_model_fields_once():
    import dataclasses
    import re
    from pathlib import Path

    from hoist_observers.design_model import DESIGN_RULES
    from hoist_observers.design_params import DESIGN_KEYS
    from hoist_msgs_py.scenario import load_scenario

    names = [f.name for f in dataclasses.fields(DesignModel)]
    assert [k.key for k in DESIGN_KEYS] == names
    assert all(k.rule in DESIGN_RULES and k.unit and k.description for k in DESIGN_KEYS)
    assert set(load_scenario().design) == set(names)
    # docs/nodes.md lists every key with its unit (and its rule where it is not > 0)
    doc = (Path(__file__).resolve().parents[2] / 'docs' / 'nodes.md').read_text()
    for k in DESIGN_KEYS:
        m = re.search(rf'\| `{k.key}` \| ([^|]*)\|', doc)
        assert m and m.group(1).strip().startswith(k.unit), k.key
        if k.rule != 'positive':
            assert DESIGN_RULES[k.rule][1].replace('in ', '') in m.group(1), k.key
