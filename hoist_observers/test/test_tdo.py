import math

import numpy as np
import pytest

from hoist_observers.design_model import TABLE2_DESIGN, DesignModel, DesignPlant
from hoist_observers.tdo import Tdo, TdoParams, tdo_step_kernel

DT = 1e-3


def run(delta, lam=(0.1, 0.1), n=1500, v_d=(0.0, 0.0), u=(0.0, 0.0), valve_hz=80.0):
    m = DesignModel.from_scenario_dict(TABLE2_DESIGN)
    plant = DesignPlant(m, DT, valve_bandwidth_hz=valve_hz)
    plant.set_disturbance(delta=delta, v_d=v_d)
    y = plant.reset()
    tdo = Tdo(m, TdoParams(lam), DT)
    est = []
    for k in range(n):
        est.append(tdo.update(y))
        y = plant.step(np.asarray(u) * math.sin(7.0 * k * DT))
    return np.array(est)


def test_error_decays_as_exp_minus_t_over_lambda():
    delta = np.array([300.0, -120.0])
    lam = (0.1, 0.05)
    est = run(delta, lam, u=(0.5, -0.3), v_d=(0.5, 0.49))
    err = est - delta
    t = np.arange(est.shape[0]) * DT
    for i in range(2):
        for tk in (0.5 * lam[i], lam[i], 2 * lam[i], 3 * lam[i]):
            k = int(round(tk / DT))
            expected = math.exp(-t[k] / lam[i])
            assert err[k, i] / err[0, i] == pytest.approx(expected, rel=0.02)


def test_converges_without_bias():
    delta = np.array([250.0, -80.0])
    est = run(delta, n=2000)                       # plant at rest: exact
    np.testing.assert_allclose(est[-1], delta, rtol=1e-8)
    # moving plant (winding drums, valves driven): only the trapezoid residual remains
    est = run(delta, n=2500, u=(0.5, -0.3), v_d=(0.5, 0.49))
    np.testing.assert_allclose(est[-1], delta, rtol=5e-4)
    # no disturbance, moving plant: the estimate stays at zero
    est0 = run(np.zeros(2), n=1000, u=(0.5, -0.3), v_d=(0.5, 0.49))
    assert np.abs(est0).max() < 1e-3 * 250.0


def test_first_sample_starts_at_zero_and_reset_restarts():
    m = DesignModel.from_scenario_dict(TABLE2_DESIGN)
    plant = DesignPlant(m)
    plant.set_disturbance(delta=(100.0, 0.0))
    y = plant.reset()
    tdo = Tdo(m)
    np.testing.assert_array_equal(tdo.update(y), [0.0, 0.0])
    for _ in range(100):
        y = plant.step(np.zeros(2))
        last = tdo.update(y)
    assert last[0] > 10.0
    tdo.reset()
    np.testing.assert_array_equal(tdo.update(y), [0.0, 0.0])


def test_class_calls_the_kernel():
    m = DesignModel.from_scenario_dict(TABLE2_DESIGN)
    tdo = Tdo(m)
    state = np.zeros_like(tdo.state)
    out = np.zeros(2)
    rng = np.random.default_rng(1)
    for _ in range(20):
        y = rng.normal(size=19) * 100.0
        a = tdo.update(y)
        tdo_step_kernel(state, tdo.kernel_params, y, out)
        np.testing.assert_array_equal(a, out)


@pytest.mark.parametrize('lam,name', [((0.0, 0.1), 'lambda_s[0]'),
                                      ((0.1, -1.0), 'lambda_s[1]'),
                                      ((0.1, float('inf')), 'lambda_s[1]')])
def test_invalid_lambda_is_named(lam, name):
    with pytest.raises(ValueError) as err:
        TdoParams(lam)
    assert name in str(err.value) and '> 0' in str(err.value)


def test_bad_measurement_shape_is_refused():
    m = DesignModel.from_scenario_dict(TABLE2_DESIGN)
    with pytest.raises(ValueError, match='shape'):
        Tdo(m).update(np.zeros(3))
