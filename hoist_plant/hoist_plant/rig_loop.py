"""The rig loop: lock-step and real-time timing, safety and statistics, without ROS.

:class:`RigLoop` is the state machine of the rig (the ``Pid`` half of the control_toolbox
split; :class:`hoist_plant.rig_node.RigNode` is the ``PidROS`` half). It never waits and never
spins: the node calls it from its callbacks and the process owns the executor
(:func:`hoist_msgs_py.node_runtime.run_node`), so several nodes can share one executor.
Clock, publishing, logging and the graph's connection counts are injected, as
:class:`hoist_plant.safety.SafetySupervisor` takes its clock.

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
the state is :data:`RESET_WAITING` until a command is applied again, then ``running``.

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
loop behind its schedule steps up to :data:`CATCH_UP_STEPS` samples per timer call while a step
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
from hoist_plant.safety import SafetyLimits, SafetySupervisor, refusal_text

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
#: Real time: samples stepped at most per timer call when the loop is behind its schedule
#: and a step is cheap (rcl skips the periods a late timer missed).
CATCH_UP_STEPS = 2
#: At most one WARN line summing up refused (and clamped) commands per this wall time, s.
REJECTION_LOG_PERIOD_S = 1.0
#: The state after a successful reset until a command is applied again.
RESET_WAITING = 'reset: waiting for a fresh command'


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


class _Series:
    """A growing numpy series (amortised doubling): the status reads it without a list copy.

    The rig's status reads every latency and command age of the run twice a second; from a
    list that was a conversion of 30 000 floats (0.7 ms here at the end of the paper profile)
    on top of the quantiles, in the 1 ms tick.
    """

    __slots__ = ('_buf', '_n')

    def __init__(self, dtype: Any) -> None:
        self._buf = np.empty(1024, dtype=dtype)
        self._n = 0

    def reserve(self, n: int) -> None:
        """Hold ``n`` values without growing, every page touched now (not in a tick)."""
        if n > self._buf.size:
            buf = np.zeros(n, dtype=self._buf.dtype)
            buf[:] = 0                              # fault the pages in before sample 0
            buf[:self._n] = self._buf[:self._n]
            self._buf = buf

    def append(self, value: float) -> None:
        if self._n == self._buf.size:
            self._buf = np.concatenate([self._buf, np.empty_like(self._buf)])
        self._buf[self._n] = value
        self._n += 1

    def __len__(self) -> int:
        return self._n

    def since(self, start: int) -> np.ndarray:
        """Return a view of the values from index ``start`` on."""
        return self._buf[start:self._n]


class RigLoop:
    """Timing, safety and statistics of the rig, driven by callbacks (see the module docstring).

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
        # Provisional until the backend is open (a driver learns both from its target).
        self.n_steps: Optional[int] = self._profile_length()
        self.k = 0
        self.state = 'starting'
        self.phase = 'open'  # open, inactive, start, lockstep, realtime, fault, done, linger, exit
        self.exit_code: Optional[int] = None
        self.malformed = 0
        # The rejection summary: counts by reason since the last WARN line, newest offender.
        self._rej: Dict[str, int] = {}
        self._rej_newest: str = ''
        self._t_rej_log = -math.inf
        self._y: Optional[np.ndarray] = None
        self._cmd_stamp: Optional[int] = None        # newest valid command's sample
        self._t_pub: Dict[int, float] = {}           # k -> wall time y[k] was published
        self._latency_s = _Series(np.float64)        # sample-to-command latencies received
        self._ages = _Series(np.int64)               # age of the applied command, per sample
        self._lat_of_k: Dict[int, float] = {}        # k -> latency of the command stamped k
        self._overruns = 0
        self._t_last_diag = -math.inf
        #: Real time: the routine status is due; :meth:`command` sends it once the next
        #: command is in (the slack before the next tick), not the tick.
        self.status_due = False
        self._t_run0: Optional[float] = None
        self._t0_start = 0.0
        self._t_met: Optional[float] = None
        self._released = False                        # start.hold: rig/start was called
        self._first_deadline: Optional[float] = None
        self._k_stop: Optional[int] = None
        self._t_wait0 = 0.0
        self._t_next = 0.0
        self._exit_at: Optional[float] = None
        self._exit_pending: Optional[int] = None
        # Lock-step time per step, s summed: publish y+clock, wait for the command (k >= 1),
        # apply (safety + RIG_APPLIED), backend step + limit check.
        self._profile_s = [0.0, 0.0, 0.0, 0.0]
        self._rt_from = (0, 0)          # real time: statistics from the end of the warm-up
        self._started = False           # sample 0 has been published (start counts met)
        self._stepped_since_activate = False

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
        if not self.safety.command(u_v, k, now_k=self.k):
            self._note_rejection(self.safety.verdict or 'refused',
                                 f'command stamped {k} (rig at sample {self.k})')
            return False
        if self.safety.verdict == 'clamped':
            self._note_rejection('clamped', f'command stamped {k} (rig at sample {self.k})')
        if self.state == RESET_WAITING:
            self.state = 'running'
        self._cmd_stamp = k
        t_pub = self._t_pub.pop(k, None)
        if t_pub is not None:
            lat = now - t_pub
            self._latency_s.append(lat)
            self._lat_of_k[k] = lat
        if self.phase == 'lockstep' and k == self.k and not self.safety.faulted:
            self._guard(self._step_lockstep)
        if self.status_due:
            self.publish_status(force=True)     # real time: the routine status, in the slack
        return True

    def reject_malformed(self, reason: str) -> None:
        """Count a valve command the contract refused (logged in the rejection summary)."""
        self.malformed += 1
        self.safety.note_refused('malformed')
        self._note_rejection('malformed', reason)

    def _note_rejection(self, reason: str, what: str) -> None:
        """Count a refused or clamped command; log the summary if one is due."""
        self._rej[reason] = self._rej.get(reason, 0) + 1
        self._rej_newest = f'{reason}: {what}'
        self._log_rejections()

    def _log_rejections(self) -> None:
        """Log one WARN line with the counts since the last one, at most every second."""
        if not self._rej:
            return
        now = self._wall()
        if now - self._t_rej_log < REJECTION_LOG_PERIOD_S:
            return
        since = ('' if not math.isfinite(self._t_rej_log)
                 else f' in the last {now - self._t_rej_log:.1f} s')
        refused = {r: n for r, n in self._rej.items() if r != 'clamped'}
        parts = []
        if refused:
            parts.append(f'{sum(refused.values())} refused ({refusal_text(refused)})')
        if self._rej.get('clamped'):
            parts.append(f'{self._rej["clamped"]} clamped')
        self._log.warning(f'valve commands{since}: {", ".join(parts)}; newest: '
                          f'{self._rej_newest}')
        self._t_rej_log = now
        self._rej = {}

    def reset_fault(self) -> Tuple[bool, str]:
        """Clear a latched fault (the reset service); in lock-step y[k] is published again."""
        was_faulted = self.safety.faulted
        ok, message = self.safety.reset()
        self._log.info(f'reset_fault: {message}')
        if ok and was_faulted and self.state == 'fault':
            self.state = RESET_WAITING         # 'running' again with the next applied command
        if ok and self.phase == 'fault':
            self._resume()
        self.publish_status(force=True)
        return ok, message

    def release_start(self) -> Tuple[bool, str]:
        """Let a rig held by ``start_hold`` begin (the start service); idempotent."""
        if self.phase not in ('open', 'start'):
            return True, f'already started (state {self.state})'
        self._released = True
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
        self._guard(self._tick)

    def close(self) -> None:
        """Release the backend (idempotent)."""
        self.backend.close()

    # ------------------------------------------------------------------ lifecycle
    def open(self) -> None:
        """Open the backend and wait, inactive, for :meth:`activate` (the node's configure).

        Without it the first :meth:`tick` opens the backend and starts at once (the loop on
        its own, as the unit tests drive it).

        Raises
        ------
        RigBackendError
            If the backend cannot be opened (a driver: target unreachable, handshake refused).
        """
        self._open_backend()
        self.phase = 'inactive'
        self.state = 'inactive'

    def activate(self) -> None:
        """Apply commands from now on (the node's activate); see :meth:`deactivate`.

        The first activation waits for the graph (``start_*``) before sample 0. After a
        deactivation the run carries on where it stood: y[k] is published again and the
        watchdog arms with the next fresh command (the start counts are not waited for again).
        """
        if self.phase != 'inactive':
            return
        if not self._started:
            self.state = 'waiting for graph'
            self.phase = 'start'
            self._t0_start = self._wall()
            self._t_met = None
            return
        self.state = 'fault' if self.safety.faulted else 'running'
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
        :meth:`activate`; a latched fault stays latched.

        Raises
        ------
        RigBackendError
            If that last 0 V step fails (the valves are then the target's watchdog's).
        """
        if self.phase in ('inactive', 'exit', 'linger', 'open', 'done'):
            return                # 'done': the profile is over and the backend closed
        stepped = (self._stepped_since_activate
                   and self.phase in ('lockstep', 'realtime', 'fault'))
        self._stepped_since_activate = False
        self.safety.disarm()
        self.phase = 'inactive'
        self.state = 'inactive'
        if stepped:
            u = np.zeros(2)
            y = np.asarray(self.backend.step(u), dtype=np.float64)
            self.k += 1
            self._y = y
            self._publish_applied(self.k - 1, u, lockstep=True, safe=True)
            if self._profile_done(self.k):
                self._finish()                  # the 0 V step was the profile's last

    # ------------------------------------------------------------------ the machine
    def _guard(self, step: Callable[[], None]) -> None:
        """Run ``step``; a backend error releases the valves and ends the process (4)."""
        if self.phase == 'exit':
            return
        try:
            step()
        except RigBackendError as exc:
            self._log.error(f'backend error: {exc}; valves released')
            self.state = 'backend error'
            self.publish_status(force=True, message=f'backend error: {exc}')
            self._end(EXIT_BACKEND_ERROR, linger=False)

    def _tick(self) -> None:
        self._log_rejections()
        phase = self.phase
        if phase == 'open':
            self._open()
        elif phase == 'start':
            self._wait_for_start()
        elif phase == 'lockstep':
            self._check_fault()
        elif phase == 'realtime':
            self._tick_realtime()
        elif phase in ('fault', 'inactive'):
            self.publish_status()
        elif phase == 'done':
            self.publish_status(message='profile complete')
        elif phase == 'linger':
            if self._wall() >= self._exit_at:
                if self._exit_pending == EXIT_FAULT:
                    self.publish_status(force=True)
                self._end(self._exit_pending, linger=False)

    def _open_backend(self) -> None:
        self._y = np.asarray(self.backend.open(), dtype=np.float64)
        dt_s = float(self.backend.dt_s)
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise RigBackendError(f'backend dt_s must be > 0 after open(), got {dt_s!r}')
        self.dt_s = dt_s
        self.n_steps = self._profile_length()
        self.safety.max_lag_samples = self._command_window()
        if self.n_steps is not None:        # the run's statistics, allocated before sample 0
            self._latency_s.reserve(self.n_steps + 1)
            self._ages.reserve(self.n_steps + 1)

    def _open(self) -> None:
        self._open_backend()
        self.state = 'waiting for graph'
        self.phase = 'start'
        self._t0_start = self._wall()
        self._wait_for_start()

    def _wait_for_start(self) -> None:
        p = self.params
        n_sub, n_pub = self._connections()
        met = n_sub >= p.start_measurement_subscribers and n_pub >= p.start_command_publishers
        now = self._wall()
        held = p.start_hold and not self._released
        self.state = 'waiting for rig/start' if met and held else 'waiting for graph'
        if met and held:
            met = False
            self._t_met = now if self._t_met is None else self._t_met   # settle meanwhile
            if p.start_timeout_s > 0 and now - self._t0_start > p.start_timeout_s:
                msg = (f'not released within start.timeout_s = {p.start_timeout_s:g} s '
                       '(start.hold: nobody called rig/start)')
                self._log.error(msg)
                self.publish_status(force=True, message=msg)
                self._end(EXIT_START_TIMEOUT, linger=False)
                return
            self.publish_status()
            return
        if met:
            self._t_met = now if self._t_met is None else self._t_met
            if now - self._t_met >= p.start_settle_s:
                self._run()
                return
        else:
            self._t_met = None
        if p.start_timeout_s > 0 and now - self._t0_start > p.start_timeout_s:
            msg = (f'graph not connected after {p.start_timeout_s:g} s: measurement has '
                   f'{n_sub} of {p.start_measurement_subscribers} subscriptions, valve command '
                   f'{n_pub} of {p.start_command_publishers} publishers')
            self._log.error(msg)
            self.publish_status(force=True, message=msg)
            self._end(EXIT_START_TIMEOUT, linger=False)
            return
        self.publish_status()

    def _run(self) -> None:
        self._started = True
        self._t_run0 = self._wall()                     # lock-step: reset at k = 0's command
        self.state = 'running'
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
        self.phase = 'lockstep'
        self._k_stop = k_stop
        self._first_deadline = (self._wall() + self.params.first_command_timeout_s
                                if self.params.first_command_timeout_s > 0 else None)
        if self._stop_at(self.k):
            self._lockstep_done()
            return
        t1 = time.perf_counter()
        self._publish_sample(self.k, self._y)
        self._profile_s[0] += time.perf_counter() - t1
        self._t_wait0 = time.perf_counter()
        self.safety.check_measurement(self._y)
        self._check_fault()

    def _stop_at(self, k: int) -> bool:
        return self._profile_done(k) or (self._k_stop is not None and k >= self._k_stop)

    def _check_fault(self) -> None:
        """Lock-step wait: the watchdog, the first-command timeout and a latched fault."""
        if self.phase == 'realtime':
            return
        if self.phase != 'lockstep':
            self.publish_status()
            return
        k = self.k
        if not self.safety.faulted and not self.safety.check_watchdog():
            if (self.safety.watchdog_deadline() is None and self._first_deadline is not None
                    and k == 0 and self._wall() > self._first_deadline):
                self.safety.latch('watchdog', 'no first command within '
                                  f'first_command_timeout_s = '
                                  f'{self.params.first_command_timeout_s:g} s')
        if self.safety.faulted:
            self._publish_applied(k, np.zeros(2), lockstep=True)
            self._fault()
            return
        if self._cmd_stamp == k:            # the command came before y[k] was checked
            self._step_lockstep()
            return
        self.publish_status()

    def _fault(self) -> None:
        """Lock-step: report a latched fault; hold (until reset_fault) or end the process."""
        self.phase = 'fault'
        self._report_fault(self.k)

    def _report_fault(self, k: int) -> None:
        """Log and report the fault latched at sample k; with exit_on_fault end with 3."""
        self.state = 'fault'
        self._log.error(f'rig fault at sample {k}: {self.safety.fault_reason}; valves at 0 V')
        self.publish_status(force=True)
        if self.params.exit_on_fault:
            self._end(EXIT_FAULT, linger=True)

    def _resume(self) -> None:
        """After a reset in lock-step: publish y[k] again and wait for its command."""
        self.phase = 'lockstep'
        k = self.k
        self._t_pub.pop(k, None)
        self._cmd_stamp = None if self._cmd_stamp == k else self._cmd_stamp
        self._publish_sample(k, self._y)
        self._t_wait0 = time.perf_counter()

    def _step_lockstep(self) -> None:
        """Step with the command stamped k; publish y[k+1] first, then RIG_APPLIED of k."""
        perf = time.perf_counter
        prof = self._profile_s
        k = self.k
        t2 = perf()
        if k == 0:
            self._t_run0 = self._wall()                 # steps/s from the first command on
        else:
            prof[1] += t2 - self._t_wait0
        u = self.safety.output()
        y = np.asarray(self.backend.step(u), dtype=np.float64)
        self._stepped_since_activate = True
        t3 = perf()
        prof[3] += t3 - t2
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
        self.phase = 'realtime'
        k = self.k
        self._rt_from = (len(self._ages), len(self._latency_s))
        self._t_run0 = self._wall()
        self._publish_sample(k, self._y)
        self.safety.check_measurement(self._y)
        self._t_next = self._wall() + self.dt_s

    def _tick_realtime(self) -> None:
        """Step the samples whose tick is due, at most :data:`CATCH_UP_STEPS` per call.

        The first step of a call is due within half a period of its time (the timer's phase
        is not the schedule's); a further one, catching up, only once its time has come. With
        half a period for both, a timer near half a period off the schedule (where the
        warm-up's last command may leave it) took two steps in one call, the first one's
        command then a tick late: up to half the ticks late at the same CPU.
        """
        for i in range(CATCH_UP_STEPS):
            t0 = self._wall()
            slack = 0.5 * self.dt_s if i == 0 else 0.0
            if self.phase != 'realtime' or t0 < self._t_next - slack:
                break
            self._step_realtime()
            if self._wall() - t0 > self.dt_s:
                break           # a slow step: take the callbacks (commands) before the next
        if self.phase == 'realtime':
            self.publish_status()

    def _step_realtime(self) -> None:
        now = self._wall()
        dt = self.dt_s
        # The tick of sample k -> k + 1.
        if now - self._t_next > dt:
            self._overruns += 1
        was_faulted = self.safety.faulted
        self.safety.check_watchdog()
        u = self.safety.output()
        y = np.asarray(self.backend.step(u), dtype=np.float64)
        self._stepped_since_activate = True
        k = self.k + 1
        k_backend = self.backend.sample
        if k_backend is not None and k_backend > k:
            # The target ran on its own clock while this step was late: y is its sample
            # k_backend, and the samples in between were never measured (a gap downstream).
            self._t_next += (k_backend - k) * dt
            k = k_backend
        self.k = k
        self._y = y
        self._t_next += dt
        done = self._profile_done(k)
        if not done:
            self._publish_sample(k, y)
        self._publish_applied(k - 1, u)
        if self.safety.faulted and not was_faulted:
            self._report_fault(k - 1)
            if self.phase != 'realtime':
                return                                  # lingering before exit 3
        if done:
            self._finish()
            return
        self.safety.check_measurement(y)

    # ------------------------------------------------------------------ the end
    def _finish(self) -> None:
        self.state = 'profile complete'
        self.phase = 'done'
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

    def _end(self, code: int, linger: bool) -> None:
        """End the process with ``code``, after ``exit_linger_s`` if ``linger``."""
        if linger and self.params.exit_linger_s > 0:
            self.phase = 'linger'
            self._exit_pending = code
            self._exit_at = self._wall() + self.params.exit_linger_s
            return
        self.phase = 'exit'
        self.exit_code = code
        self.backend.close()

    # ------------------------------------------------------------------ publishing
    def _publish_sample(self, k: int, y: np.ndarray) -> None:
        self._t_pub[k] = self._wall()
        p = self.params
        self._publish_sample_cb(k, y, p.publish_clock and k % p.clock_period_samples == 0)
        if len(self._t_pub) > 4096:                   # commands that never came
            for old in sorted(self._t_pub)[:2048]:
                del self._t_pub[old]

    def _publish_applied(self, k: int, u: np.ndarray, lockstep: bool = False,
                         safe: bool = False) -> None:
        age = -1 if self._cmd_stamp is None else k - self._cmd_stamp
        lat = self._lat_of_k.pop(k, math.nan)
        if lockstep:
            lat = math.nan
        self._ages.append(age)
        self._publish_applied_cb(k, (float(u[0]), float(u[1]), float(age), lat,
                                     1.0 if safe or self.safety.faulted else 0.0))
        if len(self._lat_of_k) > 4096:
            self._lat_of_k.clear()

    def timing_stats(self) -> Dict[str, Any]:
        """Return the timing statistics so far (latency quantiles, command ages, overruns)."""
        i_age, i_lat = self._rt_from
        lat = self._latency_s.since(i_lat)
        ages = self._ages.since(i_age)
        valid = ages[ages >= 0] if ages.size else ages
        out: Dict[str, Any] = {'latency_n': int(lat.size), 'overruns': self._overruns,
                               'ticks': int(ages.size)}
        if lat.size:
            p50, p99 = np.percentile(lat, (50, 99))         # one partition for both
            out.update(latency_p50_ms=float(p50 * 1e3), latency_p99_ms=float(p99 * 1e3),
                       latency_max_ms=float(lat.max() * 1e3))
        if valid.size:
            out.update(share_age_ge_1=float(np.mean(valid >= 1)),
                       share_age_ge_2=float(np.mean(valid >= 2)),
                       max_age_samples=int(valid.max()))
        if self._t_run0 is not None and self.k > 1:
            k0 = 1 if self.params.timing == 'lockstep' else self.params.realtime_warmup_samples
            out['steps_per_s'] = (self.k - k0) / max(self._wall() - self._t_run0, 1e-9)
        if self.params.timing == 'lockstep' and self.k > 1:
            n = self.k - 1
            p = self._profile_s
            out.update(step_publish_us=p[0] / n * 1e6, step_wait_command_us=p[1] / n * 1e6,
                       step_apply_us=p[2] / n * 1e6, step_backend_us=p[3] / n * 1e6)
        return out

    def diagnostic_values(self) -> Dict[str, Any]:
        """Return the status values: state, counters, timing, then the backend's own."""
        c = self.safety.counters
        values: Dict[str, Any] = {
            'state': self.state, 'timing': self.params.timing,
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
        if not force and self.phase == 'realtime' and not self.safety.faulted:
            self.status_due = True      # built and sent after the next command (the slack)
            return
        self._t_last_diag = now
        self.status_due = False
        if self.safety.faulted:
            level, text = 'error', f'fault: {self.safety.fault_reason}'
        else:
            level, text = 'ok', message or self.state
        self._report(level, text, self.diagnostic_values(), self.k)
