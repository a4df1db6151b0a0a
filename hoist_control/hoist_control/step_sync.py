r"""The controller's step synchronisation: estimate matching, observer fallback, bumpless ramp.

The step protocol of ``docs/architecture.md`` has the controller compute, for the measurement
y[k],

.. math:: u[k] = \mathrm{core.update}(y[k], \hat\Delta[k-1], \hat d_h[k-1])

with the estimates the observers stamped k-1 (zeros at the first sample of a run). In a node
graph the measurement and the estimates arrive in any order; :class:`StepSync` is the state
machine that makes the graph compute exactly what the offline loop computes:

- **matching**: y[k] is buffered until every used observer's estimate of k-1 is there; then
  the command is computed and handed to ``publish(k, stamp, u)``. After a gap (a real-time
  target ran on: y[j] then y[k], j < k - 1, and no sample between was measured, so none was
  estimated) the estimate of j, the previous measured sample, stands for that of k-1;
- **fallback**: an observer that stays silent for ``estimate_timeout_s`` (the caller's timer
  calls :meth:`StepSync.wait_timeout`) is marked silent and zero estimates are used for it
  (plain BC for that part), never stale ones, with a warning; the first fresh estimate brings
  it back;
- **bumpless ramp**: the first sample of a controller joining a run in progress (k > 0), or of
  a core rebuilt at run time, starts a ramp: the output moves by at most
  ``u_max dt / restart_ramp_s`` per sample, from the last command (0 V after a start), until
  it meets the core's output.

It is the control_toolbox ``Pid`` half of the ``controller`` node (``PidROS`` is
:mod:`hoist_control.controller_node`): no rclpy, no executor. The caller injects the clock
(``time.monotonic``), the publisher (a callable), the logger (``warning`` / ``info`` / ``error``
with ``throttle_duration_sec``, as an rclpy logger has) and the wait timer (an object with
``reset()`` and ``cancel()``, as an rclpy timer has; the caller makes its callback call
:meth:`StepSync.wait_timeout`). The offline loop (:mod:`hoist_experiments.offline`) uses the same
object when it runs in Python and is proved equal to it in its compiled form.
"""

from __future__ import annotations

import collections
import math
import time
from typing import Any, Callable, Dict, Optional, Sequence, Tuple

import numpy as np

from hoist_control.registry import OBSERVERS, OBSERVERS_USED

__all__ = ['StepSync', 'ObserverLink', 'OBSERVERS', 'OBSERVERS_USED', 'MAX_PENDING',
           'MAX_ESTIMATES']

# The observers a controller can use (in the order of the core's arguments) and those each
# controller uses: the one list of controllers, hoist_control.registry.
#: Measurements buffered at most while waiting for estimates (older ones are dropped).
MAX_PENDING = 1000
#: Estimates kept per observer: those stamped more than this many samples before the newest
#: one are dropped (only the estimate of k-1 is ever used).
MAX_ESTIMATES = 64


class _NullLog:
    """A logger that says nothing (the default of :class:`StepSync`)."""

    def warning(self, *args: Any, **kwargs: Any) -> None:
        """Say nothing."""

    info = error = warning


class _NullTimer:
    """A wait timer that never fires (the caller calls :meth:`StepSync.wait_timeout`)."""

    def reset(self) -> None:
        """Do nothing."""

    cancel = reset


class ObserverLink:
    """The controller's side of one observer: its estimates by sample and its health."""

    __slots__ = ('name', 'used', 'silent', 'estimates', 'received', 'fallbacks',
                 'fallback_samples', 'last_k')

    def __init__(self, name: str) -> None:
        self.name = name
        self.used = False
        self.silent = False
        self.estimates: Dict[int, np.ndarray] = {}
        self.received = 0
        self.fallbacks = 0
        self.fallback_samples = 0
        self.last_k = -1


