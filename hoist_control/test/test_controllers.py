import math

import numpy as np
import pytest

from hoist_control.controllers import (CONTROLLERS, S_I1, controller_step_kernel,
                                       make_controller)
from hoist_control.gains import GainError, Gains
from hoist_msgs_py.contract import RIG_MEASUREMENT
from hoist_observers.cdo import Cdo
from hoist_observers.design_model import TABLE2_DESIGN, DesignModel, DesignPlant
from hoist_observers.tdo import Tdo

IDX = RIG_MEASUREMENT.index
DT = 1e-3
N_Y = len(RIG_MEASUREMENT.channels)


@pytest.fixture(scope='module')
def design():
    return DesignModel.from_scenario_dict(TABLE2_DESIGN)


def closed_loop(design, name, n=3000, delta=(0.0, 0.0), d_h=None, gains=None,
                x_p0=(0.0, 0.0), v_d=(0.0, 0.0), df0=10.0):
    """Step protocol of docs/architecture.md on the design plant; return y[k] (n, N_Y)."""
    plant = DesignPlant(design, DT, valve_bandwidth_hz=80.0, velocity_filter_hz=50.0)
    plant.set_disturbance(delta=delta, d_h=d_h, v_d=v_d)
    plant.reset()
    plant.state[0] += df0
    plant.state[3], plant.state[9] = x_p0
    plant.state[17], plant.state[18] = x_p0
    y = plant.measure()
    tdo, cdo = Tdo(design, dt_s=DT), Cdo(design, dt_s=DT)
    ctrl = make_controller(name, design, gains, DT)
    dl_prev = dh_prev = np.zeros(2)
    ys = np.empty((n, N_Y))
    for k in range(n):
        ys[k] = y
        dl, dh = tdo.update(y), cdo.update(y)
        u = ctrl.update(y, dl_prev, dh_prev)
        assert np.all(np.abs(u) <= 10.0)
        dl_prev, dh_prev = dl, dh
        y = plant.step(u)
    return ys


def diff(ys):
    return ys[:, IDX('tension_1')] - ys[:, IDX('tension_2')]


def test_names_and_unknown_name(design):
    assert CONTROLLERS == ('none', 'pi', 'bc', 'tdo_bc', 'cdo_bc', 'mdobc')
    with pytest.raises(ValueError, match="'lqr'"):
        make_controller('lqr', design)


def test_none_holds_the_valves_at_zero(design):
    ctrl = make_controller('none', design)
    y = np.random.default_rng(0).normal(size=N_Y) * 1e3
    np.testing.assert_array_equal(ctrl.update(y, [1e4, 1e4], [50.0, 50.0]), [0.0, 0.0])


@pytest.mark.parametrize('name', CONTROLLERS[1:])
def test_output_is_saturated(design, name):
    ctrl = make_controller(name, design)
    y = np.zeros(N_Y)
    y[IDX('tension_1')], y[IDX('tension_2')] = 20000.0, 0.0
    y[IDX('load_pressure_1')] = y[IDX('load_pressure_2')] = 1.3e6
    for _ in range(100):
        u = ctrl.update(y, np.zeros(2), np.zeros(2))
    assert np.all(np.abs(u) <= 10.0) and np.abs(u).max() == 10.0


def test_stability_conditions_are_checked_when_built(design):
    bad = Gains(k3=(-1.0, 1.0))
    with pytest.raises(GainError, match='k_13 > 0'):
        make_controller('mdobc', design, bad)
    make_controller('pi', design, bad)                 # PI does not use them


@pytest.mark.parametrize('name', CONTROLLERS[1:])
def test_every_controller_removes_an_initial_difference(design, name):
    ys = closed_loop(design, name, n=2500, df0=20.0)
    d = diff(ys)
    assert abs(d[0]) == pytest.approx(20.0)
    assert np.abs(d[-500:]).max() < 0.2


def test_tdo_removes_what_bc_leaves_of_a_tension_disturbance(design):
    delta = (400.0, -400.0)
    bc = np.abs(diff(closed_loop(design, 'bc', delta=delta))[-500:]).mean()
    tdo_bc = np.abs(diff(closed_loop(design, 'tdo_bc', delta=delta))[-500:]).mean()
    cdo_bc = np.abs(diff(closed_loop(design, 'cdo_bc', delta=delta))[-500:]).mean()
    assert bc > 1.0                     # BC: steady error of about Delta / k_1 per rope
    assert tdo_bc < 0.01 * bc
    assert cdo_bc == pytest.approx(bc, rel=0.05)   # the CDO does not see Delta


