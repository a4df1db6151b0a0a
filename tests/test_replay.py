"""hoist-replay: recorded timing and /clock, bad flags, and the re-run-an-observer workflow."""

import json
import time

import numpy as np
import pytest

from hoist_msgs_py import contract as c
from hoist_bags.bag_reader import read_run
from hoist_bags.bag_writer import write_run
from hoist_bags.replay_node import main as replay_main

from toolkit import Procs, VENV_BIN, isolated_env, wait_for
from hoist_bags.synthetic import synthetic_run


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
    env = isolated_env(domain)
    listener = Listener(domain)
    procs = Procs(env, tmp_path)
    try:
        p = procs.run([VENV_BIN / 'hoist-replay', bag, '--wait-for-subscribers', '1',
                      '--delay', '0.3', *flags], 'replay')
        listener.spin_until(lambda: len(listener.y) >= expect or p.poll() is not None, 30)
        listener.spin_until(lambda: p.poll() is not None, 10)
        listener.spin_until(lambda: False, 0.2)
        assert p.wait(10) == 0, procs.output(p)
        return listener.y, listener.clock
    finally:
        procs.close()
        listener.close()


def test_replay_keeps_the_recorded_timing_scaled_by_rate_and_publishes_clock(tmp_path, bag,
                                                                             domain_id):
    y, clock = _replay_and_listen(tmp_path, domain_id, bag, '--rate', '2', expect=1000)
    assert [s for _, s, _ in y] == [c.stamp_to_ns(k) for k in range(1000)]
    assert [k for _, _, k in y] == list(range(1000))
    recv = np.array([t for t, _, _ in y])
    stamps_s = np.array([s for _, s, _ in y]) * 1e-9
    slope = np.polyfit(stamps_s, recv - recv[0], 1)[0]
    assert slope == pytest.approx(0.5, rel=0.05)             # 1 s of bag in 0.5 s
    assert np.max(np.abs(recv - recv[0] - 0.5 * stamps_s)) < 0.05
    assert len(clock) >= 990 and clock == sorted(clock)
    assert set(clock) <= {c.stamp_to_ns(k) for k in range(1000)}


