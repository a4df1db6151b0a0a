"""Unit tests of the rig-side safety supervisor (fake wall clock, no ROS)."""

import math

import numpy as np
import pytest

from hoist_msgs_py.contract import RIG_MEASUREMENT
from hoist_plant.safety import (SafetyConfigError, SafetyLimits, SafetySupervisor,
                                clamp_command, limit_violation)


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def y_ok() -> np.ndarray:
    y = np.zeros(len(RIG_MEASUREMENT.channels))
    y[RIG_MEASUREMENT.index('tension_1')] = 981.0
    y[RIG_MEASUREMENT.index('tension_2')] = 981.0
    for n in ('chamber_pressure_1a', 'chamber_pressure_1b', 'chamber_pressure_2a',
              'chamber_pressure_2b'):
        y[RIG_MEASUREMENT.index(n)] = 5e6
    return y


@pytest.fixture
def sup():
    clock = FakeClock()
    s = SafetySupervisor(SafetyLimits(command_timeout_s=0.020), clock)
    s.clock = clock
    return s


def test_clamp_to_voltage_limit():
    u, clamped = clamp_command([12.0, -30.0], 10.0)
    assert u.tolist() == [10.0, -10.0] and clamped
    u, clamped = clamp_command([3.0, -4.0], 10.0)
    assert u.tolist() == [3.0, -4.0] and not clamped
    with pytest.raises(ValueError):
        clamp_command([math.nan, 0.0], 10.0)


def test_command_is_clamped_and_counted(sup):
    assert sup.command([25.0, -0.5], 0)
    assert sup.output().tolist() == [10.0, -0.5]
    assert sup.counters.clamped == 1


@pytest.mark.parametrize('bad', [[math.nan, 1.0], [1.0, math.inf], [-math.inf, math.nan]])
def test_nonfinite_rejected_counted_never_applied(sup, bad):
    assert sup.command([1.0, 2.0], 0)
    assert not sup.command(bad, 1)
    assert sup.counters.rejected_nonfinite == 1
    out = sup.output()
    assert np.all(np.isfinite(out)) and out.tolist() == [1.0, 2.0]
    assert sup.command_stamp == 0              # the rejected one is not the newest command


def test_nonfinite_does_not_feed_watchdog(sup):
    sup.command([1.0, 1.0], 0)
    for j in range(1, 5):
        sup.clock.t += 0.006
        sup.command([math.nan, 0.0], j)
    assert sup.check_watchdog()
    assert sup.fault_kind == 'watchdog'


def test_watchdog_not_armed_before_first_command(sup):
    sup.clock.t += 10.0
    assert not sup.check_watchdog()
    assert not sup.armed


def test_watchdog_fires_after_timeout_and_latches(sup):
    sup.command([2.0, 3.0], 0)
    sup.clock.t += 0.019
    assert not sup.check_watchdog()
    sup.command([2.0, 3.0], 1)
    sup.clock.t += 0.0201
    assert sup.check_watchdog()
    assert sup.faulted and 'watchdog' in sup.fault_reason
    assert sup.output().tolist() == [0.0, 0.0]
    # Fresh commands do not clear a latched fault.
    sup.command([5.0, 5.0], 2)
    assert sup.faulted and sup.output().tolist() == [0.0, 0.0]


def test_stale_stamp_does_not_feed_watchdog(sup):
    sup.command([1.0, 1.0], 5)
    sup.clock.t += 0.015
    assert not sup.command([1.0, 1.0], 5)      # same stamp again: not fresh
    assert sup.counters.stale == 1
    sup.clock.t += 0.010
    assert sup.check_watchdog()


def test_watchdog_deadline(sup):
    assert sup.watchdog_deadline() is None
    sup.command([0.0, 0.0], 0)
    assert sup.watchdog_deadline() == pytest.approx(100.020)


def test_reset_clears_and_rearms_with_next_command(sup):
    sup.command([1.0, 1.0], 0)
    sup.clock.t += 1.0
    assert sup.check_watchdog()
    ok, msg = sup.reset()
    assert ok and 'cleared' in msg
    assert not sup.faulted
    assert sup.output().tolist() == [0.0, 0.0]     # 0 V until a fresh command
    sup.clock.t += 1.0
    assert not sup.check_watchdog()                # disarmed until the next command
    assert sup.command([4.0, 4.0], 0)              # the same sample may be commanded again
    assert sup.output().tolist() == [4.0, 4.0]
    sup.clock.t += 0.021
    assert sup.check_watchdog()


def test_reset_without_fault(sup):
    ok, msg = sup.reset()
    assert ok and msg == 'no fault latched'


def test_estop_latches_at_once(sup):
    sup.command([6.0, -6.0], 0)
    sup.estop()
    assert sup.faulted and sup.fault_kind == 'estop'
    assert sup.output().tolist() == [0.0, 0.0]
    assert sup.counters.faults == {'estop': 1}
    assert sup.reset()[0]


