import math

import numpy as np
import pytest
from scipy.linalg import expm

from hoist_observers.cdo import Cdo, CdoParams, cdo_step_kernel, discrete_gain
from hoist_observers.design_model import TABLE2_DESIGN, DesignModel, DesignPlant

DT = 1e-3
G = 9.81


def run(d_h, a=((20.0, 0.1), (0.1, 20.0)), n=1500, u=(0.4, -0.3)):
    m = DesignModel.from_scenario_dict(TABLE2_DESIGN)
    plant = DesignPlant(m, DT, valve_bandwidth_hz=80.0)
    plant.set_disturbance(d_h=d_h, v_d=(0.5, 0.49))
    y = plant.reset()
    cdo = Cdo(m, CdoParams(a), DT)
    est = []
    for k in range(n):
        est.append(cdo.update(y))
        y = plant.step(np.asarray(u) * math.sin(9.0 * k * DT))
    return np.array(est)


@pytest.mark.parametrize('a', [((20.0, 0.1), (0.1, 20.0)), ((30.0, 6.0), (-2.0, 10.0))])
def test_error_decays_as_the_eigenvalues_of_minus_a_predict(a):
    d_h = np.array([-G + 2.0, -G - 1.5])
    est = run(d_h, a)
    err = est - d_h
    a = np.array(a)
    for tk in (0.02, 0.05, 0.1, 0.2):
        k = int(round(tk / DT))
        predicted = expm(-a * tk) @ err[0]
        assert np.linalg.norm(err[k] - predicted) < 0.02 * np.linalg.norm(predicted)


def test_converges_without_bias():
    d_h = np.array([-G + 0.7, -G - 0.4])
    est = run(d_h, n=2000, u=(0.0, 0.0))          # plant at rest: exact
    np.testing.assert_allclose(est[-1], d_h, rtol=1e-8)
    est = run(d_h, n=2500)
    np.testing.assert_allclose(est[-1], d_h, rtol=1e-4)


def test_discrete_gain_is_close_to_a():
    p = CdoParams()
    ad = discrete_gain(p, DT)
    np.testing.assert_allclose(ad, p.matrix, rtol=0.011, atol=1e-3)


def test_class_calls_the_kernel_and_starts_at_zero():
    m = DesignModel.from_scenario_dict(TABLE2_DESIGN)
    cdo = Cdo(m)
    state = np.zeros_like(cdo.state)
    out = np.zeros(2)
    rng = np.random.default_rng(2)
    for k in range(20):
        y = rng.normal(size=19) * 10.0
        a = cdo.update(y)
        cdo_step_kernel(state, cdo.kernel_params, y, out)
        np.testing.assert_array_equal(a, out)
        if k == 0:
            np.testing.assert_array_equal(a, [0.0, 0.0])


@pytest.mark.parametrize('a,words', [
    (((-20.0, 0.0), (0.0, 20.0)), 'Hurwitz'),
    (((1.0, 5.0), (5.0, 1.0)), 'Hurwitz'),
    (((1.0, 2.0), (0.1, 20.0)), 'diagonally dominant'),
    (((20.0, 0.1, 0.1),), '2x2'),
])
def test_invalid_gain_matrix_is_refused_with_the_rule(a, words):
    with pytest.raises(ValueError) as err:
        CdoParams(a)
    assert 'gain_matrix' in str(err.value) and words in str(err.value)


def test_flat_gain_matrix_is_read_row_by_row():
    assert CdoParams((20.0, 0.5, 0.1, 15.0)).gain_matrix == ((20.0, 0.5), (0.1, 15.0))
