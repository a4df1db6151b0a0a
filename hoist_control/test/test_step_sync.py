"""The controller's step synchronisation without rclpy: fake clock, publisher, logger, timer.

The behaviour checked is the one the node tests (test_controller_node.py) check through DDS:
commands wait for the estimates of k-1 and equal the core called directly, a silent observer
gives zero estimates and comes back, a late joiner ramps from 0 V, a new run resets.
"""

import subprocess
import sys

import numpy as np
import pytest

from hoist_control.controllers import CONTROLLERS, make_controller
from hoist_control.gains import Gains
from hoist_control.step_sync import MAX_PENDING, StepSync
from hoist_msgs_py.contract import RIG_MEASUREMENT
from hoist_observers.design_model import DesignModel

from controller_inputs import DESIGN, measurements  # noqa: E402,I100

USES = {'none': (), 'pi': (), 'bc': (), 'tdo_bc': ('tdo',), 'cdo_bc': ('cdo',),
        'mdobc': ('tdo', 'cdo')}      # written out here: a check of step_sync.OBSERVERS_USED
DT = 1e-3


def estimates(n, seed=2):
    rng = np.random.default_rng(seed)
    return rng.normal(0, 50, (n, 2)), rng.normal(0, 1e-3, (n, 2))


class FakeLog:
    def __init__(self):
        self.lines = []

    def warning(self, text, **kwargs):
        self.lines.append(('warn', text))

    def info(self, text, **kwargs):
        self.lines.append(('info', text))

    def error(self, text, **kwargs):
        self.lines.append(('error', text))


class FakeTimer:
    def __init__(self):
        self.running = False
        self.starts = 0

    def reset(self):
        self.running = True
        self.starts += 1

    def cancel(self):
        self.running = False


class Rig:
    """Collects the published commands; a fake wall clock."""

    def __init__(self, name='mdobc', ramp_s=0.05):
        self.t = 0.0
        self.commands = {}
        self.log = FakeLog()
        self.timer = FakeTimer()
        self.design = DesignModel.from_scenario_dict(DESIGN)
        self.sync = StepSync(make_controller(name, self.design, Gains(), DT), USES[name], DT,
                             self.design.max_voltage_v, ramp_s, self.publish,
                             clock=lambda: self.t, log=self.log, timer=self.timer)

    def publish(self, k, stamp, u):
        assert stamp == ('stamp', k)
        self.commands[k] = np.array(u)

    def y(self, k, y, verdict=None):
        self.sync.measurement(k, ('stamp', k), y, verdict or ('first' if k == 0 else 'ok'))

    def both(self, j, tdo, cdo):
        """Hand over both observers' estimates of sample j."""
        self.sync.estimate('tdo', j, tdo[j])
        self.sync.estimate('cdo', j, cdo[j])


@pytest.mark.parametrize('name', CONTROLLERS)
def test_commands_wait_for_estimates_of_k_minus_1_and_equal_the_core(name):
    n = 30
    ys = measurements(n)
    tdo, cdo = estimates(n)
    r = Rig(name)
    uses = USES[name]
    for k in range(n):
        late = k % 2 == 1 and uses
        if k and not late:
            r.both(k - 1, tdo, cdo)
        r.y(k, ys[k])
        if late:
            assert k not in r.commands and r.sync.waiting and r.timer.running
            r.both(k - 1, tdo, cdo)
        assert k in r.commands and not r.sync.waiting
    core = make_controller(name, r.design, Gains(), DT)
    z = np.zeros(2)
    for k in range(n):
        dl = tdo[k - 1] if k and 'tdo' in uses else z
        dh = cdo[k - 1] if k and 'cdo' in uses else z
        assert np.array_equal(r.commands[k], core.update(ys[k], dl, dh)), k
    assert r.sync.diagnostic_values()['commands_published'] == n


def test_after_a_gap_the_estimates_of_the_previous_measured_sample_are_used_at_once():
    # A real-time target ran on: y[5] then y[9]; nothing was measured (or estimated) between.
    # Waiting for estimates of 8, which never come, would hold the command until the
    # observers were given up as silent (estimate_timeout_s, 50 ms), past the rig's 20 ms
    # watchdog.
    n = 14
    ys = measurements(n)
    tdo, cdo = estimates(n)
    r = Rig('mdobc')
    ref = make_controller('mdobc', r.design, Gains(), DT)
    z = np.zeros(2)
    measured = [0, 1, 2, 3, 4, 5, 9, 10, 11, 12, 13]
    for i, k in enumerate(measured):
        if k:
            j = measured[i - 1]
            r.both(j, tdo, cdo)
        r.y(k, ys[k], 'gap' if k == 9 else None)
        assert k in r.commands and not r.sync.waiting and not r.timer.starts, k
        j = measured[i - 1] if k else None
        expected = ref.update(ys[k], tdo[j] if k else z, cdo[j] if k else z,
                              samples=k - j if k else 1)
        assert np.array_equal(r.commands[k], expected), k
    assert r.sync.silent == () and r.sync.diagnostic_values()['tdo.fallbacks'] == 0


def test_after_a_gap_a_later_estimate_is_waited_for_until_one_comes():
    ys = measurements(12)
    tdo, cdo = estimates(12)
    r = Rig('mdobc')
    for k in range(6):
        if k:
            r.both(k - 1, tdo, cdo)
        r.y(k, ys[k])
    r.y(9, ys[9], 'gap')                    # the observers have not answered y[5] yet
    assert 9 not in r.commands and r.sync.waiting
    r.sync.estimate('tdo', 5, tdo[5])
    assert 9 not in r.commands
    r.sync.estimate('cdo', 5, cdo[5])
    assert 9 in r.commands and not r.sync.waiting


