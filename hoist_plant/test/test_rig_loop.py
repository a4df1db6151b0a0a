"""The rig loop without rclpy: a fake clock, fake publishers, a fake backend.

The behaviour checked is the one the rig's system tests (tests/test_graph_rig.py,
tests/test_graph_rig_node.py) check through DDS: lock-step order of the records, clamping,
the watchdog latching at sample k until a reset, e-stop and exit_on_fault, real-time ages and
the watchdog, the start conditions, the profile length learnt at open, backend errors.
"""

import math
import re
import subprocess
import sys

import numpy as np
import pytest

from hoist_msgs_py.contract import RIG_APPLIED, RIG_MEASUREMENT
from hoist_plant.backend import RigBackend, RigBackendError
from hoist_plant.rig_loop import (EXIT_BACKEND_ERROR, EXIT_FAULT, EXIT_OK, EXIT_START_TIMEOUT,
                                  RESET_WAITING, _TICK_OF, RigLoop, RigLoopParams)
from hoist_plant.rig_states import RigState, RigTransitionError
from hoist_plant.safety import SafetyLimits

A_V1 = RIG_APPLIED.index('valve_voltage_1')
A_AGE = RIG_APPLIED.index('command_age_samples')
A_LAT = RIG_APPLIED.index('command_latency_s')
A_SAFE = RIG_APPLIED.index('safe_state')
Y_K = RIG_MEASUREMENT.index('sample_index')


class Backend(RigBackend):
    def __init__(self, n_steps=20, fail_at=None):
        self.dt_s = 1e-3
        self.n_steps = None                   # learnt at open(), as from a UDP target
        self._n = n_steps
        self.k = 0
        self.opens = self.closes = 0
        self.fail_at = fail_at
        self.applied = []

    def _y(self):
        y = np.zeros(len(RIG_MEASUREMENT.channels))
        y[Y_K] = self.k
        return y

    def open(self):
        self.opens += 1
        self.n_steps = self._n
        return self._y()

    def step(self, u_v):
        if self.fail_at is not None and self.k == self.fail_at:
            raise RigBackendError('target did not answer')
        self.applied.append(np.array(u_v))
        self.k += 1
        return self._y()

    def close(self):
        self.closes += 1


class Log:
    """An rclpy-like logger that keeps (level, text, fake time)."""

    def __init__(self, world):
        self.world = world
        self.lines = []

    def info(self, msg):
        self.lines.append(('info', msg, self.world.t))

    def warning(self, msg):
        self.lines.append(('warning', msg, self.world.t))

    def error(self, msg):
        self.lines.append(('error', msg, self.world.t))

    def warnings(self, word='valve commands'):
        return [(t, m) for lvl, m, t in self.lines if lvl == 'warning' and word in m]


class World:
    """The loop with a fake wall clock, and what it published."""

    def __init__(self, backend=None, connections=(1, 1), **params):
        self.t = 100.0
        self.y = []
        self.clock_k = []
        self.applied = []
        self.status = []
        self.backend = backend or Backend()
        base = dict(limits=SafetyLimits(command_timeout_s=0.02), exit_at_end=True,
                    exit_linger_s=0.05, diagnostics_period_s=0.1,
                    start_measurement_subscribers=1, start_command_publishers=1)
        base.update(params)
        self.conn = list(connections)
        self.log = Log(self)
        self.loop = RigLoop(self.backend, RigLoopParams(**base), lambda: self.t,
                            self.publish_sample, self.publish_applied, self.report,
                            lambda: tuple(self.conn), log=self.log)

    def publish_sample(self, k, y, with_clock):
        assert y[Y_K] == k
        self.y.append(k)
        if with_clock:
            self.clock_k.append(k)

    def publish_applied(self, k, values):
        self.applied.append((k, np.array(values)))

    def report(self, level, message, values, k):
        self.status.append((level, message, values))

    def advance(self, s, tick=True):
        self.t += s
        if tick:
            self.loop.tick()

    def run_realtime(self, until_t=200.0):
        """Start; answer each newest y[k] with 1 V 0.2 ms later, tick every 1 ms, until the
        loop exits (or the fake clock reaches ``until_t``)."""
        self.advance(0.0005)
        while self.loop.exit_code is None and self.t < until_t:
            self.t += 0.0002
            self.loop.command([1.0, 1.0], self.y[-1])
            self.advance(0.0008)

    def run_lockstep(self, policy, n_ticks=1000):
        """Tick; answer every new y[k] with policy(k) (None: no answer)."""
        answered = set()
        for _ in range(n_ticks):
            if self.loop.exit_code is not None:
                return self.loop.exit_code
            self.advance(0.001)
            while self.y and self.y[-1] not in answered:
                k = self.y[-1]
                answered.add(k)
                u = policy(k)
                if u is not None:
                    self.t += 0.0002
                    self.loop.command(u, k)
        return self.loop.exit_code


