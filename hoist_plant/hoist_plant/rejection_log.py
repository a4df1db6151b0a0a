"""The rig's summary of refused and clamped valve commands: one WARN line per period at most.

Pure (no rclpy). While refusals keep coming, :class:`RejectionLog` logs the counts by reason
since its last line and the newest offender, at most every :data:`REJECTION_LOG_PERIOD_S`;
the status counts every one (:class:`hoist_plant.safety.SafetySupervisor`).
"""

from __future__ import annotations

import math
from typing import Any, Callable, Dict

from hoist_plant.safety import refusal_text

__all__ = ['REJECTION_LOG_PERIOD_S', 'RejectionLog']

#: At most one WARN line summing up refused (and clamped) commands per this wall time, s.
REJECTION_LOG_PERIOD_S = 1.0


class RejectionLog:
    """Counts refused (and clamped) commands and logs their summary when one is due.

    Parameters
    ----------
    clock : callable
        Wall clock, s.
    log : logger
        Has ``warning(text)`` (an rclpy logger).
    period_s : float
        Shortest wall time between two lines, s.
    """

    def __init__(self, clock: Callable[[], float], log: Any,
                 period_s: float = REJECTION_LOG_PERIOD_S) -> None:
        self._wall = clock
        self._log = log
        self.period_s = period_s
        self._counts: Dict[str, int] = {}       # by reason since the last line
        self._newest = ''
        self._t_line = -math.inf

    def note(self, reason: str, what: str) -> None:
        """Count a command refused for ``reason`` (or ``'clamped'``); log if a line is due."""
        self._counts[reason] = self._counts.get(reason, 0) + 1
        self._newest = f'{reason}: {what}'
        self.flush()

    def flush(self) -> None:
        """Log the counts since the last line if there are any and the period has passed."""
        if not self._counts:
            return
        now = self._wall()
        if now - self._t_line < self.period_s:
            return
        since = ('' if not math.isfinite(self._t_line)
                 else f' in the last {now - self._t_line:.1f} s')
        refused = {r: n for r, n in self._counts.items() if r != 'clamped'}
        parts = []
        if refused:
            parts.append(f'{sum(refused.values())} refused ({refusal_text(refused)})')
        if self._counts.get('clamped'):
            parts.append(f'{self._counts["clamped"]} clamped')
        self._log.warning(f'valve commands{since}: {", ".join(parts)}; newest: '
                          f'{self._newest}')
        self._t_line = now
        self._counts = {}