@pytest.mark.parametrize('channel,value,word', [
    ('tension_1', 7000.0, 'tension_1'),
    ('tension_2', -7000.0, 'tension_2'),
    ('chamber_pressure_2b', 20e6, 'chamber_pressure_2b'),
    ('load_pressure_1', -17e6, 'load_pressure_1'),
    ('cylinder_position_2', 0.3, 'cylinder_position_2'),
])
def test_limits(sup, channel, value, word):
    y = y_ok()
    assert not sup.check_measurement(y)
    y[RIG_MEASUREMENT.index(channel)] = value
    assert sup.check_measurement(y)
    assert sup.fault_kind == 'limit' and word in sup.fault_reason


def test_tension_difference_limit(sup):
    y = y_ok()
    y[RIG_MEASUREMENT.index('tension_1')] = 981.0 + 3000.0
    assert sup.check_measurement(y)
    assert 'tension difference' in sup.fault_reason


def test_nonfinite_measurement_is_a_fault(sup):
    y = y_ok()
    y[RIG_MEASUREMENT.index('tension_2')] = math.nan
    assert sup.check_measurement(y)
    assert 'tension_2' in sup.fault_reason


def test_reset_refused_while_beyond_limit(sup):
    y = y_ok()
    y[RIG_MEASUREMENT.index('cylinder_position_1')] = 0.5
    sup.check_measurement(y)
    ok, msg = sup.reset()
    assert not ok and 'cylinder_position_1' in msg and sup.faulted
    sup.check_measurement(y_ok())
    assert sup.faulted                              # back in range: still latched
    assert sup.reset()[0] and not sup.faulted


def test_first_fault_reason_kept(sup):
    sup.estop()
    y = y_ok()
    y[0] = 1e5
    sup.check_measurement(y)
    assert sup.fault_kind == 'estop'


@pytest.mark.parametrize('name', ['voltage_max_v', 'command_timeout_s', 'tension_max_n',
                                  'tension_difference_max_n', 'pressure_max_pa',
                                  'stroke_max_m'])
@pytest.mark.parametrize('value', [0.0, -1.0, math.nan, math.inf])
def test_bad_limits_named(name, value):
    with pytest.raises(SafetyConfigError, match=name):
        SafetyLimits(**{name: value})


def test_limit_violation_none_for_nominal():
    assert limit_violation(y_ok(), SafetyLimits()) is None


def test_set_timeout_and_back(sup):
    sup.command([1.0, 1.0], 0)
    sup.set_timeout(1.0)
    sup.clock.t += 0.5
    assert not sup.check_watchdog()
    sup.set_timeout(None)                           # re-armed now with 20 ms
    assert sup.timeout_s == 0.020
    sup.clock.t += 0.015
    assert not sup.check_watchdog()
    sup.clock.t += 0.010
    assert sup.check_watchdog()
    with pytest.raises(SafetyConfigError):
        sup.set_timeout(0.0)


def windowed() -> SafetySupervisor:
    clock = FakeClock()
    s = SafetySupervisor(SafetyLimits(command_timeout_s=0.020), clock, max_lag_samples=20)
    s.clock = clock
    return s


@pytest.mark.parametrize('ahead', [1, 10_000, 28 * 3600 * 1000, 2 ** 31 * 1000])
def test_a_command_from_the_future_is_refused_and_does_not_lock_out_later_ones(ahead):
    s = windowed()
    assert s.command([1.0, 1.0], 100, now_k=100)
    assert not s.command([5.0, 5.0], 100 + ahead, now_k=100)
    assert s.counters.future == 1 and s.command_stamp == 100
    np.testing.assert_array_equal(s.output(), [1.0, 1.0])      # never applied
    s.clock.t += 0.001
    assert s.command([2.0, 2.0], 101, now_k=101)               # the controller goes on
    s.clock.t += 0.015
    assert not s.check_watchdog()


def test_a_command_older_than_the_window_is_stale_even_after_a_reset():
    s = windowed()
    assert s.command([1.0, 1.0], 500, now_k=500)
    s.estop()
    assert s.reset()[0]
    assert not s.command([3.0, 3.0], 479, now_k=500)           # 21 samples old
    assert s.counters.stale == 1 and s.command_stamp is None
    assert s.command([3.0, 3.0], 480, now_k=500)               # 20: inside the window
    assert s.counters.future == 0


def test_without_the_rigs_sample_only_the_order_is_checked(sup):
    assert sup.command([1.0, 1.0], 10 ** 12)
    assert not sup.command([1.0, 1.0], 5)
    assert sup.counters.stale == 1 and sup.counters.future == 0


@pytest.mark.parametrize('bad', [-1, 1.5, '3'])
def test_bad_window_named(bad):
    with pytest.raises(SafetyConfigError, match='max_lag_samples'):
        SafetySupervisor(SafetyLimits(), FakeClock(), max_lag_samples=bad)