def test_lockstep_steps_on_each_command_clamps_and_ends_after_the_linger():
    w = World()
    assert w.loop.n_steps is None
    rc = w.run_lockstep(lambda k: [25.0, -3.0])
    assert rc == EXIT_OK and w.backend.opens == 1 and w.backend.closes >= 1
    assert w.loop.n_steps == 20 and w.loop.k == 20
    assert w.y == list(range(20)) and w.clock_k == list(range(20))   # y[N] is not published
    assert [k for k, _ in w.applied] == list(range(20))
    a = np.array([v for _, v in w.applied])
    assert np.all(a[:, A_V1] == 10.0) and np.all(a[:, A_V1 + 1] == -3.0)
    assert np.all(np.isnan(a[:, A_LAT])) and np.all(a[:, A_AGE] == 0)   # lock-step: NaN
    st = w.loop.timing_stats()
    assert st['latency_n'] == 20 and st['latency_p50_ms'] > 0
    assert w.status[-1][1] == 'profile complete'
    assert w.status[-1][2]['clamped'] == 20


def test_the_loop_waits_for_the_graph_and_gives_up_after_start_timeout():
    w = World(connections=(0, 1), start_timeout_s=0.5)
    for _ in range(100):
        w.advance(0.01)
    assert w.loop.exit_code == EXIT_START_TIMEOUT and w.y == []
    assert 'graph not connected' in w.status[-1][1]
    w = World(connections=(0, 1), start_settle_s=0.2)
    w.advance(0.01)
    w.advance(0.01)
    assert w.y == [] and w.loop.status_text == 'waiting for graph'
    w.conn[0] = 1
    w.advance(0.01)
    w.advance(0.1)
    assert w.y == []                              # settling
    w.advance(0.15)
    assert w.y == [0] and w.loop.status_text == 'running'


def test_start_hold_waits_for_the_release_and_is_bounded_by_start_timeout():
    w = World(start_settle_s=0.1, start_hold=True, start_timeout_s=1.0)
    for _ in range(30):
        w.advance(0.01)
    assert w.y == [] and w.loop.status_text == 'waiting for rig/start'
    ok, _ = w.loop.release_start()
    assert ok
    w.advance(0.01)
    assert w.y == [0] and w.loop.status_text == 'running'      # settled meanwhile: at once
    ok, msg = w.loop.release_start()
    assert ok and 'already started' in msg
    w = World(start_hold=True, start_timeout_s=0.5)
    for _ in range(100):
        w.advance(0.01)
    assert w.loop.exit_code == EXIT_START_TIMEOUT and w.y == []
    assert 'rig/start' in w.status[-1][1]


def test_lockstep_watchdog_latches_at_sample_k_until_reset_then_y_k_again():
    w = World(backend=Backend(12))
    state = {'stall': True}

    def policy(k):
        if k == 5 and state['stall']:
            return [math.nan, 1.0]                # rejected; then nothing: the watchdog
        return [1.0, 1.0]
    w.run_lockstep(policy, n_ticks=100)
    k_fault, v_fault = next((k, v) for k, v in w.applied if v[A_SAFE] == 1)
    assert k_fault == 5 and v_fault[A_V1] == 0.0
    assert w.loop.status_text == 'fault' and max(w.y) == 5 and w.loop.exit_code is None
    assert w.loop.safety.fault_kind == 'watchdog'
    assert w.status[-1][2]['rejected_nonfinite'] == 1 and w.status[-1][0] == 'error'
    n_y = len(w.y)
    state['stall'] = False
    ok, _ = w.loop.reset_fault()
    assert ok and w.y[n_y:] == [5]                # y[5] published again
    assert w.run_lockstep(policy) == EXIT_OK
    applied = dict(w.applied[-7:])
    assert sorted(applied) == list(range(5, 12))
    assert all(v[A_V1] == 1.0 and v[A_SAFE] == 0 for v in applied.values())


