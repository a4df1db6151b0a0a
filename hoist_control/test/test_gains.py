import numpy as np
import pytest

from hoist_control.gains import (DEFAULT_SCALE, GAIN_MARGIN, PAPER_K, STABLE_SCALE_LIMIT,
                                 GainError, Gains, check_stability_conditions,
                                 gains_from_parameters, gains_to_parameters,
                                 observer_parameters, paper_gains)
from hoist_control.tuning import bc_is_stable, stable_gain_scale
from hoist_observers.cdo import CdoParams
from hoist_observers.tdo import TdoParams
from hoist_observers.design_model import TABLE2_DESIGN, DesignModel

VALVE_HZ, VALVE_ZETA, VEL_HZ = 80.0, 0.7, 50.0


@pytest.fixture(scope='module')
def design():
    return DesignModel.from_scenario_dict(TABLE2_DESIGN)


def test_paper_gains_are_unstable_in_the_1ms_loop(design):
    assert not bc_is_stable(design, 1.0, VALVE_HZ, VALVE_ZETA, VEL_HZ)
    # even without any valve lag: k_11 T = 3 > 2
    assert not bc_is_stable(design, 1.0, 0.0, VALVE_ZETA, 0.0)


def test_the_default_set_is_the_documented_procedure(design):
    limit = stable_gain_scale(design, VALVE_HZ, VALVE_ZETA, VEL_HZ, rope_wound_m=(0.0, 4.5))
    assert limit == pytest.approx(STABLE_SCALE_LIMIT)
    assert DEFAULT_SCALE == pytest.approx(limit / GAIN_MARGIN)
    g = Gains()
    assert g.k1 == pytest.approx((PAPER_K[0] * DEFAULT_SCALE,) * 2)
    assert g.k2 == pytest.approx((PAPER_K[1] * DEFAULT_SCALE,) * 2)
    assert g.k3 == pytest.approx((PAPER_K[2] * DEFAULT_SCALE,) * 2)
    # stable at the default and at the limit, at both ends of the rope; unstable just above
    for wound in (0.0, 4.5):
        assert bc_is_stable(design, DEFAULT_SCALE, VALVE_HZ, VALVE_ZETA, VEL_HZ,
                            rope_wound_m=wound)
        assert bc_is_stable(design, limit, VALVE_HZ, VALVE_ZETA, VEL_HZ, rope_wound_m=wound)
    assert not bc_is_stable(design, 1.5 * limit, VALVE_HZ, VALVE_ZETA, VEL_HZ)


def test_paper_gains_meet_the_continuous_conditions_after_19():
    check_stability_conditions(paper_gains())
    check_stability_conditions(Gains())


@pytest.mark.parametrize('kwargs,words', [
    (dict(k2=(70.0, -1.0)), 'k_22 > 0'),
    (dict(k1=(0.0, 100.0)), 'k_11 > 0'),
    (dict(k2=(0.001, 0.001)), 'k_d11 > 1/(4 k_12)'),
    (dict(tdo=TdoParams((0.1, 100.0)), k1=(1e-3, 1e-3)), '1/lambda_1 > 1/(4 k_11)'),
    (dict(cdo=CdoParams(((20.0, 0.0005), (0.0005, 0.001)))), 'k_d22 > 1/(4 k_22)'),
])
def test_broken_conditions_are_named(kwargs, words):
    with pytest.raises(GainError) as err:
        check_stability_conditions(Gains(**kwargs))
    assert words in str(err.value)


def test_nonsymmetric_coupling_needs_a_positive_symmetric_part():
    # k_dii large enough (and A diagonally dominant, -A Hurwitz, as the CDO requires), but
    # A + A^T indefinite: the cross terms of (44) do not cancel
    g = Gains(cdo=CdoParams(((20.0, 19.9), (0.99, 1.0))))
    with pytest.raises(GainError, match='lambda_min'):
        check_stability_conditions(g)


@pytest.mark.parametrize('kwargs,name', [
    (dict(k1=(1.0, 2.0, 3.0)), 'k1'), (dict(kp_v_per_n=-0.1), 'kp_v_per_n'),
    (dict(centring_rate_per_s=0.0), 'centring_rate_per_s'),
    (dict(accel_filter_s=float('nan')), 'accel_filter_s'),
    (dict(cdo=((1.0, 2.0),)), 'cdo_gain_matrix'),
    (dict(cdo=((1.0, 2.0), (0.1, 20.0))), 'cdo_gain_matrix'),
    (dict(tdo=(0.1, -1.0)), 'lambda_s'),
])
def test_bad_gain_values_are_named(kwargs, name):
    with pytest.raises(GainError, match=name):
        Gains(**kwargs)


def test_scaled_scales_only_the_backstepping_gains():
    g = Gains().scaled(0.5)
    assert g.k1 == (1500.0, 1500.0) and g.k3 == (600.0, 600.0)
    assert g.kp_v_per_n == Gains().kp_v_per_n
    assert np.all(np.isfinite(g.k2))


def test_the_procedure_on_the_default_scenario_gives_the_same_limit():
    scenario = pytest.importorskip('hoist_msgs_py.scenario')
    s = scenario.load_scenario()
    design = DesignModel.from_scenario_dict(s.design)
    wound = (0.0, s.profile.hoist_height_m)
    limit = stable_gain_scale(design, s.valve.bandwidth_hz, s.valve.damping_ratio,
                              s.sensors.velocity_filter_hz, s.dt_s, rope_wound_m=wound)
    assert limit == pytest.approx(STABLE_SCALE_LIMIT), (
        'the default scenario changed the valve or sensor dynamics: re-run the procedure and '
        'update gains.STABLE_SCALE_LIMIT and docs/controllers.md')


def test_gains_hold_the_observer_parameter_objects():
    tdo, cdo = TdoParams((0.08, 0.12)), CdoParams(((25.0, 0.2), (0.1, 18.0)))
    g = Gains(tdo=tdo, cdo=cdo)
    assert g.tdo is tdo and g.cdo is cdo
    assert g.lambda_s == (0.08, 0.12) and g.cdo_gain_matrix == ((25.0, 0.2), (0.1, 18.0))
    assert Gains(tdo=(0.08, 0.12)).tdo == tdo and Gains(cdo=(25.0, 0.2, 0.1, 18.0)).cdo == cdo
    assert Gains().tdo == TdoParams() and Gains().cdo == CdoParams()


def test_flat_parameters_round_trip_and_feed_the_observer_nodes():
    g = Gains(k1=(120.0, 130.0), tdo=TdoParams((0.08, 0.12)),
              cdo=CdoParams(((25.0, 0.2), (0.1, 18.0))))
    flat = gains_to_parameters(g)
    assert flat['k1'] == [120.0, 130.0] and flat['lambda_s'] == [0.08, 0.12]
    assert flat['cdo_gain_matrix'] == [25.0, 0.2, 0.1, 18.0]
    assert gains_from_parameters(flat) == g
    assert observer_parameters(g) == {'tdo': {'lambda_s': [0.08, 0.12]},
                                      'cdo': {'gain_matrix': [25.0, 0.2, 0.1, 18.0]}}
    with pytest.raises(GainError, match='unknown gains k4'):
        gains_from_parameters({'k4': 1.0})
