"""Before sample 0: the graph's connection counts, ``rig/start``, the settle time (pure).

:class:`StartGate` says on each check whether the rig may publish sample 0 (``GO``), must wait
(``WAIT``) or has waited longer than ``start_timeout_s`` (``TIMEOUT``, with the reason), and
what it waits for (the status's state text).
"""

from __future__ import annotations

from typing import Optional

__all__ = ['GO', 'WAIT', 'TIMEOUT', 'StartGate']

GO, WAIT, TIMEOUT = 'go', 'wait', 'timeout'


class StartGate:
    """The start conditions of the rig (the rig node's ``start.*`` parameters).

    Parameters
    ----------
    measurement_subscribers, command_publishers : int
        Matched subscriptions of the measurement and publishers of the valve command to wait
        for.
    settle_s : float
        Wait this long once they are met (and released), s.
    timeout_s : float
        Give up after this long, s (0: never).
    hold : bool
        Wait also for :meth:`release` (the ``rig/start`` service).
    """

    def __init__(self, measurement_subscribers: int = 0, command_publishers: int = 0,
                 settle_s: float = 0.0, timeout_s: float = 0.0, hold: bool = False) -> None:
        self.measurement_subscribers = measurement_subscribers
        self.command_publishers = command_publishers
        self.settle_s = settle_s
        self.timeout_s = timeout_s
        self.hold = hold
        self.released = False
        #: What the rig waits for (the status's state text).
        self.label = 'waiting for graph'
        #: Why the last check timed out.
        self.message = ''
        self._t0 = 0.0
        self._t_met: Optional[float] = None

    def begin(self, now: float) -> None:
        """Start waiting at wall time ``now``."""
        self._t0 = now
        self._t_met = None

    def release(self) -> None:
        """Release the hold (``rig/start`` was called)."""
        self.released = True

    def check(self, n_sub: int, n_pub: int, now: float) -> str:
        """Return :data:`GO`, :data:`WAIT` or :data:`TIMEOUT` with these counts at ``now``.

        The settle time runs while the rig is held for ``rig/start``, so a release after it
        starts at once.
        """
        met = n_sub >= self.measurement_subscribers and n_pub >= self.command_publishers
        held = self.hold and not self.released
        self.label = 'waiting for rig/start' if met and held else 'waiting for graph'
        if met:
            self._t_met = now if self._t_met is None else self._t_met
            if not held and now - self._t_met >= self.settle_s:
                return GO
        else:
            self._t_met = None
        if self.timeout_s > 0 and now - self._t0 > self.timeout_s:
            if met and held:
                self.message = (f'not released within start.timeout_s = {self.timeout_s:g} s '
                                '(start.hold: nobody called rig/start)')
            else:
                self.message = (
                    f'graph not connected after {self.timeout_s:g} s: measurement has '
                    f'{n_sub} of {self.measurement_subscribers} subscriptions, valve command '
                    f'{n_pub} of {self.command_publishers} publishers')
            return TIMEOUT
        return WAIT