class StepSync:
    """Estimate matching, silent-observer fallback and bumpless ramp of one controller core.

    Parameters
    ----------
    core : object
        ``core.update(y, delta_hat, d_hat, samples=n) -> u`` (2,), n the samples since the
        previous update (more than one after a gap), and ``core.reset()``.
    uses : sequence of str
        The observers the core uses (a subset of :data:`OBSERVERS`).
    dt_s : float
        Sample period, s.
    max_voltage_v : float
        u_max, V (the ramp's slope is ``max_voltage_v * dt_s / restart_ramp_s``).
    restart_ramp_s : float
        Length of the bumpless ramp, s (0: no ramp).
    publish : callable
        ``publish(k, stamp, u)`` with the command of sample k (``stamp`` as given with y[k]).
    clock : callable
        Wall clock, s (for the wait time in the warnings).
    log : logger, optional
        An rclpy-like logger; silent if None.
    timer : object, optional
        The wait timer (``reset()`` starts it, ``cancel()`` stops it).
    """

    def __init__(self, core: Any, uses: Sequence[str], dt_s: float, max_voltage_v: float,
                 restart_ramp_s: float, publish: Callable[[int, Any, np.ndarray], None],
                 clock: Callable[[], float] = time.monotonic, log: Any = None,
                 timer: Any = None, throttle_s: float = 1.0) -> None:
        self.core = core
        self.dt_s = float(dt_s)
        self.max_voltage_v = float(max_voltage_v)
        self.restart_ramp_s = float(restart_ramp_s)
        self.links: Dict[str, ObserverLink] = {name: ObserverLink(name) for name in OBSERVERS}
        self.used: Tuple[ObserverLink, ...] = ()
        self.set_uses(uses)
        self.timer = timer if timer is not None else _NullTimer()
        self._publish_cb = publish
        self._clock = clock
        self._log = log if log is not None else _NullLog()
        self._throttle_s = throttle_s
        self.pending: collections.deque = collections.deque()
        self._k_done: Optional[int] = None      # the last sample computed (gap length)
        self.last_measurement: Optional[int] = None
        self.u_last = np.zeros(2)
        self.waiting = False
        self._wait_t0 = 0.0
        self._zeros = np.zeros(2)
        self._ramp_step_v = 0.0
        self._ramp_left = 0
        self.dropped = 0
        self.nonfinite = 0
        self.commands = 0
        self.ramps = 0
        self.cost_ns_sum = 0
        self.cost_ns_max = 0
        self.cost_n = 0

    # ------------------------------------------------------------------ configuration
    def set_uses(self, uses: Sequence[str]) -> None:
        """Set the observers the core uses."""
        for name, link in self.links.items():
            link.used = name in uses
        self.used = tuple(ln for ln in self.links.values() if ln.used)

    def rebuild(self, core: Any, uses: Sequence[str], ramp: bool) -> None:
        """Take a new core (a run-time change); start a bumpless ramp if ``ramp``."""
        self.core = core
        self.set_uses(uses)
        if ramp:
            self.start_ramp()
        else:
            self._ramp_left = 0
        if self.pending:
            self.process()          # a sample may have waited for an observer now unused

    @property
    def silent(self) -> Tuple[str, ...]:
        """The names of the used observers that are silent now."""
        return tuple(ln.name for ln in self.used if ln.silent)

    # ------------------------------------------------------------------ intake
    def measurement(self, k: int, stamp: Any, y: np.ndarray, verdict: str = 'ok') -> None:
        """Take y[k] (``verdict`` as :meth:`hoist_msgs_py.node_runtime.SampleOrder.accept`).

        ``'first'`` and ``'restart'``: no estimate of k-1 is expected for this sample;
        ``'restart'`` (sample 0 after later samples) resets the core, the buffer and the
        estimates of the old run; ``'first'`` with k > 0 (joining a run in progress) starts a
        bumpless ramp from 0 V.
        """
        if verdict == 'restart':
            self._log.info('sample 0 after later samples: new run, controller state reset')
            self.pending.clear()
            self.core.reset()
            self._ramp_left = 0
            self.u_last[:] = 0.0
            for ln in self.links.values():
                # Keep an estimate of the new run's sample 0 if it came first; drop the old run's.
                e0 = ln.estimates.get(0)
                ln.estimates.clear()
                if e0 is not None:
                    ln.estimates[0] = e0
        elif verdict == 'first' and k != 0:
            self._log.info(f'first sample is {k}: joining a run in progress, bumpless start '
                           'from 0 V')
            self.start_ramp()
        last = self.last_measurement
        self.last_measurement = k
        if len(self.pending) >= MAX_PENDING:
            self.pending.popleft()
            self.dropped += 1
        # (k, stamp, y, first, j): 'first' = no estimate of k-1 can be expected for this
        # sample; j = the previous measured sample (k - 1 but after a gap).
        j = last if last is not None and last < k - 1 else k - 1
        self.pending.append((k, stamp, y, verdict in ('first', 'restart'), j))
        self.process()

    def estimate(self, name: str, k: int, values: np.ndarray) -> None:
        """Take the estimate of observer ``name`` stamped k."""
        link = self.links[name]
        link.received += 1
        link.last_k = k
        est = link.estimates
        est[k] = values
        est.pop(k - MAX_ESTIMATES, None)            # older ones are never asked for again
        if len(est) > 2 * MAX_ESTIMATES:            # stamps far apart (gaps, a new run)
            for old in sorted(est)[:len(est) - MAX_ESTIMATES]:
                del est[old]
        last = self.last_measurement
        if link.silent and last is not None and k >= last - 1:
            link.silent = False
            self._log.info(f'{link.name} is back (estimate of sample {k}): using its '
                           'estimates again', throttle_duration_sec=self._throttle_s)
        if self.waiting and self.pending and self.pending[0][4] <= k < self.pending[0][0]:
            self.process()

    # ------------------------------------------------------------------ the step
    def process(self) -> None:
        """Compute every buffered sample whose estimates are there (or given up on)."""
        pending = self.pending
        while pending:
            t0 = time.perf_counter_ns()
            k, stamp, y, first, j = pending[0]
            prev = (self._zeros, self._zeros)
            if self.used and not first:
                prev = self._previous_estimates(k, j)
                if prev is None:
                    if not self.waiting:
                        self.waiting = True
                        self._wait_t0 = self._clock()
                        self.timer.reset()
                    return
            if self.waiting:
                self.waiting = False
                self.timer.cancel()
            pending.popleft()
            # After a gap the core's difference quotient and integral span the missed samples.
            gap = 1 if first or self._k_done is None or k <= self._k_done else k - self._k_done
            u = self.core.update(y, prev[0], prev[1], samples=gap)
            self._k_done = k
            self._emit(k, stamp, u)
            cost = time.perf_counter_ns() - t0
            self.cost_ns_sum += cost
            self.cost_n += 1
            if cost > self.cost_ns_max:
                self.cost_ns_max = cost

    @staticmethod
    def _stamp_for(ln: ObserverLink, k: int, j: int) -> Optional[int]:
        """Return the stamp of ``ln``'s estimate to use for y[k], None if none has arrived.

        k-1, else the newest in [j, k-1] (j: the previous measured sample).
        """
        est = ln.estimates
        if (k - 1) in est:
            return k - 1
        for i in range(k - 2, j - 1, -1):
            if i in est:
                return i
        return None

    def _previous_estimates(self, k: int, j: int) -> Optional[Tuple[np.ndarray, np.ndarray]]:
        """Return (delta_hat[k-1], d_hat[k-1]), zeros for unused or silent observers.

        After a gap (``j`` < k-1, the previous measured sample) the newest estimate stamped in
        [j, k-1] stands for that of k-1. None if a live observer's has not arrived yet
        (nothing is consumed).
        """
        used = self.used
        stamps = []
        for ln in used:
            i = self._stamp_for(ln, k, j)
            if i is None and not ln.silent:
                return None                     # keep waiting (the caller starts the timeout)
            stamps.append(i)
        out = [self._zeros, self._zeros]
        for ln, i in zip(used, stamps):
            e = None if i is None else ln.estimates.pop(i, None)
            if e is not None:
                out[OBSERVERS.index(ln.name)] = e
                if ln.silent:
                    ln.silent = False
                    self._log.info(f'{ln.name} is back: using its estimates again',
                                   throttle_duration_sec=self._throttle_s)
            else:
                ln.fallback_samples += 1        # silent: zeros, never a stale value
        return out[0], out[1]

    def wait_timeout(self) -> Tuple[str, ...]:
        """Give up waiting: mark every live observer still missing silent; go on with zeros.

        The caller's wait timer calls this ``estimate_timeout_s`` after the wait began.
        Returns the names of the observers marked silent now.
        """
        self.timer.cancel()
        if not (self.waiting and self.pending):
            return ()
        k, j = self.pending[0][0], self.pending[0][4]
        waited = self._clock() - self._wait_t0
        marked = []
        for ln in self.used:
            if not ln.silent and self._stamp_for(ln, k, j) is None:
                ln.silent = True
                ln.fallbacks += 1
                marked.append(ln.name)
                self._log.warning(
                    f'{ln.name} silent: no estimate of sample {k - 1} within '
                    f'{waited * 1e3:.0f} ms; using zero estimates for it (plain BC) until it '
                    f'is back ({ln.fallbacks} fallbacks so far)',
                    throttle_duration_sec=self._throttle_s)
        self.waiting = False
        self.process()
        return tuple(marked)

    def _emit(self, k: int, stamp: Any, u: np.ndarray) -> None:
        if not all(map(math.isfinite, u.tolist())):     # two values: no numpy call
            self.nonfinite += 1
            self._log.error(f'controller core returned {u} at sample {k}: not published (the '
                            'rig watchdog takes over)', throttle_duration_sec=self._throttle_s)
            return
        if self._ramp_left > 0:
            u = self._ramp(u)
        self.u_last[:] = u
        self._publish_cb(k, stamp, u)
        self.commands += 1

    # ------------------------------------------------------------------ bumpless start
    def start_ramp(self) -> None:
        """Start a bumpless ramp from the last command (no ramp if ``restart_ramp_s`` is 0)."""
        if self.restart_ramp_s <= 0.0:
            self._ramp_left = 0
            return
        self._ramp_step_v = self.max_voltage_v * self.dt_s / self.restart_ramp_s
        # At most 4 ramp lengths, then the core's output passes unchanged whatever it does.
        self._ramp_left = int(4 * self.restart_ramp_s / self.dt_s) + 1
        self.ramps += 1

    def _ramp(self, u: np.ndarray) -> np.ndarray:
        """Rate-limit ``u`` around the last command; end the ramp when it meets the core."""
        step = self._ramp_step_v
        lo = self.u_last - step
        hi = self.u_last + step
        limited = np.minimum(np.maximum(u, lo), hi)
        self._ramp_left -= 1
        if np.array_equal(limited, u):
            self._ramp_left = 0
        return limited

    # ------------------------------------------------------------------ diagnostics
    def diagnostic_values(self) -> Dict[str, Any]:
        """Return the counters of the synchronisation (and of each observer link)."""
        n = self.cost_n
        values: Dict[str, Any] = {
            'commands_published': self.commands,
            'measurements_dropped': self.dropped,
            'nonfinite_commands': self.nonfinite,
            'bumpless_ramps': self.ramps,
            'waiting_for_estimates': self.waiting,
            'step_mean_us': f'{self.cost_ns_sum / n / 1e3:.1f}' if n else 'nan',
            'step_max_us': f'{self.cost_ns_max / 1e3:.1f}' if n else 'nan',
        }
        for ln in self.links.values():
            values.update({
                f'{ln.name}.used': ln.used, f'{ln.name}.silent': ln.silent,
                f'{ln.name}.received': ln.received, f'{ln.name}.fallbacks': ln.fallbacks,
                f'{ln.name}.fallback_samples': ln.fallback_samples,
                f'{ln.name}.last_sample': ln.last_k})
        return values