def test_after_a_reset_the_status_stops_saying_fault_once_commands_are_applied():
    """Both timings: 'reset: waiting ...' at the reset, 'running' with the next command."""
    # lock-step: a watchdog fault at sample 5, then a reset
    w = World(backend=Backend(40))
    w.run_lockstep(lambda k: None if k == 5 else [1.0, 1.0], n_ticks=100)
    assert w.loop.status_text == 'fault' and w.status[-1][0] == 'error'
    ok, _ = w.loop.reset_fault()
    assert ok and w.loop.status_text == RESET_WAITING
    level, text, values = w.status[-1]
    assert level == 'ok' and 'fault' not in text.replace('reset_fault', '')
    assert values['safe_state'] == 0 and values['state'] == RESET_WAITING
    w.loop.command([1.0, 1.0], 5)
    assert w.loop.status_text == 'running' and w.loop.k == 6
    n_status = len(w.status)
    for k in range(6, 16):                          # 15 ms apart: the periodic status
        w.advance(0.015)
        w.loop.command([1.0, 1.0], k)
    assert len(w.status) > n_status and w.status[-1][:2] == ('ok', 'running')
    # real time: a watchdog fault (no commands), a reset, commands again
    w = World(backend=Backend(None), timing='realtime', exit_at_end=False)
    w.advance(0.0005)
    for _ in range(10):
        w.loop.command([2.0, 2.0], w.loop.k)
        w.advance(0.001)
    for _ in range(40):                             # silence: the watchdog trips
        w.advance(0.001)
    assert w.loop.status_text == 'fault' and w.status[-1][0] == 'error'
    assert w.loop.state is RigState.REALTIME
    ok, _ = w.loop.reset_fault()
    assert ok and w.status[-1][0] == 'ok' and w.status[-1][1] == RESET_WAITING
    for _ in range(300):
        w.loop.command([2.0, 2.0], w.loop.k)
        w.advance(0.001)
    assert w.loop.status_text == 'running' and not w.loop.safety.faulted
    assert w.status[-1][:2] == ('ok', 'running')
    assert w.applied[-1][1][A_V1] == 2.0 and w.applied[-1][1][A_SAFE] == 0


def test_rejected_commands_are_summed_up_in_one_warning_per_second():
    """Every reason is counted in a rate-limited WARN line, the newest offender named."""
    w = World(backend=Backend(None), timing='realtime', exit_at_end=False,
              limits=SafetyLimits(command_timeout_s=5.0))
    w.advance(0.0005)
    sent = {'malformed': 0, 'non-finite': 0, 'future': 0, 'stale': 0, 'clamped': 0}
    for i in range(3000):                           # 3 s of a faulty client at 1 kHz
        k = w.loop.k
        kind = ('malformed', 'non-finite', 'future', 'stale', 'clamped', 'ok')[i % 6]
        if kind == 'malformed':
            w.loop.reject_malformed('expected 2 channels, got 3')
        elif kind == 'non-finite':
            w.loop.command([math.nan, 1.0], k)
        elif kind == 'future':
            w.loop.command([1.0, 1.0], k + 10_000_000)
        elif kind == 'stale':
            w.loop.command([1.0, 1.0], k - 1000)
        elif kind == 'clamped':
            w.loop.command([50.0, 1.0], k)
        else:
            w.loop.command([1.0, 1.0], k)
        if kind != 'ok':
            sent[kind] += 1
        w.advance(0.001)
    lines = w.log.warnings()
    times = [t for t, _ in lines]
    assert 3 <= len(lines) <= 4, lines              # the first at once, then one per second
    assert all(b - a >= 1.0 - 1e-9 for a, b in zip(times, times[1:]))
    assert 'newest: ' in lines[-1][1] and 'stamped' in lines[-1][1]
    w.advance(1.5)                                  # the rest is flushed on a tick
    lines = w.log.warnings()
    total = dict.fromkeys(sent, 0)
    for _, m in lines:
        for reason in sent:
            total[reason] += sum(int(n) for n in re.findall(rf'(\d+) {reason}\b', m))
    assert total == sent
    w.advance(5.0)
    assert len(w.log.warnings()) == len(lines)      # nothing refused: nothing more said
    v = w.loop.diagnostic_values()
    assert (v['rejected_malformed'], v['rejected_nonfinite'], v['future'], v['stale'],
            v['clamped']) == tuple(sent[r] for r in ('malformed', 'non-finite', 'future',
                                                     'stale', 'clamped'))


