"""The real-time schedule's rule: a catch-up step only once its time has come."""

import pytest

from hoist_plant.realtime_schedule import CATCH_UP_STEPS, RealtimeSchedule

DT = 0.001


class World:
    """A fake wall clock and a step that takes ``cost_s`` of it."""

    def __init__(self, cost_s=0.0, steps_left=None):
        self.t = 10.0
        self.cost_s = cost_s
        self.steps = []
        self.steps_left = steps_left
        self.sched = RealtimeSchedule(lambda: self.t)
        self.sched.start(DT)                    # the first step is due at 10.001

    def step(self):
        self.steps.append(self.t)
        self.t += self.cost_s
        if self.steps_left is not None:
            self.steps_left -= 1
            return self.steps_left > 0
        return True

    def call_at(self, t):
        self.t = t
        n = len(self.steps)
        self.sched.run(self.step)
        return len(self.steps) - n


def test_the_first_step_of_a_call_is_due_within_half_a_period():
    w = World()
    assert w.call_at(10.0005 - 1e-6) == 0 and w.sched.t_next == pytest.approx(10.001)
    assert w.call_at(10.0005) == 1 and w.sched.t_next == pytest.approx(10.002)


@pytest.mark.parametrize('phase', [0.1, 0.49, 0.51, 0.9])
def test_a_timer_off_the_schedule_takes_one_step_per_call(phase):
    """With a jitter of +-40 us; near half a period off, a catch-up step within half a
    period would take two steps in some calls and none in others."""
    w = World()
    counts = [w.call_at(10.0 + (m + phase) * DT + (40e-6 if m % 2 else -40e-6))
              for m in range(1, 200)]
    assert set(counts[1:]) == {1}, counts
    assert w.sched.overruns == 0


def test_a_late_call_catches_up_only_the_steps_whose_time_has_come():
    w = World()
    assert w.call_at(10.001) == 1                       # due 10.001; next 10.002
    assert w.call_at(10.0035) == 2                      # 10.002 and 10.003 have come
    assert w.sched.overruns == 1                        # 10.002: 1.5 periods late
    assert w.call_at(10.0045) == 1                      # 10.004 only: 10.005 is not yet
    assert w.call_at(10.020) == CATCH_UP_STEPS          # far behind: at most two per call
    assert w.sched.overruns == 3 and w.sched.t_next == pytest.approx(10.007)


def test_a_slow_step_ends_the_call_and_a_step_that_leaves_real_time_too():
    w = World(cost_s=1.5 * DT)
    assert w.call_at(10.005) == 1                       # the commands come first
    w = World(steps_left=1)
    assert w.call_at(10.005) == 1                       # the loop left real time


def test_skipped_samples_move_the_schedule_on():
    w = World()
    w.t = 10.004                                # the step due at 10.001 is 3 periods late
    w.sched.skip(3)
    assert w.sched.t_next == pytest.approx(10.004)
    assert w.call_at(10.0034) == 0 and w.call_at(10.0036) == 1


def test_a_jump_of_the_target_s_samples_never_moves_the_schedule_past_now():
    """A step on time that finds the target 2100 samples on (measurements dropped before the
    host read them): the schedule used to move 2.1 s ahead, and no step, no measurement and
    no command followed for 2.1 s (a watchdog fault)."""
    w = World()

    def step_that_finds_a_jump():
        w.sched.skip(2100)
        return w.step()

    w.t = 10.001
    w.sched.run(step_that_finds_a_jump)
    assert w.sched.t_next == pytest.approx(10.002)
    assert w.call_at(10.002) == 1
    w.sched.skip(-5)                            # never backwards either
    assert w.sched.t_next == pytest.approx(10.003)
