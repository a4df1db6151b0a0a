"""The rig loop's timing statistics on a fake clock."""

import math

import numpy as np
import pytest

from hoist_plant.rig_stats import PENDING_MAX, RigStats, Series


class Clock:
    def __init__(self):
        self.t = 50.0

    def __call__(self):
        return self.t


def test_series_grows_and_reserves_without_losing_values():
    s = Series(np.int64)
    for i in range(3000):
        s.append(i)
    assert len(s) == 3000 and np.array_equal(s.since(0), np.arange(3000))
    s.reserve(10_000)
    assert np.array_equal(s.since(2990), np.arange(2990, 3000))
    s.append(7)
    assert s.since(3000).tolist() == [7]


def test_latency_counts_from_the_publication_and_lock_step_applies_nan():
    clock = Clock()
    st = RigStats(lockstep=False, warmup_samples=0, clock=clock)
    st.published(0, 50.0)
    st.command_in(0, 50.0004)
    age, lat = st.applied(0, 0, lockstep=False)
    assert age == 0 and lat == pytest.approx(0.0004)
    st.published(1, 50.001)
    age, lat = st.applied(1, 0, lockstep=False)      # its command did not come: age 1
    assert age == 1 and math.isnan(lat)
    st.command_in(5, 50.002)                         # never published: no latency
    st.published(2, 50.002)
    st.command_in(2, 50.0021)
    age, lat = st.applied(2, 2, lockstep=True)       # lock-step: a latency of no meaning
    assert age == 0 and math.isnan(lat)
    assert st.applied(3, None, lockstep=False)[0] == -1
    clock.t = 50.004
    out = st.summary(4, overruns=3)
    assert out['latency_n'] == 2 and out['ticks'] == 4 and out['overruns'] == 3
    assert out['latency_max_ms'] == pytest.approx(0.4)
    assert out['share_age_ge_1'] == pytest.approx(1 / 3)          # ages 0, 1, 0 (-1 left out)
    assert out['share_age_ge_2'] == 0.0 and out['max_age_samples'] == 1
    assert 'steps_per_s' not in out and 'step_publish_us' not in out   # no run start yet


def test_real_time_statistics_start_at_the_end_of_the_warm_up():
    clock = Clock()
    st = RigStats(lockstep=False, warmup_samples=2, clock=clock)
    for k in range(2):                              # lock-step warm-up: ages 5
        st.applied(k, k - 5, lockstep=True)
    st.begin_realtime()
    clock.t += 1.0
    for k in range(2, 12):
        st.published(k, clock.t)
        st.command_in(k, clock.t + 0.001)
        st.applied(k, k, lockstep=False)
    out = st.summary(12, overruns=0)
    assert out['ticks'] == 10 and out['max_age_samples'] == 0
    assert out['latency_p50_ms'] == pytest.approx(1.0)
    assert out['steps_per_s'] == pytest.approx(10.0)              # (12 - 2) samples in 1 s


def test_lock_step_profile_and_rate_from_the_first_command():
    clock = Clock()
    st = RigStats(lockstep=True, warmup_samples=0, clock=clock)
    st.t_run0 = clock.t
    st.step_s[:] = [0.001, 0.002, 0.003, 0.004]
    clock.t += 0.5
    out = st.summary(11, overruns=0)
    assert out['steps_per_s'] == pytest.approx(20.0)              # samples 1..10 in 0.5 s
    assert [out[k] for k in ('step_publish_us', 'step_wait_command_us', 'step_apply_us',
                             'step_backend_us')] == pytest.approx([100, 200, 300, 400])


def test_publications_whose_command_never_came_are_dropped_oldest_first():
    st = RigStats(lockstep=False, warmup_samples=0, clock=Clock())
    for k in range(PENDING_MAX + 1):
        st.published(k, float(k))
    assert len(st.t_pub) == PENDING_MAX // 2 + 1 and min(st.t_pub) == PENDING_MAX // 2
    st.forget_publication(PENDING_MAX)
    assert PENDING_MAX not in st.t_pub