def test_a_watchdog_fault_says_commands_kept_coming_but_were_refused():
    w = World(backend=Backend(None), timing='realtime', exit_at_end=False)
    w.advance(0.0005)
    for _ in range(5):
        w.loop.command([1.0, 1.0], w.loop.k)
        w.advance(0.001)
    n = 0
    while not w.loop.safety.faulted and n < 100:
        w.loop.command([1.0, 1.0], w.loop.k + 100_000)      # all future-stamped
        n += 1
        w.advance(0.001)
    reason = w.loop.safety.fault_reason
    assert reason.startswith('watchdog: no fresh command for ')
    assert f'; {n} commands refused meanwhile: {n} future' in reason, reason
    # a dead controller: nothing came
    w = World(backend=Backend(None), timing='realtime', exit_at_end=False)
    w.advance(0.0005)
    w.loop.command([1.0, 1.0], 0)
    for _ in range(40):
        w.advance(0.001)
    assert w.loop.safety.fault_reason.endswith('; no command came meanwhile')


def test_estop_latches_and_exit_on_fault_after_the_linger():
    w = World(backend=Backend(50), exit_on_fault=True,
              limits=SafetyLimits(command_timeout_s=5.0))
    w.run_lockstep(lambda k: None if k >= 8 else [2.0, 2.0], n_ticks=50)
    assert w.loop.k == 8 and w.loop.exit_code is None
    w.loop.estop()
    k, v = w.applied[-1]
    assert k == 8 and v[A_SAFE] == 1 and v[A_V1] == 0.0
    assert w.loop.exit_code is None              # lingers first
    w.advance(0.06)
    assert w.loop.exit_code == EXIT_FAULT


def test_first_command_timeout_faults_sample_0():
    w = World(first_command_timeout_s=0.05)
    w.run_lockstep(lambda k: None, n_ticks=100)
    assert w.loop.status_text == 'fault' and w.applied[0][0] == 0 and w.applied[0][1][A_SAFE] == 1
    assert 'first_command_timeout_s' in w.loop.safety.fault_reason


def test_a_limit_crossing_faults_the_sample_it_is_seen_in():
    class Hot(Backend):
        def _y(self):
            y = super()._y()
            y[RIG_MEASUREMENT.index('tension_1')] = 6000.0 if self.k >= 3 else 1000.0
            return y
    w = World(backend=Hot(10))
    w.run_lockstep(lambda k: [1.0, 1.0], n_ticks=50)
    assert w.loop.status_text == 'fault' and w.loop.k == 3
    assert w.applied[-1][0] == 3 and w.applied[-1][1][A_SAFE] == 1


def test_realtime_ages_latency_watchdog_and_0v_after_it():
    w = World(backend=Backend(300), timing='realtime',
              limits=SafetyLimits(command_timeout_s=0.02))
    w.advance(0.0005)                               # open + start: y[0]
    assert w.y == [0]
    while w.loop.exit_code is None and w.t < 200.0:
        k = w.y[-1]
        if k < 100 and k % 3 != 2:                  # every third command misses its tick
            w.t += 0.0003
            w.loop.command([3.0, 3.0], k)
        w.advance(0.0007)
    assert w.loop.exit_code == EXIT_OK
    ks = [k for k, _ in w.applied]
    assert ks == list(range(300))
    a = np.array([v for _, v in w.applied])
    ages, lat = a[:, A_AGE], a[:, A_LAT]
    assert np.array_equal(ages == 0, np.isfinite(lat))
    assert np.all(lat[np.isfinite(lat)] > 0)
    assert set(ages[:99].tolist()) <= {0.0, 1.0}
    safe = np.flatnonzero(a[:, A_SAFE] == 1)
    assert 100 <= safe[0] <= 125                    # 20 ms of silence at 1 kHz, then 0 V
    assert np.all(a[safe[0]:, A_V1] == 0.0) and np.all(a[safe[0]:, A_SAFE] == 1)
    assert w.loop.timing_stats()['share_age_ge_1'] > 0.2