def test_cdo_removes_what_bc_leaves_of_a_velocity_disturbance(design):
    d_h = (-9.81 + 1.0, -9.81 - 1.0)
    bc = np.abs(diff(closed_loop(design, 'bc', d_h=d_h))[-500:]).mean()
    cdo_bc = np.abs(diff(closed_loop(design, 'cdo_bc', d_h=d_h))[-500:]).mean()
    mdobc = np.abs(diff(closed_loop(design, 'mdobc', d_h=d_h))[-500:]).mean()
    assert bc > 1.0
    assert cdo_bc < 0.01 * bc
    assert mdobc < 0.01 * bc


@pytest.mark.parametrize('name', ['pi', 'bc', 'mdobc'])
def test_common_mode_is_centred_in_the_stroke(design, name):
    ys = closed_loop(design, name, n=6000, x_p0=(0.03, 0.03), df0=0.0)
    mean_xp = 0.5 * (ys[:, IDX('cylinder_position_1')] + ys[:, IDX('cylinder_position_2')])
    rate = Gains().centring_rate_per_s
    # first-order return to mid-stroke with the centring rate
    for t in (2.0, 4.0):
        k = int(t / DT)
        assert mean_xp[k] / mean_xp[0] == pytest.approx(math.exp(-rate * t), abs=0.05)


def test_pi_integral_is_a_time_integral_and_the_sample_sum_reading_is_unstable(design):
    ys = closed_loop(design, 'pi', n=3000, df0=20.0)
    assert np.abs(diff(ys)[-500:]).max() < 0.2
    # K_I * (sum of samples) = (K_I / T) * integral: 50 V/(N s) at 1 kHz
    raw_sum = Gains(ki_v_per_n_s=0.05 / DT)
    ys = closed_loop(design, 'pi', n=3000, df0=20.0, gains=raw_sum)
    assert not np.abs(diff(ys)[-500:]).max() < 1.0


def test_pi_anti_windup_holds_the_integrator_while_saturated(design):
    ctrl = make_controller('pi', design)
    y = np.zeros(N_Y)
    y[IDX('tension_1')], y[IDX('tension_2')] = 3000.0, 1000.0   # e_1 = -1000 N: u = -12 V
    y[IDX('load_pressure_1')] = y[IDX('load_pressure_2')] = 1.3e6
    for _ in range(2000):
        u = ctrl.update(y, np.zeros(2), np.zeros(2))
    assert u[0] == -10.0
    assert abs(ctrl.state[S_I1]) < 1e-9          # held: Kp e alone saturates
    y[IDX('tension_1')], y[IDX('tension_2')] = 2000.0, 2010.0   # error reverses
    u = ctrl.update(y, np.zeros(2), np.zeros(2))
    leak_v = design.flow_to_voltage(design.leakage_m3_per_s_pa * 1.3e6, 1.3e6)
    expected = 0.012 * 5.0 + 0.05 * 5.0 * DT + leak_v    # no wound-up integral to unwind
    assert u[0] == pytest.approx(expected, rel=1e-9)


@pytest.mark.parametrize('name', CONTROLLERS)
def test_estimates_are_used_only_by_the_controllers_that_own_them(design, name):
    rng = np.random.default_rng(3)
    y = rng.normal(size=N_Y)
    y[IDX('tension_1')], y[IDX('tension_2')] = 1010.0, 990.0
    y[IDX('load_pressure_1')] = y[IDX('load_pressure_2')] = 1.3e6
    y[IDX('drum_rope_position_1')] = y[IDX('drum_rope_position_2')] = 0.0
    base = make_controller(name, design).update(y, np.zeros(2), np.zeros(2))
    with_delta = make_controller(name, design).update(y, np.array([500.0, -500.0]), np.zeros(2))
    with_dh = make_controller(name, design).update(y, np.zeros(2), np.array([1.0, -1.0]))
    assert (not np.array_equal(base, with_delta)) == (name in ('tdo_bc', 'mdobc'))
    assert (not np.array_equal(base, with_dh)) == (name in ('cdo_bc', 'mdobc'))