def test_replay_start_offset_and_topic_choice(tmp_path, bag, domain_id):
    y, clock = _replay_and_listen(tmp_path, domain_id, bag, '--rate', '4', '--start-offset', '0.5',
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


def _wait_recorder_matched(domain, topic, timeout_s=30.0):
    """Wait until the recorder reports a publisher of ``topic`` (``recorder/matched``).

    The node under test publishes ``topic``; a fixed sleep for discovery once let the recorder
    match it 57 samples into the replay, so the bag missed the first commands.
    """
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import JointState

    from hoist_msgs_py.ros_qos import qos_profile

    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain,
               signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    node = rclpy.create_node('match_probe', namespace='/hoist', context=ctx)
    seen = []

    def on_matched(msg):
        matched = dict(zip(msg.name, msg.position))
        if f'/hoist/{topic}' in matched:
            seen.append(matched[f'/hoist/{topic}'])

    node.create_subscription(JointState, c.RECORDER_MATCHED.name, on_matched,
                             qos_profile(c.RECORDER_MATCHED.qos))
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    try:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end and not (seen and seen[-1] >= 1):
            ex.spin_once(timeout_sec=0.05)
        assert seen and seen[-1] >= 1, f'the recorder never matched a publisher of {topic}'
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def _rerun(tmp_path, domain, bag, node_argv, name, replayed, recorded):
    """Replay ``replayed`` of ``bag`` into one node and record ``recorded``; return the bag.

    A warm-up pass over the last 0.1 s first: a node's first sample is slow (its numba core
    loads then) and it would miss the first few hundred samples of a 1 kHz replay.
    """
    procs = Procs(isolated_env(domain), tmp_path)
    new = tmp_path / f'rerun_{name}'
    try:
        node = procs.run([VENV_BIN / name, '--ros-args', '-p', 'use_sim_time:=true', *node_argv],
                         name)
        warm = procs.run([VENV_BIN / 'hoist-replay', bag, '--topics', *replayed,
                         '--start-offset', '0.9', '--wait-for-subscribers', '1'], 'warm')
        assert warm.wait(60) == 0, procs.output(warm)
        rec = procs.recorder(new, f'label:=rerun_{name}',
                             f'topics:=[{", ".join(recorded)}, /clock]')
        _wait_recorder_matched(domain, recorded[-1])     # the node's output is recorded
        # half speed: headroom for the node and the recorder on a loaded 2-core machine
        rp = procs.run([VENV_BIN / 'hoist-replay', bag, '--topics', *replayed,
                       '--wait-for-subscribers', '2', '--rate', '0.5'], 'replay')
        assert rp.wait(60) == 0, procs.output(rp)
        wait_for(lambda: 'replayed' in procs.output(rp), 5, 'replay done')
        time.sleep(0.5)
        assert procs.stop(rec) == 0, procs.output(rec)
        procs.stop(node)
        log = procs.output(node)
    finally:
        procs.close()
    return new, log


def _design():
    """The design model a node started without a params file uses (the paper rig's)."""
    from hoist_observers.design_model import DesignModel
    from hoist_observers.design_params import default_design
    return DesignModel.from_scenario_dict(default_design())


def test_rerun_the_tdo_with_another_lambda_on_a_recorded_run(tmp_path, bag, domain_id):
    """The README workflow: replay y and u, run tdo with lambda 0.02 s, record, analyse.

    The new estimates are exactly what the TDO core with lambda 0.02 s computes from the
    replayed samples.
    """
    from hoist_observers.tdo import Tdo, TdoParams

    new, log = _rerun(tmp_path, domain_id, bag, ['-p', 'lambda_s:=[0.02, 0.02]'], 'tdo',
                      ['rig/measurement', 'rig/applied_voltage'],
                      ['rig/measurement', 'rig/applied_voltage', 'tdo/estimate'])
    old_run, new_run = read_run(bag), read_run(new)
    est = new_run.series[c.TDO_ESTIMATE.name]
    assert len(est) == 1000, log
    y = old_run.series[c.RIG_MEASUREMENT.name]
    np.testing.assert_array_equal(new_run.series[c.RIG_MEASUREMENT.name].values, y.values)
    np.testing.assert_array_equal(est.stamps_ns, y.stamps_ns)  # stamped like their samples
    core = Tdo(_design(), TdoParams(lambda_s=(0.02, 0.02)), c.SAMPLE_PERIOD_S)
    want = np.array([core.update(row) for row in y.values])
    np.testing.assert_array_equal(est.values, want)
    assert not np.allclose(est.values, old_run.series[c.TDO_ESTIMATE.name].values)
    from hoist_experiments.analyze import main as analyze_main
    assert analyze_main([str(bag), str(new), '--out', str(tmp_path / 'an'),
                         '--no-figures']) == 0
    metrics = json.loads((tmp_path / 'an' / 'metrics.json').read_text())['controllers']
    assert set(metrics) == {'tdo_bc', 'rerun_tdo'}
    assert metrics['tdo_bc']['peak_n'] == metrics['rerun_tdo']['peak_n']


def test_rerun_the_cdo_on_a_recorded_run_gives_what_its_core_computes(tmp_path, bag,
                                                                      domain_id):
    from hoist_observers.cdo import Cdo, CdoParams

    new, log = _rerun(tmp_path, domain_id, bag, [], 'cdo',
                      ['rig/measurement', 'rig/applied_voltage'],
                      ['rig/measurement', 'cdo/estimate'])
    old_run, new_run = read_run(bag), read_run(new)
    est = new_run.series[c.CDO_ESTIMATE.name]
    assert len(est) == 1000, log
    y = old_run.series[c.RIG_MEASUREMENT.name]
    core = Cdo(_design(), CdoParams(), c.SAMPLE_PERIOD_S)
    np.testing.assert_array_equal(est.values, np.array([core.update(row) for row in y.values]))


def test_rerun_the_controller_on_recorded_samples_and_estimates(tmp_path, bag, domain_id):
    """MDOBC on the bag's y[k] and its recorded estimates of k-1: u[k] as the core gives it."""
    from hoist_control.controllers import make_controller

    new, log = _rerun(tmp_path, domain_id, bag, ['-p', 'controller:=mdobc'], 'controller',
                      ['rig/measurement', 'tdo/estimate', 'cdo/estimate'],
                      ['rig/measurement', 'controller/valve_command'])
    old_run, new_run = read_run(bag), read_run(new)
    cmd = new_run.series[c.VALVE_COMMAND.name]
    assert len(cmd) == 1000, log
    y = old_run.series[c.RIG_MEASUREMENT.name].values
    dl = old_run.series[c.TDO_ESTIMATE.name].values
    dh = old_run.series[c.CDO_ESTIMATE.name].values
    core = make_controller('mdobc', _design(), dt_s=c.SAMPLE_PERIOD_S)
    zeros = np.zeros(2)
    want = np.array([core.update(y[k], dl[k - 1] if k else zeros, dh[k - 1] if k else zeros)
                     for k in range(len(y))])
    np.testing.assert_array_equal(cmd.values, want)
