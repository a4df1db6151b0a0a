import math
from types import SimpleNamespace

import numpy as np
import pytest

from hoist_control.controllers import CONTROLLERS, make_controller
from hoist_experiments.offline import CHUNK, run_offline
from hoist_msgs_py.contract import (CDO_ESTIMATE, RIG_APPLIED, RIG_MEASUREMENT, TDO_ESTIMATE,
                                    VALVE_COMMAND, stamp_to_ns)
from hoist_observers.cdo import Cdo
from hoist_observers.design_model import (TABLE2_DESIGN, DesignModel, DesignPlant,
                                          design_plant_kernel)
from hoist_observers.tdo import Tdo

N = 2500


def design_plant(n=N):
    m = DesignModel.from_scenario_dict(TABLE2_DESIGN)
    plant = DesignPlant(m, 1e-3, valve_bandwidth_hz=80.0, velocity_filter_hz=50.0, n_steps=n)
    plant.set_disturbance(delta=(150.0, -60.0), d_h=(-9.81 + 0.5, -9.81 - 0.3),
                          v_d=(0.5, 0.4995))
    return m, plant


def lockstep(name, plant, m, n):
    """The step protocol of docs/architecture.md with the Python classes (as the nodes do)."""
    y = plant.reset()
    tdo, cdo, ctrl = Tdo(m), Cdo(m), make_controller(name, m)
    dl_prev = dh_prev = np.zeros(2)
    ys, us, dls, dhs = [], [], [], []
    for _ in range(n):
        dl, dh = tdo.update(y), cdo.update(y)
        u = ctrl.update(y, dl_prev, dh_prev)
        ys.append(y)
        us.append(u)
        dls.append(dl)
        dhs.append(dh)
        dl_prev, dh_prev = dl, dh
        y = plant.step(u)
    return map(np.array, (ys, us, dls, dhs))


SCEN = SimpleNamespace(design=TABLE2_DESIGN, dt_s=1e-3, seed=0, name='design')


@pytest.mark.parametrize('name', CONTROLLERS)
def test_compiled_loop_equals_the_python_classes_in_lock_step(name):
    m, plant = design_plant()
    rec = run_offline(SCEN, name, rig=plant, rig_kernel=design_plant_kernel)
    m, plant = design_plant()
    ys, us, dls, dhs = lockstep(name, plant, m, N)
    np.testing.assert_allclose(rec.series[RIG_MEASUREMENT.name].values, ys, rtol=1e-12,
                               atol=1e-9)
    np.testing.assert_allclose(rec.series[VALVE_COMMAND.name].values, us, rtol=1e-12,
                               atol=1e-12)
    np.testing.assert_allclose(rec.series[TDO_ESTIMATE.name].values, dls, rtol=1e-12,
                               atol=1e-9)
    np.testing.assert_allclose(rec.series[CDO_ESTIMATE.name].values, dhs, rtol=1e-12,
                               atol=1e-12)


def test_record_layout_and_progress():
    m, plant = design_plant()
    calls = []
    rec = run_offline(SCEN, 'mdobc', rig=plant, rig_kernel=design_plant_kernel,
                      progress=lambda k, n: calls.append((k, n)))
    assert calls[-1] == (N, N) and len(calls) == math.ceil(N / CHUNK)
    assert [k for k, _ in calls] == sorted(k for k, _ in calls)
    for topic in (RIG_MEASUREMENT, RIG_APPLIED, TDO_ESTIMATE, CDO_ESTIMATE, VALVE_COMMAND):
        series = rec.series[topic.name]
        assert series.values.shape == (N, len(topic.channels))
        assert series.stamps_ns[7] == stamp_to_ns(7, 1e-3)
    assert rec.channel(RIG_MEASUREMENT, 'sample_index')[:5].tolist() == [0, 1, 2, 3, 4]
    applied = rec.series[RIG_APPLIED.name].values
    np.testing.assert_array_equal(applied[:, :2], rec.series[VALVE_COMMAND.name].values)
    assert np.all(rec.channel(RIG_APPLIED, 'command_age_samples') == 0.0)
    assert np.all(np.isnan(rec.channel(RIG_APPLIED, 'command_latency_s')))
    assert np.all(rec.channel(RIG_APPLIED, 'safe_state') == 0.0)
    assert set(rec.meta['truth']) >= {'tension_1', 'delta_1', 'd_h1'}
    assert rec.meta['truth']['delta_1'][0] == 150.0