def test_class_calls_the_kernel(design):
    ctrl = make_controller('mdobc', design)
    state = np.zeros_like(ctrl.state)
    out = np.zeros(2)
    rng = np.random.default_rng(4)
    for _ in range(20):
        y = rng.normal(size=N_Y)
        y[IDX('tension_1')] += 1000.0
        dl, dh = rng.normal(size=2), rng.normal(size=2)
        a = ctrl.update(y, dl, dh)
        controller_step_kernel(5, state, ctrl.kernel_params, y, dl, dh, out)
        np.testing.assert_array_equal(a, out)


def test_after_a_gap_the_pi_integral_spans_the_missed_samples(design):
    """n samples missed: the integral adds e * n * T, not e * T (docs/nodes.md, gaps)."""
    y = np.zeros(N_Y)
    y[IDX('tension_1')], y[IDX('tension_2')] = 1010.0, 990.0      # e_1 = -10 N, e_2 = +10 N
    dense, gap = make_controller('pi', design), make_controller('pi', design)
    for _ in range(4):
        dense.update(y, np.zeros(2), np.zeros(2))
    gap.update(y, np.zeros(2), np.zeros(2))
    u_gap = gap.update(y, np.zeros(2), np.zeros(2), samples=3)
    np.testing.assert_allclose(gap.state[S_I1:S_I1 + 2], dense.state[S_I1:S_I1 + 2], rtol=1e-12)
    np.testing.assert_allclose(gap.state[S_I1:S_I1 + 2], [-10 * 4 * DT, 10 * 4 * DT])
    np.testing.assert_allclose(u_gap, dense.update(y, np.zeros(2), np.zeros(2), samples=1)
                               - (dense.state[S_I1:S_I1 + 2] - gap.state[S_I1:S_I1 + 2])
                               * dense.gains.ki_v_per_n_s, rtol=1e-9)
    with pytest.raises(ValueError, match='samples since the previous update'):
        gap.update(y, np.zeros(2), np.zeros(2), samples=0)


def test_after_a_gap_the_acceleration_quotient_divides_by_the_time_it_spans(design):
    """Drums winding at constant acceleration: the same raw quotient with or without a gap."""
    from hoist_control.controllers import S_APF1

    def y_at(k):
        y = np.zeros(N_Y)
        y[IDX('tension_1')] = y[IDX('tension_2')] = 1000.0
        y[IDX('drum_rope_velocity_1')] = 0.5 * k * DT        # drum 1 ahead: the sheaves move
        return y

    dense, gap = make_controller('bc', design), make_controller('bc', design)
    dense.update(y_at(0), np.zeros(2), np.zeros(2))
    dense.update(y_at(1), np.zeros(2), np.zeros(2))
    gap.update(y_at(0), np.zeros(2), np.zeros(2))
    gap.update(y_at(3), np.zeros(2), np.zeros(2), samples=3)
    assert abs(dense.state[S_APF1]) > 0
    np.testing.assert_allclose(gap.state[S_APF1:S_APF1 + 2], dense.state[S_APF1:S_APF1 + 2],
                               rtol=1e-9)


def test_warm_up_of_each_core_leaves_its_state_and_outputs_as_they_were(design):
    """``warm_up`` (called when a node is built) runs the kernel on scratch arrays only."""
    plant = DesignPlant(design, DT, valve_bandwidth_hz=80.0, velocity_filter_hz=50.0)
    plant.reset()
    plant.state[0] += 10.0
    ys = []
    for _ in range(6):
        ys.append(plant.measure())
        plant.step(np.array([0.5, -0.5]))
    outputs = []
    for warm in (False, True):
        cores = [Tdo(design, dt_s=DT), Cdo(design, dt_s=DT), make_controller('mdobc', design,
                                                                             dt_s=DT)]
        out = []
        for k, y in enumerate(ys):
            if warm and k == 3:
                before = [c.state.copy() for c in cores]
                for c in cores:
                    c.warm_up()
                assert all(np.array_equal(b, c.state) for b, c in zip(before, cores))
            dl, dh = cores[0].update(y), cores[1].update(y)
            out.append(np.concatenate([dl, dh, cores[2].update(y, dl, dh)]))
        outputs.append(np.array(out))
    assert np.array_equal(outputs[0], outputs[1])
