"""hoist-replay: recorded timing and /clock, bad flags, and the re-run-an-observer workflow."""

import json
import pathlib
import sys
import time

import numpy as np
import pytest

from hoist_msgs_py import contract as c
from hoist_msgs_py.bag_reader import read_run
from hoist_msgs_py.bag_writer import write_run
from hoist_msgs_py.replay_node import main as replay_main

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / 'hoist_msgs_py' / 'test'))
from rosproc import BIN, Procs, ros_env, wait_for  # noqa: E402
from synthetic import synthetic_run  # noqa: E402


@pytest.fixture(scope='module')
def bag(tmp_path_factory):
    path = tmp_path_factory.mktemp('replay') / 'orig'
    write_run(path, synthetic_run(1000, 'tdo_bc'))
    return path


class Listener:
    """An in-process node on its own context that notes when each sample was sent."""

    def __init__(self, domain_id):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState

        from hoist_msgs_py.ros_qos import qos_profile
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id,
                   signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        self.node = rclpy.create_node('listener', namespace='/hoist', context=self.context)
        self.y, self.clock = [], []
        # the publisher's send time (DDS source timestamp), not when this process got to it
        self.node.create_subscription(
            JointState, c.RIG_MEASUREMENT.name,
            lambda m, info: self.y.append((info['source_timestamp'] * 1e-9,
                                           m.header.stamp.sec * 10**9 + m.header.stamp.nanosec,
                                           m.position[-1])),
            qos_profile(c.SAMPLE_QOS, 2000))
        self.node.create_subscription(
            Clock, c.CLOCK.name,
            lambda m: self.clock.append(m.clock.sec * 10**9 + m.clock.nanosec),
            qos_profile(c.CLOCK_QOS, 2000))
        self.ex = SingleThreadedExecutor(context=self.context)
        self.ex.add_node(self.node)

    def spin_until(self, cond, timeout_s):
        end = time.monotonic() + timeout_s
        while time.monotonic() < end and not cond():
            self.ex.spin_once(timeout_sec=0.01)
        return cond()

    def close(self):
        import rclpy
        self.ex.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def _replay_and_listen(tmp_path, domain, bag, *flags, expect):
    env = ros_env(domain)
    listener = Listener(domain)
    procs = Procs(env, tmp_path)
    try:
        p = procs.start([BIN / 'hoist-replay', bag, '--wait-for-subscribers', '1',
                         '--delay', '0.3', *flags], 'replay')
        listener.spin_until(lambda: len(listener.y) >= expect or p.poll() is not None, 30)
        listener.spin_until(lambda: p.poll() is not None, 10)
        listener.spin_until(lambda: False, 0.2)
        assert p.wait(10) == 0, procs.output(p)
        return listener.y, listener.clock
    finally:
        procs.close()
        listener.close()


def test_replay_keeps_the_recorded_timing_scaled_by_rate_and_publishes_clock(tmp_path, bag):
    y, clock = _replay_and_listen(tmp_path, 55, bag, '--rate', '2', expect=1000)
    assert [s for _, s, _ in y] == [c.stamp_to_ns(k) for k in range(1000)]
    assert [k for _, _, k in y] == list(range(1000))
    recv = np.array([t for t, _, _ in y])
    stamps_s = np.array([s for _, s, _ in y]) * 1e-9
    slope = np.polyfit(stamps_s, recv - recv[0], 1)[0]
    assert slope == pytest.approx(0.5, rel=0.05)             # 1 s of bag in 0.5 s
    assert np.max(np.abs(recv - recv[0] - 0.5 * stamps_s)) < 0.05
    assert len(clock) >= 990 and clock == sorted(clock)
    assert set(clock) <= {c.stamp_to_ns(k) for k in range(1000)}


def test_replay_start_offset_and_topic_choice(tmp_path, bag):
    y, clock = _replay_and_listen(tmp_path, 56, bag, '--rate', '4', '--start-offset', '0.5',
                                  '--topics', 'rig/measurement', expect=500)
    assert len(y) == 500 and y[0][1] == c.stamp_to_ns(500)
    assert min(clock) >= c.stamp_to_ns(500)