def test_controller_uses_the_estimates_of_the_previous_sample():
    m, plant = design_plant(300)
    rec = run_offline(SCEN, 'mdobc', rig=plant, rig_kernel=design_plant_kernel)
    ys = rec.series[RIG_MEASUREMENT.name].values
    dls = rec.series[TDO_ESTIMATE.name].values
    dhs = rec.series[CDO_ESTIMATE.name].values
    ctrl = make_controller('mdobc', m)
    for k in range(300):
        dl = dls[k - 1] if k else np.zeros(2)
        dh = dhs[k - 1] if k else np.zeros(2)
        np.testing.assert_array_equal(ctrl.update(ys[k], dl, dh),
                                      rec.series[VALVE_COMMAND.name].values[k])


def test_unknown_controller_is_refused():
    m, plant = design_plant(10)
    with pytest.raises(ValueError, match='unknown controller'):
        run_offline(SCEN, 'pid', rig=plant, rig_kernel=design_plant_kernel)


@pytest.fixture(scope='module')
def short_scenario():
    scenario = pytest.importorskip('hoist_msgs_py.scenario')
    pytest.importorskip('hoist_plant.rig')
    return scenario.load_scenario(scenario.packaged_scenario_path('short.yaml'))


def test_on_the_rig_model_the_loop_equals_the_rig_class_in_lock_step(short_scenario):
    from hoist_plant.rig import RigModel
    rec = run_offline(short_scenario, 'mdobc', seed=3)
    rig = RigModel(short_scenario, seed=3)
    m = DesignModel.from_scenario_dict(short_scenario.design)
    ys, us, dls, dhs = lockstep('mdobc', rig, m, rig.n_steps)
    np.testing.assert_allclose(rec.series[RIG_MEASUREMENT.name].values, ys, rtol=1e-9,
                               atol=1e-9)
    np.testing.assert_allclose(rec.series[VALVE_COMMAND.name].values, us, rtol=1e-9,
                               atol=1e-12)
    assert len(rec.series[RIG_MEASUREMENT.name]) == rig.n_steps
    assert rec.meta['seed'] == 3
    truth = rec.meta['truth']
    assert truth['tension_n'].shape == (rig.n_steps, 2)


def test_on_the_rig_model_every_controller_reduces_the_difference(short_scenario):
    from hoist_experiments.metrics import compute_metrics
    m = {name: compute_metrics(run_offline(short_scenario, name)) for name in CONTROLLERS}
    for name in CONTROLLERS[1:]:
        assert m[name].rmse_n < m['none'].rmse_n, name
        assert m[name].peak_n < m['none'].peak_n, name


@pytest.mark.parametrize('name', CONTROLLERS)
def test_compiled_loop_equals_the_node_objects_step_by_step(name):
    """run_offline == run_stepwise (StepSync + SafetySupervisor, as the nodes), bit for bit."""
    from hoist_experiments.offline import run_stepwise

    m, plant = design_plant()
    rec = run_offline(SCEN, name, rig=plant, rig_kernel=design_plant_kernel)
    m, plant = design_plant()
    ref = run_stepwise(SCEN, name, rig=plant)
    for topic in (RIG_MEASUREMENT, RIG_APPLIED, TDO_ESTIMATE, CDO_ESTIMATE, VALVE_COMMAND):
        a, b = rec.series[topic.name], ref.series[topic.name]
        assert np.array_equal(a.stamps_ns, b.stamps_ns), topic.name
        assert np.array_equal(a.values, b.values, equal_nan=True), topic.name


def test_the_rig_model_run_equals_the_node_objects_and_records_the_clamped_voltage():
    """On the rig model (short scenario): equal bit for bit; RIG_APPLIED is the clamp."""
    import hoist_msgs_py.scenario
    from hoist_experiments.offline import run_stepwise
    from hoist_msgs_py.scenario import packaged_scenario_path

    scenario = hoist_msgs_py.scenario.load_scenario(packaged_scenario_path('short.yaml'))
    rec = run_offline(scenario, 'mdobc', voltage_max_v=0.2)
    ref = run_stepwise(scenario, 'mdobc', voltage_max_v=0.2)
    for topic in (RIG_MEASUREMENT, RIG_APPLIED, TDO_ESTIMATE, CDO_ESTIMATE, VALVE_COMMAND):
        assert np.array_equal(rec.series[topic.name].values, ref.series[topic.name].values,
                              equal_nan=True), topic.name
    u = rec.series[VALVE_COMMAND.name].values
    applied = rec.series[RIG_APPLIED.name].values
    assert np.max(np.abs(u)) > 0.2                   # the clamp acted ...
    i = RIG_APPLIED.index('valve_voltage_1')
    assert np.array_equal(applied[:, i:i + 2], np.clip(u, -0.2, 0.2))   # ... and is recorded
