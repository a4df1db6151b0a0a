"""The rig loop: lock-step and real-time timing, safety and statistics, without ROS.

:class:`RigLoop` is the state machine of the rig (the ``Pid`` half of the control_toolbox
split; :class:`hoist_plant.rig_node.RigNode` is the ``PidROS`` half). It never waits and never
spins: the node calls it from its callbacks and the process owns the executor
(:func:`hoist_msgs_py.node_runtime.run_node`), so several nodes can share one executor.
Clock, publishing, logging and the graph's connection counts are injected, as
:class:`hoist_plant.safety.SafetySupervisor` takes its clock.

Its state (:class:`hoist_plant.rig_states.RigState`) moves only by the one transition table,
:data:`hoist_plant.rig_states.TRANSITIONS`; what each state does on a tick is the loop's table
``_TICK_OF``. The parts it is made of are pure and tested alone: the start conditions
(:class:`hoist_plant.start_gate.StartGate`), the real-time schedule and its catch-up rule
(:class:`hoist_plant.realtime_schedule.RealtimeSchedule`), the timing statistics
(:class:`hoist_plant.rig_stats.RigStats`), the summary of refused commands
(:class:`hoist_plant.rejection_log.RejectionLog`) and the safety layer.

Who calls what:

- :meth:`RigLoop.command` on every valve command (the subscription callback): the safety layer
  takes it; in lock-step the command stamped k steps the rig at once (y[k+1] is published from
  inside the callback);
- :meth:`RigLoop.tick` from a timer (the node's, every :attr:`RigLoop.tick_period_s`): opens the
  backend the first time, waits for the graph before sample 0, checks the watchdog and the
  first-command timeout, steps in real time when the tick of the next sample is due, publishes
  the periodic status, ends the process after the linger time;
- :meth:`RigLoop.reset_fault`, :meth:`RigLoop.estop` and :meth:`RigLoop.release_start` (a
  rig with ``start_hold`` waits for it before sample 0) from the services;
- :meth:`RigLoop.reject_malformed` for a command the contract refused;
- :meth:`RigLoop.open`, :meth:`RigLoop.activate` and :meth:`RigLoop.deactivate` from the
  node's lifecycle transitions (configure, activate, deactivate): opened, the loop waits
  *inactive* (no sample stepped or published, 0 V) until activated; deactivated, it steps the
  backend once more at 0 V if it had applied a command, then waits inactive again. A loop
  never opened explicitly opens at its first tick and starts at once.

What the rig refuses (malformed, non-finite, stale, future) or clamps is counted on the status
and summed up in one WARN line at most every :data:`REJECTION_LOG_PERIOD_S` while it keeps
coming (counts by reason since the last line, the newest offender). After a successful reset
the status says :data:`RESET_WAITING` until a command is applied again, then ``running``.

Timing (``docs/timing.md``):

- **Lock-step**: publish y[k] (and ``/clock`` = k dt), step when the command stamped k has
  come, apply it; sim time only advances when the loop closes, so a scenario and seed give the
  same numbers at any load. A latched fault stops the rig at sample k (0 V, no further samples)
  until :meth:`RigLoop.reset_fault`, after which y[k] is published again; with
  ``exit_on_fault`` the process ends with :data:`EXIT_FAULT` instead.
- **Real time**: step on the tick of each sample with the newest command (0 V while a fault is
  latched), and keep the age of the applied command and the sample-to-command latency. The
  first ``realtime_warmup_samples`` run lock-step (every node has then run its core once).

The applied record of sample k (``RIG_APPLIED``: the two voltages, the age of the command, its
latency, the safe state) is published for every sample in both modes; the latency is NaN in
lock-step (a wall-clock fact of no meaning for the sample; a lock-step bag stays bit-identical
run to run).

Where this departs from the node loop it replaces: the wait for the command in lock-step is no
longer a ``spin_once`` with a timeout up to the watchdog's deadline but a timer tick of
:attr:`RigLoop.tick_period_s` (at most 5 ms), so the watchdog trips up to one tick late; the
real-time tick is the node's timer of period dt; rcl skips the periods a late timer missed, so a
loop behind its schedule steps up to
:data:`hoist_plant.realtime_schedule.CATCH_UP_STEPS` samples per timer call while a step
costs less than a period (the old loop stepped back to back and took one callback between
two steps; a subscription takes one message per executor round, so a slow loop that stepped
twice per round would fall behind its commands), and counts an overrun. (A guard condition the
loop triggers when behind would let it step again right after the ready callbacks, as the old
loop did; this wheel's EventsExecutor refuses guard conditions: "Guard conditions not
supported".)
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Callable, Dict, Optional, Sequence, Tuple

import numpy as np

from hoist_plant.backend import RigBackend, RigBackendError
from hoist_plant.realtime_schedule import RealtimeSchedule
from hoist_plant.rejection_log import REJECTION_LOG_PERIOD_S, RejectionLog
from hoist_plant.rig_states import RigEvent, RigState, RigStateMachine
from hoist_plant.rig_stats import RigStats
from hoist_plant.safety import SafetyLimits, SafetySupervisor
from hoist_plant.start_gate import GO, TIMEOUT, StartGate

__all__ = ['RigLoop', 'RigLoopParams', 'TIMING_MODES', 'EXIT_OK', 'EXIT_FAULT',
           'EXIT_BACKEND_ERROR', 'EXIT_START_TIMEOUT', 'WARMUP_WATCHDOG_S', 'LOCKSTEP_TICK_S',
           'REJECTION_LOG_PERIOD_S', 'RESET_WAITING']

#: Exit codes of a rig process (2, a refused parameter, is the node runtime's).
EXIT_OK = 0
EXIT_FAULT = 3
EXIT_BACKEND_ERROR = 4
EXIT_START_TIMEOUT = 5

TIMING_MODES = ('lockstep', 'realtime')
#: Watchdog time during the lock-step warm-up of a real-time run, s (sim time is frozen then).
WARMUP_WATCHDOG_S = 2.0
#: Longest tick period in lock-step (watchdog, first-command timeout, start, status), s.
LOCKSTEP_TICK_S = 0.005
#: The status text after a successful reset until a command is applied again.
RESET_WAITING = 'reset: waiting for a fresh command'

# The states the hot path compares with (module globals: no enum attribute lookup per tick).
_INACTIVE, _START, _LOCKSTEP = RigState.INACTIVE, RigState.START, RigState.LOCKSTEP
_REALTIME, _FAULT, _EXIT = RigState.REALTIME, RigState.FAULT, RigState.EXIT
_OPEN, _CLOSED = RigState.OPEN, RigState.CLOSED


@dataclass(frozen=True)
class RigLoopParams:
    """The rig loop's settings (the rig node's parameters of the same names)."""

    timing: str = 'lockstep'
    limits: SafetyLimits = SafetyLimits()
    publish_clock: bool = True
    exit_at_end: bool = False
    exit_on_fault: bool = False
    max_steps: int = 0
    diagnostics_period_s: float = 1.0
    start_measurement_subscribers: int = 0
    start_command_publishers: int = 0
    start_settle_s: float = 0.0
    start_timeout_s: float = 0.0
    start_hold: bool = False
    first_command_timeout_s: float = 0.0
    exit_linger_s: float = 0.3
    realtime_warmup_samples: int = 0
    clock_period_samples: int = 1


class _NullLog:
    def info(self, *args: Any, **kwargs: Any) -> None:
        """Say nothing."""

    warning = error = info


class RigLoop(RigStateMachine):
    """Timing, safety and statistics of the rig, driven by callbacks (see the module docstring).

    Its :attr:`state` (a :class:`hoist_plant.rig_states.RigState`) changes only through the
    transition table :data:`hoist_plant.rig_states.TRANSITIONS`; :attr:`status_text` is what
    the status says about it (``running``, ``fault``, ``profile complete`` ...).

    Parameters
    ----------
    backend : RigBackend
        The rig's I/O (opened at the first :meth:`tick`).
    params : RigLoopParams
        Settings.
    clock : callable
        Wall clock, s (``time.monotonic``); the safety layer's too.
    publish_sample : callable
        ``publish_sample(k, y, with_clock)``: publish y[k] and, if ``with_clock``, ``/clock``.
    publish_applied : callable
        ``publish_applied(k, values)`` with the five ``RIG_APPLIED`` values of sample k.
    report : callable
        ``report(level, message, values, k)``: the status (``'ok'`` or ``'error'``).
    connections : callable
        ``connections() -> (measurement subscribers, valve command publishers)``.
    log : logger, optional
        ``info`` / ``warning`` / ``error`` (an rclpy logger); silent if None.
    """

    def __init__(self, backend: RigBackend, params: RigLoopParams,
                 clock: Callable[[], float], publish_sample: Callable[[int, np.ndarray, bool],
                                                                      None],
                 publish_applied: Callable[[int, Sequence[float]], None],
                 report: Callable[[str, str, Dict[str, Any], int], None],
                 connections: Callable[[], Tuple[int, int]] = lambda: (0, 0),
                 log: Any = None, hardware_id: str = '') -> None:
        super().__init__(RigState.OPEN)
        self.backend = backend
        self.params = params
        self._wall = clock
        self._publish_sample_cb = publish_sample
        self._publish_applied_cb = publish_applied
        self._report = report
        self._connections = connections
        self._log = log if log is not None else _NullLog()
        self.dt_s = float(backend.dt_s)
        if not (math.isfinite(self.dt_s) and self.dt_s > 0):
            raise ValueError(f'backend dt_s must be > 0, got {self.dt_s!r}')
        self.safety = SafetySupervisor(params.limits, clock, self._command_window())
        self.stats = RigStats(params.timing == 'lockstep', params.realtime_warmup_samples,
                              clock)
        self._schedule = RealtimeSchedule(clock)
        self._rejections = RejectionLog(clock, self._log)
        self._gate = StartGate(params.start_measurement_subscribers,
                               params.start_command_publishers, params.start_settle_s,
                               params.start_timeout_s, params.start_hold)
        # Provisional until the backend is open (a driver learns both from its target).
        self.n_steps: Optional[int] = self._profile_length()
        self.k = 0
        #: The status's ``state``: what the rig is doing, for people.
        self.status_text = 'starting'
        self.exit_code: Optional[int] = None
        self.malformed = 0
        self._y: Optional[np.ndarray] = None
        self._cmd_stamp: Optional[int] = None        # newest valid command's sample
        self._t_last_diag = -math.inf
        #: Real time: the routine status is due; :meth:`command` sends it once the next
        #: command is in (the slack before the next tick), not the tick.
        self.status_due = False
        self._first_deadline: Optional[float] = None
        self._k_stop: Optional[int] = None           # lock-step until this sample (warm-up)
        self._t_wait0 = 0.0
        self._exit_at: Optional[float] = None
        self._exit_pending: Optional[int] = None
        self._started = False           # sample 0 has been published (start counts met)
        self._stepped_since_activate = False
        self._tick_state = _TICK_OF[self.state]

    def _go(self, event: RigEvent) -> None:
        """Take ``event`` by the transition table; set the new state's tick."""
        self._tick_state = _TICK_OF[self.fire(event)]

    @property
    def tick_period_s(self) -> float:
        """Period the owner should call :meth:`tick` with, s."""
        if self.params.timing == 'realtime':
            return self.dt_s
        return min(LOCKSTEP_TICK_S, self.params.limits.command_timeout_s / 4,
                   self.params.diagnostics_period_s)

    def _command_window(self) -> int:
        """Return how many samples old a command may be: the watchdog time, at least one."""
        return max(1, math.ceil(self.params.limits.command_timeout_s / self.dt_s))

    def _profile_length(self) -> Optional[int]:
        n = self.backend.n_steps
        if self.params.max_steps > 0:
            n = self.params.max_steps if n is None else min(n, self.params.max_steps)
        return n

    def _profile_done(self, k: int) -> bool:
        return self.n_steps is not None and k >= self.n_steps

    # ------------------------------------------------------------------ inputs
    def command(self, u_v: Sequence[float], k: int) -> bool:
        """Take the valve command stamped ``k``; return whether the safety layer accepted it.

        In lock-step the command stamped with the current sample steps the rig at once; in real
        time a routine status that fell due in a tick goes out now (:meth:`publish_status`).
        """
        now = self._wall()
        safety = self.safety
        if not safety.command(u_v, k, now_k=self.k):
            self._rejections.note(safety.verdict or 'refused',
                                  f'command stamped {k} (rig at sample {self.k})')
            return False
        if safety.verdict == 'clamped':
            self._rejections.note('clamped', f'command stamped {k} (rig at sample {self.k})')
        if self.status_text == RESET_WAITING:
            self.status_text = 'running'
        self._cmd_stamp = k
        self.stats.command_in(k, now)
        if self.state is _LOCKSTEP and k == self.k and not safety.faulted:
            self._guard(self._step_lockstep)
        if self.status_due:
            self.publish_status(force=True)     # real time: the routine status, in the slack
        return True

    def reject_malformed(self, reason: str) -> None:
        """Count a valve command the contract refused (logged in the rejection summary)."""
        self.malformed += 1
        self.safety.note_refused('malformed')
        self._rejections.note('malformed', reason)

    def reset_fault(self) -> Tuple[bool, str]:
        """Clear a latched fault (the reset service); in lock-step y[k] is published again."""
        was_faulted = self.safety.faulted
        ok, message = self.safety.reset()
        self._log.info(f'reset_fault: {message}')
        if ok and was_faulted and self.status_text == 'fault':
            self.status_text = RESET_WAITING   # 'running' again with the next applied command
        if ok and self.state is _FAULT:
            self._resume()
        self.publish_status(force=True)
        return ok, message

    def release_start(self) -> Tuple[bool, str]:
        """Let a rig held by ``start_hold`` begin (the start service); idempotent."""
        if self.state not in (_OPEN, _INACTIVE, _START):
            return True, f'already started (state {self.status_text})'
        self._gate.release()
        self._log.info('rig/start: released')
        return True, 'released: sample 0 follows once the start counts and settle time are met'

    def estop(self) -> None:
        """Latch the e-stop (valves at 0 V) and handle the fault at once."""
        self.safety.estop()
        self._log.error('e-stop requested: valves at 0 V, fault latched')
        self.publish_status(force=True)
        self._guard(self._check_fault)

    def warm_up(self) -> None:
        """Compile or load the compiled code the loop runs on a tick, before sample 0.

        The backend's (:meth:`hoist_plant.backend.RigBackend.warm_up`); the node calls it when
        it is built, so that no tick compiles (docs/timing.md, "Before sample 0").
        """
        self.backend.warm_up()

    def tick(self) -> None:
        """Start, check the watchdog, step in real time, report, exit (never waits)."""
        if self.state is _EXIT:
            return
        try:
            self._rejections.flush()
            self._tick_state(self)
        except RigBackendError as exc:
            self._backend_error(exc)

    def close(self) -> None:
        """Release the backend (idempotent); the loop is then :attr:`RigState.CLOSED`."""
        self.backend.close()
        if self.state is not _CLOSED:
            self._go(RigEvent.CLOSE)

    # ------------------------------------------------------------------ lifecycle
    def open(self) -> None:
        """Open the backend and wait, inactive, for :meth:`activate` (the node's configure).

        Without it the first :meth:`tick` opens the backend and starts at once (the loop on
        its own, as the unit tests drive it).

        Raises
        ------
        RigBackendError
            If the backend cannot be opened (a driver: target unreachable, handshake refused).
        RigTransitionError
            If the loop is not :attr:`RigState.OPEN` (a loop is opened once).
        """
        self.target(RigEvent.CONFIGURE)
        self._open_backend()
        self._go(RigEvent.CONFIGURE)
        self.status_text = 'inactive'

    def activate(self) -> None:
        """Apply commands from now on (the node's activate); see :meth:`deactivate`.

        The first activation waits for the graph (``start_*``) before sample 0. After a
        deactivation the run carries on where it stood: y[k] is published again and the
        watchdog arms with the next fresh command (the start counts are not waited for again).
        Only an inactive loop is activated (else nothing happens).
        """
        if self.state is not _INACTIVE:
            return
        self._go(RigEvent.ACTIVATE)
        if not self._started:
            self.status_text = 'waiting for graph'
            self._gate.begin(self._wall())
            return
        self.status_text = 'fault' if self.safety.faulted else 'running'
        if self._profile_done(self.k):
            self._finish()
        elif self.params.timing == 'lockstep' or self._k_stop is not None:
            self._begin_lockstep(self._k_stop)
        else:
            self._begin_realtime()

    def deactivate(self) -> None:
        """Stop applying commands, with 0 V on the valves (the node's deactivate).

        If the loop has applied a command since it was activated, the backend is stepped once
        more at 0 V (a target is sent ``COMMAND(k, 0 V)``: a lock-step target's DAC then
        holds 0 V, a real-time target applies it and its own watchdog holds it) and the
        ``RIG_APPLIED`` record of that sample says 0 V in the safe state; its measurement is
        kept for the next activation. Then no sample is stepped or published until
        :meth:`activate`; a latched fault stays latched. A loop not running (inactive, done,
        ending, closed) is left as it is.

        Raises
        ------
        RigBackendError
            If that last 0 V step fails (the valves are then the target's watchdog's).
        """
        if not self.can(RigEvent.DEACTIVATE):
            return                # DONE: the profile is over and the backend closed
        stepped = self._stepped_since_activate and self.state is not _START
        self._stepped_since_activate = False
        self.safety.disarm()
        self._go(RigEvent.DEACTIVATE)
        self.status_text = 'inactive'
        if stepped:
            u = np.zeros(2)
            y = np.asarray(self.backend.step(u), dtype=np.float64)
            self.k += 1
            self._y = y
            self._publish_applied(self.k - 1, u, lockstep=True, safe=True)
            if self._profile_done(self.k):
                self._finish()                  # the 0 V step was the profile's last

    # ------------------------------------------------------------------ start
    def _guard(self, step: Callable[[], None]) -> None:
        """Run ``step``; a backend error releases the valves and ends the process (4)."""
        if self.state is _EXIT:
            return
        try:
            step()
        except RigBackendError as exc:
            self._backend_error(exc)

    def _backend_error(self, exc: RigBackendError) -> None:
        self._log.error(f'backend error: {exc}; valves released')
        self.status_text = 'backend error'
        self.publish_status(force=True, message=f'backend error: {exc}')
        self._end(EXIT_BACKEND_ERROR, linger=False, event=RigEvent.BACKEND_ERROR)

    def _open_backend(self) -> None:
        self._y = np.asarray(self.backend.open(), dtype=np.float64)
        dt_s = float(self.backend.dt_s)
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise RigBackendError(f'backend dt_s must be > 0 after open(), got {dt_s!r}')
        self.dt_s = dt_s
        self.n_steps = self._profile_length()
        self.safety.max_lag_samples = self._command_window()
        if self.n_steps is not None:        # the run's statistics, allocated before sample 0
            self.stats.reserve(self.n_steps)

    def _open(self) -> None:
        """Open, activate and wait for the graph (the first tick of a loop never opened)."""
        self.open()
        self.activate()
        self._wait_for_start()

    def _wait_for_start(self) -> None:
        n_sub, n_pub = self._connections()
        verdict = self._gate.check(n_sub, n_pub, self._wall())
        self.status_text = self._gate.label
        if verdict == GO:
            self._run()
        elif verdict == TIMEOUT:
            self._log.error(self._gate.message)
            self.publish_status(force=True, message=self._gate.message)
            self._end(EXIT_START_TIMEOUT, linger=False)
        else:
            self.publish_status()

    def _run(self) -> None:
        self._started = True
        self.stats.t_run0 = self._wall()                # lock-step: reset at k = 0's command
        self.status_text = 'running'
        self._log.info(
            f'running {self.params.timing}, dt = {self.dt_s * 1e3:g} ms, '
            f'{self.n_steps if self.n_steps is not None else "endless"} samples')
        if self.params.timing == 'lockstep':
            self._begin_lockstep(None)
        else:
            warm = self.params.realtime_warmup_samples
            if warm > 0:               # lock-step until every node has done its first samples
                self.safety.set_timeout(max(self.params.limits.command_timeout_s,
                                            WARMUP_WATCHDOG_S))
                self._begin_lockstep(warm)
            else:
                self._begin_realtime()

    # ------------------------------------------------------------------ lock-step
    def _begin_lockstep(self, k_stop: Optional[int]) -> None:
        self._go(RigEvent.RUN_LOCKSTEP)
        self._k_stop = k_stop
        self._first_deadline = (self._wall() + self.params.first_command_timeout_s
                                if self.params.first_command_timeout_s > 0 else None)
        if self._stop_at(self.k):
            self._lockstep_done()
            return
        t1 = time.perf_counter()
        self._publish_sample(self.k, self._y)
        self.stats.step_s[0] += time.perf_counter() - t1
        self._t_wait0 = time.perf_counter()
        self.safety.check_measurement(self._y)
        self._check_fault()

    def _stop_at(self, k: int) -> bool:
        return self._profile_done(k) or (self._k_stop is not None and k >= self._k_stop)

    def _check_fault(self) -> None:
        """Lock-step wait: the watchdog, the first-command timeout and a latched fault."""
        state = self.state
        if state is _REALTIME:
            return
        if state is not _LOCKSTEP:
            self.publish_status()
            return
        k = self.k
        safety = self.safety
        if not safety.faulted and not safety.check_watchdog():
            if (safety.watchdog_deadline() is None and self._first_deadline is not None
                    and k == 0 and self._wall() > self._first_deadline):
                safety.latch('watchdog', 'no first command within '
                             f'first_command_timeout_s = '
                             f'{self.params.first_command_timeout_s:g} s')
        if safety.faulted:
            self._publish_applied(k, np.zeros(2), lockstep=True)
            self._go(RigEvent.FAULT)            # hold (until reset_fault) or end the process
            self._report_fault(k)
            return
        if self._cmd_stamp == k:            # the command came before y[k] was checked
            self._step_lockstep()
            return
        self.publish_status()

    def _report_fault(self, k: int) -> None:
        """Log and report the fault latched at sample k; with exit_on_fault end with 3."""
        self.status_text = 'fault'
        self._log.error(f'rig fault at sample {k}: {self.safety.fault_reason}; valves at 0 V')
        self.publish_status(force=True)
        if self.params.exit_on_fault:
            self._end(EXIT_FAULT, linger=True)

    def _resume(self) -> None:
        """After a reset in lock-step: publish y[k] again and wait for its command."""
        self._go(RigEvent.RESET)
        k = self.k
        self.stats.forget_publication(k)
        self._cmd_stamp = None if self._cmd_stamp == k else self._cmd_stamp
        self._publish_sample(k, self._y)
        self._t_wait0 = time.perf_counter()

    def _step_lockstep(self) -> None:
        """Step with the command stamped k; publish y[k+1] first, then RIG_APPLIED of k."""
        perf = time.perf_counter
        prof = self.stats.step_s
        k = self.k
        t2 = perf()
        if k == 0:
            self.stats.t_run0 = self._wall()            # steps/s from the first command on
        else:
            prof[1] += t2 - self._t_wait0
        u = self.safety.output()
        y = np.asarray(self.backend.step(u), dtype=np.float64)
        self._stepped_since_activate = True
        t3 = perf()
        prof[3] += t3 - t2
        k_backend = self.backend.sample
        if k_backend is not None and k_backend > k + 1:
            # A target on its own clock (a real-time warm-up) answered with a later sample:
            # label y by it; the warm-up still takes its number of steps.
            if self._k_stop is not None:
                self._k_stop += k_backend - k - 1
            k = k_backend
        else:
            k += 1
        self.k = k
        self._y = y
        done = self._stop_at(k)
        if not done:
            self._publish_sample(k, y)                  # y[N] is not published at the end
        t4 = perf()
        prof[0] += t4 - t3
        self._publish_applied(k - 1, u, lockstep=True)
        if not done:
            self.safety.check_measurement(y)            # a crossing faults sample k
        prof[2] += perf() - t4
        self._t_wait0 = perf()
        self.publish_status()
        if done:
            self._lockstep_done()
        elif self.safety.faulted:
            self._check_fault()

    def _lockstep_done(self) -> None:
        if self._k_stop is not None and not self._profile_done(self.k):
            self.safety.set_timeout(None)               # the warm-up is over: real time
            self._begin_realtime()
        else:
            self._finish()

    # ------------------------------------------------------------------ real time
    def _begin_realtime(self) -> None:
        self._go(RigEvent.RUN_REALTIME)
        self.stats.begin_realtime()
        self._publish_sample(self.k, self._y)
        self.safety.check_measurement(self._y)
        self._schedule.start(self.dt_s)

    def _tick_realtime(self) -> None:
        """Step the samples whose tick is due (:class:`RealtimeSchedule`), then report."""
        self._schedule.run(self._step_realtime)
        if self.state is _REALTIME:
            self.publish_status()

    def _step_realtime(self) -> bool:
        """Step sample k -> k + 1 with the newest command; return whether still real time."""
        safety = self.safety
        safety.check_watchdog()
        u = safety.output()
        y = np.asarray(self.backend.step(u), dtype=np.float64)
        self._stepped_since_activate = True
        k = self.k + 1
        k_backend = self.backend.sample
        if k_backend is not None and k_backend > k:
            # The target ran on its own clock while this step was late: y is its sample
            # k_backend, and the samples in between were never measured (a gap downstream).
            self._schedule.skip(k_backend - k)
            k = k_backend
        self.k = k
        self._y = y
        done = self._profile_done(k)
        if not done:
            self._publish_sample(k, y)
        self._publish_applied(k - 1, u)
        if safety.faulted and self.status_text != 'fault':    # latched since the last report
            self._report_fault(k - 1)
            if self.state is not _REALTIME:
                return False                            # lingering before exit 3
        if done:
            self._finish()
            return False
        safety.check_measurement(y)
        return True

    # ------------------------------------------------------------------ the end
    def _finish(self) -> None:
        self._go(RigEvent.FINISH)
        self.status_text = 'profile complete'
        st = self.timing_stats()
        self._log.info(
            f'profile complete: {self.k} samples, '
            f'{st.get("steps_per_s", float("nan")):.0f} steps/s, '
            f'latency p50 {st.get("latency_p50_ms", float("nan")):.3f} ms '
            f'p99 {st.get("latency_p99_ms", float("nan")):.3f} ms')
        self.publish_status(force=True, message='profile complete')
        self.backend.close()
        if self.params.exit_at_end:
            self._end(EXIT_OK, linger=True)

    def _tick_done(self) -> None:
        self.publish_status(message='profile complete')

    def _end(self, code: int, linger: bool, event: RigEvent = RigEvent.EXIT) -> None:
        """End the process with ``code``, after ``exit_linger_s`` if ``linger``."""
        if linger and self.params.exit_linger_s > 0:
            self._go(RigEvent.LINGER)
            self._exit_pending = code
            self._exit_at = self._wall() + self.params.exit_linger_s
            return
        self._go(event)
        self.exit_code = code
        self.backend.close()

    def _tick_linger(self) -> None:
        if self._wall() >= self._exit_at:
            if self._exit_pending == EXIT_FAULT:
                self.publish_status(force=True)
            self._end(self._exit_pending, linger=False)

    # ------------------------------------------------------------------ publishing
    def _publish_sample(self, k: int, y: np.ndarray) -> None:
        self.stats.published(k, self._wall())
        p = self.params
        self._publish_sample_cb(k, y, p.publish_clock and k % p.clock_period_samples == 0)

    def _publish_applied(self, k: int, u: np.ndarray, lockstep: bool = False,
                         safe: bool = False) -> None:
        age, lat = self.stats.applied(k, self._cmd_stamp, lockstep)
        self._publish_applied_cb(k, (float(u[0]), float(u[1]), float(age), lat,
                                     1.0 if safe or self.safety.faulted else 0.0))

    def timing_stats(self) -> Dict[str, Any]:
        """Return the timing statistics so far (latency quantiles, command ages, overruns)."""
        return self.stats.summary(self.k, self._schedule.overruns)

    def diagnostic_values(self) -> Dict[str, Any]:
        """Return the status values: state, counters, timing, then the backend's own."""
        c = self.safety.counters
        values: Dict[str, Any] = {
            'state': self.status_text, 'timing': self.params.timing,
            'sample_index': self.k, 'n_steps': self.n_steps,
            'safe_state': int(self.safety.faulted),
            'fault_kind': self.safety.fault_kind or '',
            'commands': c.commands, 'rejected_nonfinite': c.rejected_nonfinite,
            'rejected_malformed': self.malformed, 'clamped': c.clamped,
            'stale': c.stale, 'future': c.future, 'faults': sum(c.faults.values())}
        values.update(self.timing_stats())
        for key, val in self.backend.diagnostics().items():   # the backend's own counters
            values[key if key not in values else f'backend.{key}'] = val
        return values

    def publish_status(self, force: bool = False, message: Optional[str] = None) -> None:
        """Report the status (at most every ``diagnostics_period_s`` unless ``force``).

        In real time the routine status is not built in the tick: it is marked due
        (:attr:`status_due`) and :meth:`command` reports it right after the next command is
        taken, in the slack before the next tick (a fault is reported at once).
        """
        now = self._wall()
        if not force and now - self._t_last_diag < self.params.diagnostics_period_s:
            return
        if not force and self.state is _REALTIME and not self.safety.faulted:
            self.status_due = True      # built and sent after the next command (the slack)
            return
        self._t_last_diag = now
        self.status_due = False
        if self.safety.faulted:
            level, text = 'error', f'fault: {self.safety.fault_reason}'
        else:
            level, text = 'ok', message or self.status_text
        self._report(level, text, self.diagnostic_values(), self.k)


def _nothing(loop: RigLoop) -> None:
    """Do nothing (the tick of a loop that has ended or is closed)."""


#: What a tick does in each state. The loop keeps the current state's entry from one
#: transition to the next, so a tick does not look its state up.
_TICK_OF: Dict[RigState, Callable[[RigLoop], None]] = {
    RigState.OPEN: RigLoop._open, RigState.INACTIVE: RigLoop.publish_status,
    RigState.START: RigLoop._wait_for_start, RigState.LOCKSTEP: RigLoop._check_fault,
    RigState.REALTIME: RigLoop._tick_realtime, RigState.FAULT: RigLoop.publish_status,
    RigState.DONE: RigLoop._tick_done, RigState.LINGER: RigLoop._tick_linger,
    RigState.EXIT: _nothing, RigState.CLOSED: _nothing}
