import math

import numpy as np
import pytest

from hoist_msgs_py.contract import HoistPhase
from hoist_plant.profile import HoistProfile, profile_phase, profile_velocity
from hoist_msgs_py.scenario import load_scenario


@pytest.fixture(scope='module')
def prof():
    return HoistProfile(load_scenario().profile)


def test_duration_and_steps(prof):
    assert 25.0 <= prof.duration_s <= 35.0
    assert prof.n_steps(1e-3) == round(prof.duration_s * 1000)
    assert prof.n_steps(1e-3) * 1e-3 >= prof.duration_s - 1e-12


def test_reaches_hoisting_height_and_returns(prof):
    iv = prof.phase_intervals()
    t_top = iv[1][2]
    assert prof.position_m(t_top) == pytest.approx(4.5, abs=1e-12)
    # integrate the compiled velocity numerically as a check of position_m
    t = np.arange(0.0, prof.duration_s, 1e-4)
    v = np.array([prof.velocity_mps(ti) for ti in t])
    h = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * 1e-4)])
    assert h.max() == pytest.approx(4.5, abs=1e-3)
    assert abs(h[-1]) < 1e-3
    assert prof.position_m(prof.duration_s) == pytest.approx(0.0, abs=1e-12)


def test_phases_in_order_and_contiguous(prof):
    iv = prof.phase_intervals()
    assert [p for p, _, _ in iv] == [HoistPhase.IDLE, HoistPhase.HOIST, HoistPhase.STOP,
                                     HoistPhase.LOWER, HoistPhase.IDLE]
    for (_, _, e), (_, s, _) in zip(iv[:-1], iv[1:]):
        assert e == s
    assert iv[-1][2] == pytest.approx(prof.duration_s)
    for ph, s, e in iv:
        mid = 0.5 * (s + e)
        assert prof.phase(mid) == ph
        assert int(profile_phase(mid, prof.packed)) == int(ph)
    # velocity sign per phase
    assert prof.velocity_mps(0.5 * (iv[1][1] + iv[1][2])) > 0
    assert prof.velocity_mps(0.5 * (iv[3][1] + iv[3][2])) < 0
    assert prof.velocity_mps(0.5 * (iv[2][1] + iv[2][2])) == 0.0
    assert prof.velocity_mps(prof.duration_s + 5.0) == 0.0


def test_velocity_and_acceleration_continuous(prof):
    p = prof.params
    dt = 1e-4
    t = np.arange(0.0, prof.duration_s + 1.0, dt)
    v = np.array([profile_velocity(ti, prof.packed) for ti in t])
    assert np.max(np.abs(np.diff(v))) < prof.peak_acceleration_mps2 * dt * 1.01
    a = np.diff(v) / dt
    # acceleration continuous: its jumps are of order jerk * dt
    jerk = math.pi ** 2 * p.peak_speed_mps / (2 * p.accel_time_s ** 2)
    assert np.max(np.abs(np.diff(a))) < jerk * dt * 1.5
    assert np.max(np.abs(v)) == pytest.approx(p.peak_speed_mps)
    assert prof.peak_speed_mps == p.peak_speed_mps
    assert np.max(np.abs(a)) == pytest.approx(prof.peak_acceleration_mps2, rel=1e-3)


def test_short_height_lowers_the_peak_speed():
    s = load_scenario(overrides={'profile.hoist_height_m': 0.3})
    prof = HoistProfile(s.profile)
    assert prof.peak_speed_mps == pytest.approx(0.3 / s.profile.accel_time_s)
    assert prof.constant_speed_s == pytest.approx(0.0, abs=1e-12)
    assert prof.position_m(prof.phase_intervals()[1][2]) == pytest.approx(0.3)