def test_realtime_warmup_runs_lockstep_first():
    w = World(backend=Backend(40), timing='realtime', realtime_warmup_samples=10,
              limits=SafetyLimits(command_timeout_s=0.02))
    w.advance(0.0005)
    for k in range(10):
        assert w.y[-1] == k and w.loop.state is RigState.LOCKSTEP
        w.advance(0.1)                              # lock-step: slow commands are fine
        w.loop.command([1.0, 1.0], k)
    assert w.loop.state is RigState.REALTIME and w.y[-1] == 10 and w.y.count(10) == 1


def test_a_backend_error_releases_and_exits_4():
    w = World(backend=Backend(20, fail_at=3))
    assert w.run_lockstep(lambda k: [1.0, 1.0]) == EXIT_BACKEND_ERROR
    assert w.loop.status_text == 'backend error' and w.backend.closes >= 1
    assert 'target did not answer' in w.status[-1][1]


def test_the_rig_loop_imports_without_rclpy():
    code = ('import sys; sys.modules["rclpy"] = None; import hoist_plant.rig_loop; '
            'import hoist_plant.rig_states; print("ok")')
    r = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.strip() == 'ok', r.stderr


# ------------------------------------------------------------------------- lifecycle hooks
def test_opened_loop_stays_inactive_until_activated_and_ignores_ticks():
    w = World(exit_at_end=False, limits=SafetyLimits(command_timeout_s=5.0))
    w.loop.open()
    assert w.backend.opens == 1 and w.loop.state is RigState.INACTIVE
    assert w.loop.status_text == 'inactive'
    for _ in range(50):
        w.advance(0.01)
    assert w.y == [] and w.applied == [] and w.backend.applied == []
    assert w.status and w.status[-1][2]['state'] == 'inactive'
    w.loop.activate()
    w.run_lockstep(lambda k: [1.0, -1.0], n_ticks=30)
    assert w.y == list(range(20)) and w.loop.status_text == 'profile complete'


def test_deactivate_steps_once_at_0v_in_the_safe_state_and_reactivation_carries_on():
    w = World(exit_at_end=False, limits=SafetyLimits(command_timeout_s=5.0))
    w.loop.open()
    w.loop.activate()
    w.run_lockstep(lambda k: [1.0, -1.0] if k < 5 else None, n_ticks=30)
    assert w.loop.k == 5 and w.y[-1] == 5          # waiting for the command of sample 5
    w.loop.deactivate()
    k, rec = w.applied[-1]
    assert k == 5 and rec[A_V1] == 0.0 and rec[A_V1 + 1] == 0.0 and rec[A_SAFE] == 1.0
    np.testing.assert_array_equal(w.backend.applied[-1], [0.0, 0.0])
    n_y, n_applied = len(w.y), len(w.applied)
    for _ in range(50):                             # no watchdog trip, no sample while inactive
        w.advance(0.01)
    assert (len(w.y), len(w.applied)) == (n_y, n_applied) and not w.loop.safety.faulted
    w.loop.deactivate()                             # idempotent: no second 0 V step
    assert len(w.backend.applied) == 6
    w.loop.activate()
    assert w.y[-1] == 6                             # y[k + 1], after the 0 V step
    w.run_lockstep(lambda k: [0.5, 0.5], n_ticks=5)
    assert w.loop.k > 6 and w.applied[-1][1][A_V1] == 0.5


def test_deactivate_before_any_command_does_not_step():
    w = World(exit_at_end=False, limits=SafetyLimits(command_timeout_s=5.0))
    w.loop.open()
    w.loop.activate()
    w.run_lockstep(lambda k: None, n_ticks=5)       # y[0] out, no command
    w.loop.deactivate()
    assert w.backend.applied == [] and w.applied == [] and w.loop.state is RigState.INACTIVE


def test_deactivate_after_the_profile_keeps_its_state():
    w = World(exit_at_end=False, limits=SafetyLimits(command_timeout_s=5.0))
    w.loop.open()
    w.loop.activate()
    w.run_lockstep(lambda k: [1.0, -1.0], n_ticks=40)
    assert w.loop.status_text == 'profile complete'
    n = len(w.backend.applied)
    w.loop.deactivate()
    w.loop.activate()
    assert w.loop.status_text == 'profile complete' and len(w.backend.applied) == n


