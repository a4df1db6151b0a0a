"""Rig-side safety: command clamping, NaN rejection, watchdog, limits, latch, reset, e-stop.

Pure Python (no rclpy), so the rig node of the simulated rig and of the real-rig driver share
one tested implementation. Time is an injected wall clock (``clock() -> seconds``), so the
watchdog is tested with a fake clock.

The supervisor's rules (see ``docs/timing.md``):

- A command is *valid* if both voltages are finite. An invalid command is counted and reported,
  never applied, and does not feed the watchdog.
- A valid command is clamped to ``+-voltage_max_v`` (counted when it had to be).
- A valid command with a newer sample stamp than the last one is *fresh*: it feeds the watchdog.
- A command must be stamped within a plausible window around the rig's own sample ``k`` (when the
  caller says which sample that is): never after ``k`` (no command can be computed from a
  sample not yet published: counted *future*), and not more than ``max_lag_samples`` before it
  nor before sample 0 (counted *stale*), so that one rogue stamp cannot make every later,
  correct command stale.
- The watchdog is armed by the first fresh command (or :meth:`SafetySupervisor.arm`). When
  armed and no fresh command came for ``command_timeout_s`` of wall time, it latches a fault;
  the fault text says how many commands came meanwhile and were refused, by reason (a
  controller whose commands are all stamped in the future or too old is alive but refused,
  which is another repair than a dead one).
- Every command leaves its verdict in :attr:`SafetySupervisor.verdict` (``'applied'``,
  ``'clamped'``, ``'non-finite'``, ``'future'``, ``'stale'``), for the caller's log summary.
- A measurement beyond a limit (tension, tension difference, chamber or load pressure,
  cylinder stroke) or not finite latches a fault.
- :meth:`SafetySupervisor.estop` latches a fault at once.
- While a fault is latched the applied voltages are 0 V. Only :meth:`SafetySupervisor.reset`
  clears the latch, and it refuses while the last measurement is still beyond a limit. After a
  reset the watchdog waits for the next fresh command before it re-arms.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

from hoist_msgs_py.channels import Y_CHAMBER, Y_LOAD, Y_POSITION, Y_TENSION
from hoist_msgs_py.contract import RIG_MEASUREMENT


class SafetyConfigError(ValueError):
    """A safety parameter is invalid; the message names it and the rule broken."""


@dataclass(frozen=True)
class SafetyLimits:
    """Limits the rig enforces on itself.

    Parameters
    ----------
    voltage_max_v : float
        Servo-valve command saturation, V (the paper's u_max = 10 V).
    command_timeout_s : float
        Watchdog: longest wall time without a fresh command, s.
    tension_max_n : float
        Largest admissible rope tension |F_zi|, N.
    tension_difference_max_n : float
        Largest admissible |F_z1 - F_z2|, N.
    pressure_max_pa : float
        Largest admissible chamber pressure p_ij and |load pressure P_Li|, Pa.
    stroke_max_m : float
        Largest admissible |x_pi| (0 at mid-stroke), m.
    """

    voltage_max_v: float = 10.0
    command_timeout_s: float = 0.020
    tension_max_n: float = 5000.0
    tension_difference_max_n: float = 2500.0
    pressure_max_pa: float = 16.0e6
    stroke_max_m: float = 0.075

    def __post_init__(self) -> None:
        for name in ('voltage_max_v', 'command_timeout_s', 'tension_max_n',
                     'tension_difference_max_n', 'pressure_max_pa', 'stroke_max_m'):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise SafetyConfigError(f'{name} must be a finite number > 0, got {value!r}')


def clamp_command(u_v: Sequence[float], voltage_max_v: float) -> Tuple[np.ndarray, bool]:
    """Clamp a valve command to ``+-voltage_max_v``.

    Returns
    -------
    u : numpy.ndarray
        The clamped command, float64 (2,).
    clamped : bool
        Whether any value had to be clamped.

    Raises
    ------
    ValueError
        If the command is not two finite values (callers reject those first).
    """
    u = np.asarray(u_v, dtype=np.float64)
    if u.shape != (2,):
        raise ValueError(f'a valve command is two finite voltages, got {u_v!r}')
    a, b = u.tolist()           # two floats: numpy's clip costs more than it clips here
    if not (math.isfinite(a) and math.isfinite(b)):
        raise ValueError(f'a valve command is two finite voltages, got {u_v!r}')
    ca = min(max(a, -voltage_max_v), voltage_max_v)
    cb = min(max(b, -voltage_max_v), voltage_max_v)
    return np.array((ca, cb)), ca != a or cb != b


@functools.lru_cache(maxsize=16)
def _channel_bounds(limits: SafetyLimits) -> np.ndarray:
    """Return the largest admissible |y_j| of every measurement channel (inf: no limit)."""
    bound = np.full(len(RIG_MEASUREMENT.channels), np.inf)
    bound[list(Y_TENSION)] = limits.tension_max_n
    bound[list(Y_CHAMBER + Y_LOAD)] = limits.pressure_max_pa
    bound[list(Y_POSITION)] = limits.stroke_max_m
    return bound


def limit_violation(y: np.ndarray, limits: SafetyLimits) -> Optional[str]:
    """Return why measurement ``y`` (RIG_MEASUREMENT order) is beyond a limit, or None."""
    y = np.asarray(y, dtype=np.float64)
    # One vector test for the usual case (a NaN fails it too); the channel is named below.
    if (np.abs(y) <= _channel_bounds(limits)).all() and abs(
            y[Y_TENSION[0]] - y[Y_TENSION[1]]) <= limits.tension_difference_max_n:
        return None
    if not np.all(np.isfinite(y)):
        bad = [RIG_MEASUREMENT.channels[j].name for j in np.flatnonzero(~np.isfinite(y))]
        return f'measurement not finite: {", ".join(bad)}'
    for i, j in enumerate(Y_TENSION, start=1):
        if abs(y[j]) > limits.tension_max_n:
            return (f'tension_{i} = {y[j]:.1f} N beyond tension_max_n '
                    f'= {limits.tension_max_n:.1f} N')
    diff = y[Y_TENSION[0]] - y[Y_TENSION[1]]
    if abs(diff) > limits.tension_difference_max_n:
        return (f'tension difference = {diff:.1f} N beyond tension_difference_max_n '
                f'= {limits.tension_difference_max_n:.1f} N')
    for j in Y_CHAMBER + Y_LOAD:
        if abs(y[j]) > limits.pressure_max_pa:
            return (f'{RIG_MEASUREMENT.channels[j].name} = {y[j]:.4g} Pa beyond '
                    f'pressure_max_pa = {limits.pressure_max_pa:.4g} Pa')
    for i, j in enumerate(Y_POSITION, start=1):
        if abs(y[j]) > limits.stroke_max_m:
            return (f'cylinder_position_{i} = {y[j]:.4f} m beyond stroke_max_m '
                    f'= {limits.stroke_max_m:.4f} m')
    return None


@dataclass
class SafetyCounters:
    """What the supervisor counted since it was built."""

    commands: int = 0
    rejected_nonfinite: int = 0
    clamped: int = 0
    stale: int = 0
    future: int = 0
    faults: Dict[str, int] = field(default_factory=dict)


#: Why a command was refused, in the order the fault text and the log summary list them
#: (``'malformed'`` is the caller's: a message the contract refused before it got here).
REFUSAL_REASONS = ('malformed', 'non-finite', 'stale', 'future')


def refusal_text(counts: Dict[str, int]) -> str:
    """Return ``'37 future, 2 stale'`` for a count per reason (zero counts left out)."""
    order = list(REFUSAL_REASONS) + sorted(set(counts) - set(REFUSAL_REASONS))
    return ', '.join(f'{counts[r]} {r}' for r in order if counts.get(r, 0) > 0)


class SafetySupervisor:
    """The rig's safety state machine (see the module docstring for the rules).

    Parameters
    ----------
    limits : SafetyLimits
        What to enforce.
    clock : callable
        Wall clock, seconds (``time.monotonic`` in the node, a fake in tests).
    max_lag_samples : int, optional
        Oldest command accepted, in samples before the rig's own sample (see
        :meth:`command`); None: no lower bound but the last command's stamp.
    """

    def __init__(self, limits: SafetyLimits, clock: Callable[[], float],
                 max_lag_samples: Optional[int] = None) -> None:
        if max_lag_samples is not None and not (isinstance(max_lag_samples, int)
                                                and max_lag_samples >= 0):
            raise SafetyConfigError(f'max_lag_samples must be an int >= 0, got '
                                    f'{max_lag_samples!r}')
        self.limits = limits
        self.max_lag_samples = max_lag_samples
        #: The watchdog time in force (``limits.command_timeout_s`` unless :meth:`set_timeout`).
        self.timeout_s = limits.command_timeout_s
        self._clock = clock
        self.counters = SafetyCounters()
        self._u = np.zeros(2)
        self._u_stamp: Optional[int] = None
        self._last_fresh_s: Optional[float] = None
        self._fault: Optional[str] = None
        self._fault_kind: Optional[str] = None
        self._last_violation: Optional[str] = None
        self.events: List[str] = []
        #: The verdict on the last command (see the module docstring), None before the first.
        self.verdict: Optional[str] = None
        #: Commands refused since the last fresh one (or the last reset), by reason.
        self.refused_since_fresh: Dict[str, int] = {}

    # ------------------------------------------------------------------ state
    @property
    def faulted(self) -> bool:
        """Return whether a fault is latched (valves held at 0 V)."""
        return self._fault is not None

    @property
    def fault_reason(self) -> Optional[str]:
        """Return the latched fault's reason, or None."""
        return self._fault

    @property
    def fault_kind(self) -> Optional[str]:
        """Return the latched fault's kind (watchdog, limit, estop), or None."""
        return self._fault_kind

    @property
    def armed(self) -> bool:
        """Return whether the watchdog is armed."""
        return self._last_fresh_s is not None

    @property
    def command_stamp(self) -> Optional[int]:
        """Return the sample stamp of the newest valid command, or None."""
        return self._u_stamp

    def seconds_since_fresh(self) -> Optional[float]:
        """Return the wall time since the last fresh command, or None if not armed."""
        return None if self._last_fresh_s is None else self._clock() - self._last_fresh_s

    # ----------------------------------------------------------------- inputs
    def command(self, u_v: Sequence[float], stamp_k: int, now_k: Optional[int] = None) -> bool:
        """Take a valve command stamped with sample ``stamp_k``.

        Parameters
        ----------
        u_v : sequence of float
            The two valve voltages, V.
        stamp_k : int
            The sample the command was computed from.
        now_k : int, optional
            The newest sample the rig has published; with it, a command stamped after ``now_k``
            is refused as *future* and one stamped before ``now_k - max_lag_samples`` as
            *stale*.

        Returns
        -------
        bool
            True if the command was valid and fresh (it feeds the watchdog).
        """
        self.counters.commands += 1
        u = np.asarray(u_v, dtype=np.float64)
        if u.shape != (2,) or not all(map(math.isfinite, u.tolist())):
            self.counters.rejected_nonfinite += 1
            return self._refuse('non-finite')
        if now_k is not None and stamp_k > now_k:
            self.counters.future += 1
            return self._refuse('future')
        if ((self._u_stamp is not None and stamp_k <= self._u_stamp) or stamp_k < 0
                or (now_k is not None and self.max_lag_samples is not None
                    and stamp_k < now_k - self.max_lag_samples)):
            self.counters.stale += 1
            return self._refuse('stale')
        c, clamped = clamp_command(u, self.limits.voltage_max_v)
        if clamped:
            self.counters.clamped += 1
        self.verdict = 'clamped' if clamped else 'applied'
        self.refused_since_fresh = {}
        self._u = c
        self._u_stamp = int(stamp_k)
        self._last_fresh_s = self._clock()
        return True

    def _refuse(self, reason: str) -> bool:
        self.verdict = reason
        self.note_refused(reason)
        return False

    def note_refused(self, reason: str) -> None:
        """Count a command refused before it got here (``'malformed'``) for the fault text."""
        self.refused_since_fresh[reason] = self.refused_since_fresh.get(reason, 0) + 1

    def arm(self) -> None:
        """Arm the watchdog now, as if a fresh command had just arrived."""
        self._last_fresh_s = self._clock()

    def disarm(self) -> None:
        """Forget the newest command and the watchdog's arming; a latched fault stays.

        The rig node calls it when it leaves the lifecycle state *active*: 0 V until the next
        fresh command, and the watchdog arms again with that command.
        """
        self._u = np.zeros(2)
        self._u_stamp = None
        self._last_fresh_s = None
        self.refused_since_fresh = {}

    def check_watchdog(self) -> bool:
        """Latch a watchdog fault if no fresh command came in time; return whether faulted."""
        if self._fault is None and self._last_fresh_s is not None:
            age = self._clock() - self._last_fresh_s
            if age > self.timeout_s:
                refused = self.refused_since_fresh
                n = sum(refused.values())
                tail = (f'; {n} command{"s" if n != 1 else ""} refused meanwhile: '
                        f'{refusal_text(refused)}' if n else '; no command came meanwhile')
                self._latch('watchdog', f'watchdog: no fresh command for {age * 1e3:.1f} ms '
                            f'(timeout {self.timeout_s * 1e3:.1f} ms; last command stamped '
                            f'{self._u_stamp}){tail}')
        return self.faulted

    def watchdog_deadline(self) -> Optional[float]:
        """Return the wall time at which the watchdog fires, or None if it cannot fire."""
        if self._fault is not None or self._last_fresh_s is None:
            return None
        return self._last_fresh_s + self.timeout_s

    def set_timeout(self, timeout_s: Optional[float] = None) -> None:
        """Use another watchdog time (None: back to ``limits.command_timeout_s``).

        If the watchdog is armed it is re-armed now, so a shorter time does not fire at once.
        """
        if timeout_s is not None and not (math.isfinite(timeout_s) and timeout_s > 0):
            raise SafetyConfigError(f'watchdog timeout must be > 0, got {timeout_s!r}')
        self.timeout_s = self.limits.command_timeout_s if timeout_s is None else timeout_s
        if self._last_fresh_s is not None:
            self._last_fresh_s = self._clock()

    def check_measurement(self, y: np.ndarray) -> bool:
        """Latch a limit fault if ``y`` is beyond a limit; return whether faulted."""
        self._last_violation = limit_violation(y, self.limits)
        if self._last_violation is not None and self._fault is None:
            self._latch('limit', f'limit: {self._last_violation}')
        return self.faulted

    def estop(self) -> None:
        """Latch an e-stop fault at once."""
        if self._fault is None:
            self._latch('estop', 'e-stop requested')

    def reset(self) -> Tuple[bool, str]:
        """Clear a latched fault if its cause is gone.

        Returns
        -------
        ok : bool
            Whether the rig is now free of faults.
        message : str
            What happened, for the Trigger response.
        """
        if self._fault is None:
            return True, 'no fault latched'
        if self._last_violation is not None:
            return False, f'reset refused: still {self._last_violation}'
        old = self._fault
        self._fault = None
        self._fault_kind = None
        self._u = np.zeros(2)              # 0 V until the next fresh command
        self._u_stamp = None               # a re-sent command of the same sample is fresh
        self._last_fresh_s = None          # re-arm with the next fresh command
        self.refused_since_fresh = {}
        self.events.append(f'reset (was: {old})')
        return True, f'fault cleared (was: {old})'

    # ---------------------------------------------------------------- outputs
    def output(self) -> np.ndarray:
        """Return the voltages to apply now: 0 V while faulted, else the newest command."""
        if self._fault is not None or self._u_stamp is None:
            return np.zeros(2)
        return self._u.copy()

    def latch(self, kind: str, reason: str) -> None:
        """Latch a fault of ``kind`` (watchdog, limit, estop, ...) unless one is latched."""
        if self._fault is None:
            self._latch(kind, reason)

    def _latch(self, kind: str, reason: str) -> None:
        self._fault = reason
        self._fault_kind = kind
        self.counters.faults[kind] = self.counters.faults.get(kind, 0) + 1
        self.events.append(reason)