def test_silent_observer_falls_back_to_zero_estimates_then_resumes():
    n = 12
    ys = measurements(n)
    tdo, cdo = estimates(n)
    r = Rig('mdobc')
    ref = make_controller('mdobc', r.design, Gains(), DT)
    z = np.zeros(2)
    for k in range(n):
        silent = 4 <= k <= 7                     # the CDO says nothing about 3..6
        if k:
            r.sync.estimate('tdo', k - 1, tdo[k - 1])
            if not silent:
                r.sync.estimate('cdo', k - 1, cdo[k - 1])
        r.y(k, ys[k])
        if silent and k == 4:
            assert k not in r.commands and r.timer.running
            r.t += 0.06
            assert r.sync.wait_timeout() == ('cdo',)
            assert r.sync.silent == ('cdo',)
            assert any(level == 'warn' and 'cdo silent' in text and 'sample 3' in text
                       for level, text in r.log.lines)
        assert k in r.commands, k
        expected = ref.update(ys[k], tdo[k - 1] if k else z,
                              z if (k == 0 or 4 <= k <= 7) else cdo[k - 1])
        assert np.array_equal(r.commands[k], expected), k
    d = r.sync.diagnostic_values()
    assert d['cdo.fallbacks'] == 1 and d['cdo.fallback_samples'] == 4
    assert d['cdo.silent'] is False and d['tdo.fallbacks'] == 0
    assert any('cdo is back' in text for _, text in r.log.lines)


def test_joining_mid_run_ramps_from_zero_and_a_start_at_sample_0_does_not():
    ys = measurements(40)
    ys[:, RIG_MEASUREMENT.index('tension_1')] += 1000.0     # PI asks for the full 10 V
    ys[:, RIG_MEASUREMENT.index('tension_2')] -= 1000.0
    for k0 in (0, 500):
        r = Rig('pi', ramp_s=0.01)
        for j, y in enumerate(ys):
            r.y(k0 + j, y, 'first' if j == 0 else 'ok')
        got = np.array([r.commands[k0 + j] for j in range(len(ys))])
        core = make_controller('pi', r.design, Gains(), DT)
        expected = np.array([core.update(y, np.zeros(2), np.zeros(2)) for y in ys])
        assert np.max(np.abs(expected)) == 10.0
        if k0 == 0:
            assert np.array_equal(got, expected)
            assert r.sync.ramps == 0
        else:
            step = 10.0 * DT / 0.01                            # u_max * dt / restart_ramp_s
            assert np.allclose(np.abs(got[:10]), step * np.arange(1, 11)[:, None])
            assert np.array_equal(got[10:], expected[10:])
            assert r.sync.ramps == 1


def test_a_rebuilt_core_ramps_from_the_last_command():
    ys = measurements(30)
    ys[:, RIG_MEASUREMENT.index('tension_1')] += 1000.0
    ys[:, RIG_MEASUREMENT.index('tension_2')] -= 1000.0
    r = Rig('none', ramp_s=0.01)
    for k in range(10):
        r.y(k, ys[k])
    assert np.array_equal(r.commands[9], np.zeros(2))          # 'none' gives 0 V
    r.sync.rebuild(make_controller('pi', r.design, Gains(), DT), (), ramp=True)
    for k in range(10, 30):
        r.y(k, ys[k])
    got = np.array([r.commands[k] for k in range(10, 20)])
    assert np.allclose(np.abs(got), 1.0 * np.arange(1, 11)[:, None])


def test_a_new_run_after_later_samples_resets_and_drops_the_old_runs_estimates():
    ys = measurements(8)
    tdo, _ = estimates(8, 5)
    r = Rig('tdo_bc')
    for k in range(6):
        if k:
            r.sync.estimate('tdo', k - 1, tdo[k - 1])
        r.y(k, ys[k])
    r.sync.estimate('tdo', 5, tdo[5])
    r.sync.estimate('tdo', 2, tdo[7])                          # a straggler stamped 2
    first = dict(r.commands)
    r.commands.clear()
    for k in range(3):
        if k:
            r.sync.estimate('tdo', k - 1, tdo[k - 1])
        r.y(k, ys[k], 'restart' if k == 0 else 'ok')
    assert [r.commands[k].tolist() for k in range(3)] == [first[k].tolist() for k in range(3)]
    assert not r.sync.links['tdo'].estimates


def test_a_nonfinite_command_is_not_published_and_the_buffer_is_bounded():
    class Bad:
        def update(self, y, dl, dh, samples=1):
            return np.array([np.nan, 0.0])

        def reset(self):
            pass

    published = []
    sync = StepSync(Bad(), (), DT, 10.0, 0.0, lambda k, s, u: published.append(k))
    sync.measurement(0, None, np.zeros(len(RIG_MEASUREMENT.channels)), 'first')
    assert published == [] and sync.nonfinite == 1
    waiting = StepSync(Bad(), ('tdo',), DT, 10.0, 0.0, lambda k, s, u: None)
    for k in range(1, MAX_PENDING + 6):
        waiting.measurement(k, None, np.zeros(len(RIG_MEASUREMENT.channels)), 'ok')
    assert len(waiting.pending) == MAX_PENDING and waiting.dropped == 5


def test_the_pure_objects_import_without_rclpy():
    code = ('import sys; sys.modules["rclpy"] = None; '
            'import hoist_control.step_sync, hoist_msgs_py.node_runtime; '
            'print("ok")')
    r = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.strip() == 'ok', r.stderr


def test_the_observers_each_controller_uses():
    from hoist_control.step_sync import OBSERVERS_USED
    assert OBSERVERS_USED == USES and set(OBSERVERS_USED) == set(CONTROLLERS)