class RunningTarget(Backend):
    """A target on its own clock: a late step's answer is the sample it has reached."""

    def __init__(self, n_steps, skip_at):
        super().__init__(n_steps)
        self.skip_at = dict(skip_at)            # sample -> samples run on before answering

    @property
    def sample(self):
        return self.k

    def step(self, u_v):
        self.k += self.skip_at.pop(self.k, 0)
        if self.k >= self._n:
            raise RigBackendError(f'no measurement for sample {self.k + 1}: profile over')
        return super().step(u_v)


def test_realtime_follows_a_target_that_ran_on_and_ends_with_its_profile():
    # Before: the loop counted its own steps, so a target that had skipped 3 samples had
    # finished its profile when the loop asked for 3 more (exit 4 at the end of every run).
    w = World(backend=RunningTarget(60, {20: 3}), timing='realtime',
              limits=SafetyLimits(command_timeout_s=0.02))
    w.run_realtime()
    assert w.loop.exit_code == EXIT_OK
    assert w.y == list(range(21)) + list(range(24, 60))   # the measured samples, by index
    assert w.loop.k == 60 and w.backend.k == 60


def test_a_target_ahead_of_the_host_labels_the_samples_and_never_stops_the_steps():
    # A real-time target ticks from RESET on: the first warm-up step finds it 100 samples
    # on, and at sample 300 a jump of 1000 (measurements dropped before the host read them)
    # comes in a step that is on time. Before: the warm-up published y[k] under the host's
    # own count, and the jump moved the schedule 1 s ahead: no step for 1 s, watchdog fault.
    w = World(backend=RunningTarget(2000, {0: 100, 300: 1000}), timing='realtime',
              realtime_warmup_samples=10, limits=SafetyLimits(command_timeout_s=0.02))
    w.run_realtime()
    assert w.loop.exit_code == EXIT_OK and not w.loop.safety.faulted
    assert w.y[:12] == [0] + list(range(101, 112))        # 10 warm-up steps, by the target
    assert w.y[-1] == 1999 and 300 in w.y and 1301 in w.y and 1000 not in w.y


@pytest.mark.parametrize('phase', [0.05, 0.3, 0.49, 0.51, 0.7, 0.95])
def test_realtime_schedule_takes_the_timer_s_phase_whatever_the_warm_up_left(phase):
    """The warm-up ends in a command callback, at any phase of the node's 1 kHz timer. The
    real-time schedule then follows the timer: with the timer firing near half a period off
    the schedule, a jitter of +-40 us used to skip a tick and step two samples in the next
    (the first one's command then one tick late: 40-50 % of ticks late, same CPU)."""
    dt = 0.001
    w = World(backend=Backend(400), timing='realtime', realtime_warmup_samples=5,
              limits=SafetyLimits(command_timeout_s=0.02))
    w.advance(0.0005)
    for k in range(5):
        w.t += 0.0002
        w.loop.command([1.0, 1.0], k)
    assert w.loop.state is RigState.REALTIME
    t_begin, answered = w.t, set(w.y)
    for m in range(1, 390):
        w.t = t_begin + (m + phase) * dt + (40e-6 if m % 2 else -40e-6)
        w.loop.tick()
        for k in [k for k in w.y if k not in answered]:
            answered.add(k)
            w.t += 0.0003                   # the controller answers 0.3 ms after the tick
            w.loop.command([1.0, 1.0], k)
    ages = np.array([v[A_AGE] for k, v in w.applied if k > 7])
    assert len(ages) > 300
    assert np.mean(ages >= 1) < 0.01, np.mean(ages >= 1)


# ------------------------------------------------------------------------- the state table
S = RigState


def _record(w):
    """Record every state the loop enters (it moves only through RigStateMachine.fire)."""
    path = [w.loop.state]
    fire = w.loop.fire

    def spy(event):
        path.append(fire(event))
        return path[-1]
    w.loop.fire = spy
    return path


def test_every_state_has_a_tick():
    assert set(_TICK_OF) == set(RigState)


def test_state_paths_of_a_lockstep_run_a_fault_and_its_reset():
    w = World(backend=Backend(12))
    path = _record(w)
    w.run_lockstep(lambda k: None if k == 5 else [1.0, 1.0], n_ticks=100)
    assert path == [S.OPEN, S.INACTIVE, S.START, S.LOCKSTEP, S.FAULT]
    assert w.loop.reset_fault()[0]
    assert w.run_lockstep(lambda k: [1.0, 1.0]) == EXIT_OK
    assert path[5:] == [S.LOCKSTEP, S.DONE, S.LINGER, S.EXIT]
    w.loop.close()
    assert path[-1] is S.CLOSED and w.loop.exit_code == EXIT_OK
    w.loop.close()                                  # idempotent
    assert path[-1] is S.CLOSED and len(path) == 10