@pytest.mark.parametrize('flags,message', [
    (['--rate', '0'], 'must be a finite number > 0'),
    (['--rate', 'fast'], "'fast' is not a number"),
    (['--start-offset', '-1'], 'must be a finite number >= 0'),
])
def test_bad_flags_are_refused(bag, capsys, flags, message):
    with pytest.raises(SystemExit) as exit_info:
        replay_main(['hoist-replay', str(bag), *flags])
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


def test_bad_topics_and_non_bags_are_refused(tmp_path, capsys):
    only_y = tmp_path / 'only_y'
    run = synthetic_run(10)
    run.series = {c.RIG_MEASUREMENT.name: run.series[c.RIG_MEASUREMENT.name]}
    write_run(only_y, run)
    assert replay_main(['hoist-replay', str(only_y), '--topics', 'tdo/estimate']) == 2
    assert 'tdo/estimate is not in the bag' in capsys.readouterr().err
    assert replay_main(['hoist-replay', str(only_y), '--topics', 'rig/nope']) == 2
    assert "'rig/nope' is not a contract topic" in capsys.readouterr().err
    (tmp_path / 'notes.txt').write_text('not a bag')
    assert replay_main(['hoist-replay', str(tmp_path / 'notes.txt')]) == 2
    assert 'is not a bag' in capsys.readouterr().err


def test_rerun_the_tdo_with_another_lambda_on_a_recorded_run(tmp_path, bag):
    """The README workflow: replay y and u, run tdo with lambda 0.02 s, record, analyse."""
    procs = Procs(ros_env(57), tmp_path)
    new = tmp_path / 'relambda'
    try:
        tdo = procs.start([BIN / 'tdo', '--ros-args', '-p', 'use_sim_time:=true',
                           '-p', 'lambda_s:=[0.02, 0.02]'], 'tdo')
        # Warm-up pass over the last 0.1 s: the tdo node's first sample is slow (its numba
        # core loads then) and it would miss the first few hundred samples of a 1 kHz replay.
        warm = procs.start([BIN / 'hoist-replay', bag, '--topics', 'rig/measurement',
                            '--start-offset', '0.9', '--wait-for-subscribers', '1'], 'warm')
        assert warm.wait(60) == 0, procs.output(warm)
        rec = procs.recorder(new, 'label:=tdo_lambda_0.02',
                             'topics:=[rig/measurement, rig/applied_voltage, tdo/estimate, '
                             '/clock]')
        time.sleep(1.0)   # discovery of the recorder
        # half speed: headroom for the tdo node and the recorder on a loaded 2-core machine
        rp = procs.start([BIN / 'hoist-replay', bag, '--topics', 'rig/measurement',
                          'rig/applied_voltage', '--wait-for-subscribers', '2',
                          '--rate', '0.5'], 'replay')
        assert rp.wait(60) == 0, procs.output(rp)
        wait_for(lambda: 'replayed' in procs.output(rp), 5, 'replay done')
        time.sleep(0.5)
        assert procs.stop(rec) == 0, procs.output(rec)
        procs.stop(tdo)
    finally:
        procs.close()
    old_run, new_run = read_run(bag), read_run(new)
    n = len(new_run.series[c.TDO_ESTIMATE.name])
    assert n == 1000, procs.output(tdo)
    np.testing.assert_array_equal(new_run.series[c.RIG_MEASUREMENT.name].values,
                                  old_run.series[c.RIG_MEASUREMENT.name].values)
    # the new estimates are stamped like the samples they came from ...
    assert set(new_run.series[c.TDO_ESTIMATE.name].stamps_ns) <= set(
        old_run.series[c.RIG_MEASUREMENT.name].stamps_ns)
    # ... and are not the recorded ones
    assert not np.allclose(new_run.series[c.TDO_ESTIMATE.name].values,
                           old_run.series[c.TDO_ESTIMATE.name].values[:n])
    from hoist_control.analyze import main as analyze_main
    assert analyze_main([str(bag), str(new), '--out', str(tmp_path / 'an'),
                         '--no-figures']) == 0
    metrics = json.loads((tmp_path / 'an' / 'metrics.json').read_text())['controllers']
    assert set(metrics) == {'tdo_bc', 'tdo_lambda_0.02'}
    assert metrics['tdo_bc']['peak_n'] == metrics['tdo_lambda_0.02']['peak_n']
