"""When the real-time rig steps: the schedule of sample ticks and its catch-up rule (pure).

The node's timer calls :meth:`RealtimeSchedule.run` every period dt; rcl skips the periods a
late timer missed, so a loop behind its schedule steps up to :data:`CATCH_UP_STEPS` samples per
call while a step costs less than a period, and counts a step more than a period late as an
overrun (``docs/timing.md``).
"""

from __future__ import annotations

from typing import Callable

__all__ = ['CATCH_UP_STEPS', 'RealtimeSchedule']

#: Samples stepped at most per timer call when the loop is behind its schedule.
CATCH_UP_STEPS = 2


class RealtimeSchedule:
    """The wall time each sample's step is due, and how many steps one timer call takes.

    Parameters
    ----------
    clock : callable
        Wall clock, s.
    """

    __slots__ = ('_wall', 'dt_s', 't_next', 'overruns')

    def __init__(self, clock: Callable[[], float]) -> None:
        self._wall = clock
        self.dt_s = 0.0
        #: Wall time the next sample's step is due, s.
        self.t_next = 0.0
        #: Steps taken more than a period after their time.
        self.overruns = 0

    def start(self, dt_s: float) -> None:
        """Start the schedule now: the first step is due one period from now."""
        self.dt_s = dt_s
        self.t_next = self._wall() + dt_s

    def skip(self, n: int) -> None:
        """Move the schedule on ``n`` samples the backend ran by itself (never stepped here).

        Never past the present: a target's samples also jump when measurements were lost or
        dropped before the host read them, and that is no lateness of this host's; moving the
        schedule by such a jump would stop the steps (and the commands) for n periods.
        """
        self.t_next = max(self.t_next, min(self.t_next + n * self.dt_s, self._wall()))

    def run(self, step: Callable[[], bool]) -> None:
        """Step the samples whose time has come, at most :data:`CATCH_UP_STEPS`.

        ``step() -> bool`` steps one sample and returns False once the loop has left real time.

        The first step of a call is due within half a period of its time (the timer's phase
        is not the schedule's); a further one, catching up, only once its time has come (with
        half a period for it too, a timer near half a period off the schedule would take two
        steps in one call, the first one's command then a tick late). After a step that took
        longer than a period the call ends: the callbacks (commands) come first.
        """
        wall = self._wall
        dt = self.dt_s
        for i in range(CATCH_UP_STEPS):
            t0 = wall()
            if t0 < self.t_next - (0.5 * dt if i == 0 else 0.0):
                break
            if wall() - self.t_next > dt:
                self.overruns += 1
            running = step()
            self.t_next += dt
            if not running or wall() - t0 > dt:
                break