def test_state_paths_of_a_realtime_run_with_a_warm_up_and_of_a_backend_error():
    w = World(backend=Backend(30), timing='realtime', realtime_warmup_samples=3,
              exit_linger_s=0.0)
    path = _record(w)
    w.run_realtime()
    assert w.loop.exit_code == EXIT_OK
    assert path == [S.OPEN, S.INACTIVE, S.START, S.LOCKSTEP, S.REALTIME, S.DONE, S.EXIT]
    w = World(backend=Backend(20, fail_at=3))
    path = _record(w)
    assert w.run_lockstep(lambda k: [1.0, 1.0]) == EXIT_BACKEND_ERROR
    assert path == [S.OPEN, S.INACTIVE, S.START, S.LOCKSTEP, S.EXIT]


def test_state_paths_through_the_lifecycle_hooks():
    w = World(exit_at_end=False, limits=SafetyLimits(command_timeout_s=5.0))
    path = _record(w)
    w.loop.open()
    w.loop.activate()
    w.run_lockstep(lambda k: [1.0, 1.0] if k < 5 else None, n_ticks=30)
    w.loop.deactivate()
    w.loop.deactivate()                             # not in the table from INACTIVE: no-op
    w.loop.activate()
    w.loop.activate()                               # running: not activated again
    assert path == [S.OPEN, S.INACTIVE, S.START, S.LOCKSTEP, S.INACTIVE, S.START, S.LOCKSTEP]


def test_a_loop_is_opened_once_and_the_refusal_names_the_transition():
    w = World()
    w.loop.open()
    with pytest.raises(RigTransitionError, match="no transition 'configure' from state "
                                                 "'inactive'"):
        w.loop.open()
    assert w.backend.opens == 1 and w.loop.state is RigState.INACTIVE


def test_a_loop_holds_no_reference_cycle():
    """The node freezes the gc after start-up: a loop replaced at configure must go by its
    reference count, its statistics buffers with it."""
    import gc
    import weakref
    w = World()
    w.run_lockstep(lambda k: [1.0, 1.0])
    ref = weakref.ref(w.loop)
    enabled = gc.isenabled()
    gc.disable()
    try:
        w.loop = None
        assert ref() is None
    finally:
        if enabled:
            gc.enable()


def test_a_realtime_estop_and_limit_fault_are_reported_and_end_with_exit_on_fault():
    """A fault latched between two real-time steps (the e-stop service, a limit seen after the
    step) is reported at the next step: status 'fault', and exit_on_fault ends the run."""
    class Hot(Backend):
        def _y(self):
            y = super()._y()
            y[RIG_MEASUREMENT.index('tension_1')] = 6000.0 if self.k >= 40 else 1000.0
            return y

    for cause in ('estop', 'limit'):
        w = World(backend=(Backend if cause == 'estop' else Hot)(300), timing='realtime',
                  exit_on_fault=True, limits=SafetyLimits(command_timeout_s=5.0))
        w.advance(0.0005)
        while w.loop.exit_code is None and w.t < 101.0:
            if cause == 'estop' and w.y[-1] == 30 and not w.loop.safety.faulted:
                w.loop.estop()
            w.loop.command([1.0, 1.0], w.y[-1])
            w.advance(0.001)
        assert w.loop.status_text == 'fault', cause
        assert w.loop.exit_code == EXIT_FAULT, cause
        assert any(v[A_SAFE] == 1 for _, v in w.applied), cause


def test_the_start_service_before_activation_releases_the_hold():
    w = World(start_hold=True, start_timeout_s=5.0, exit_at_end=False,
              limits=SafetyLimits(command_timeout_s=5.0))
    w.loop.open()
    ok, msg = w.loop.release_start()
    assert ok and 'released' in msg and w.loop.state is RigState.INACTIVE
    w.loop.activate()
    w.run_lockstep(lambda k: [1.0, -1.0], n_ticks=60)
    assert w.y == list(range(20)) and w.loop.status_text == 'profile complete'
