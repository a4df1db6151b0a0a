"""The graph runner's layouts, the ``realtime`` object of ``metrics.json``, stopping processes.

No ROS graph.
"""

import os
import time

import pytest

from hoist_experiments.graph import CONTAINER, process_units, realtime_summary
from hoist_experiments.graph_processes import GraphError, start_container


def test_processes_layout_is_one_process_per_node_the_rig_last():
    units = process_units('processes')
    assert units == [(n, [n]) for n in ('recorder', 'tdo', 'cdo', 'controller', 'rig')]


def test_composed_layout_holds_every_node_in_one_container_by_default():
    assert process_units('composed') == [
        (CONTAINER, ['recorder', 'tdo', 'cdo', 'controller', 'rig'])]
    assert process_units('composed', recorder='process') == [
        ('recorder', ['recorder']), (CONTAINER, ['tdo', 'cdo', 'controller', 'rig'])]


@pytest.mark.parametrize('layout,recorder,words', [
    ('one', 'container', "layout must be one of composed, processes, got 'one'"),
    ('composed', 'thread', "recorder must be one of container, process, got 'thread'"),
])
def test_a_bad_layout_is_refused_by_name(layout, recorder, words):
    with pytest.raises(GraphError, match=words):
        process_units(layout, recorder)


def test_realtime_summary_takes_the_rigs_typed_statistics():
    nan = float('nan')
    statistics = {'ticks': 29900.0, 'share_age_ge_1': 0.000301, 'share_age_ge_2': 0.0,
                  'latency_p50_s': 0.41e-3, 'latency_p99_s': 0.93e-3, 'overruns': 3.0,
                  'faults': 0.0, 'latency_max_s': nan}
    got = realtime_summary(statistics)
    assert got['ticks'] == 29900 and isinstance(got['ticks'], int)
    assert got['share_age_ge_1'] == 0.000301 and got['share_age_ge_2'] == 0.0
    assert got['latency_p50_ms'] == pytest.approx(0.41, rel=1e-12)
    assert got['latency_p99_ms'] == pytest.approx(0.93, rel=1e-12)
    assert got['overruns'] == 3 and got['faults'] == 0
    assert got['latency_max_ms'] is None                # NaN: not known, null in metrics.json
    assert realtime_summary({})['ticks'] is None
    assert realtime_summary({})['rt_priority'] is None
    assert realtime_summary({})['memory_locked'] is None
    run = realtime_summary({'rt_priority': 50.0, 'memory_locked': 1.0})
    assert run['rt_priority'] == 50 and run['memory_locked'] is True
    assert realtime_summary({'rt_priority': 0.0, 'memory_locked': 0.0})['memory_locked'] \
        is False


def test_a_node_process_gets_its_process_flags_before_the_ros_args(tmp_path, monkeypatch):
    import hoist_experiments.graph_processes as graph_processes

    seen = {}
    monkeypatch.setattr(graph_processes, 'start_process',
                        lambda name, argv, log, env, nice=0: seen.update(argv=argv))
    graph_processes.start_node('rig', '/bin/rig_sim', '/hoist', tmp_path / 'rig.yaml',
                               tmp_path / 'r.log', {}, flags=['--rt-priority', '0'])
    assert seen['argv'] == ['/bin/rig_sim', '--rt-priority', '0', '--ros-args', '-r',
                            '__ns:=/hoist', '--params-file', str(tmp_path / 'rig.yaml')]


def test_the_container_gets_each_node_with_its_own_ros_args(tmp_path, monkeypatch):
    import hoist_experiments.graph_processes as graph_processes

    seen = {}
    monkeypatch.setattr(graph_processes, 'start_process',
                        lambda name, argv, log, env, nice=0: seen.update(argv=argv))
    start_container('container', '/bin/hoist_container',
                    [('tdo', '/hoist', tmp_path / 'tdo.yaml'),
                     ('rig_sim', '/hoist', tmp_path / 'rig.yaml')],
                    tmp_path / 'c.log', {}, ['--gc', 'off'])
    assert seen['argv'] == [
        '/bin/hoist_container', '--gc', 'off',
        '--node', 'tdo', '--ros-args', '-r', '__ns:=/hoist', '--params-file',
        str(tmp_path / 'tdo.yaml'),
        '--node', 'rig_sim', '--ros-args', '-r', '__ns:=/hoist', '--params-file',
        str(tmp_path / 'rig.yaml')]


def test_a_node_that_ignores_sigint_and_sigterm_has_its_stacks_logged_then_is_killed(tmp_path):
    """``stop_nodes``: SIGINT, SIGTERM, then the stacks into the log (py-spy), then SIGKILL."""
    import sys

    from hoist_experiments.graph_processes import start_process, stop_nodes

    script = ('import signal, sys, time\n'
              'signal.signal(signal.SIGINT, signal.SIG_IGN)\n'
              'signal.signal(signal.SIGTERM, signal.SIG_IGN)\n'
              'def hung_in_here():\n'
              '    print("ready", flush=True)\n'
              '    time.sleep(120)\n'
              'hung_in_here()\n')
    proc = start_process('stubborn', [sys.executable, '-c', script], tmp_path / 'stubborn.log',
                         dict(os.environ))
    end = time.monotonic() + 60
    while 'ready' not in proc.log_path.read_text() and time.monotonic() < end:
        time.sleep(0.05)
    codes = stop_nodes([proc], timeout_s=1.0)
    assert codes == {'stubborn': -9}
    log = proc.log_path.read_text()
    assert 'stubborn did not stop on SIGINT and SIGTERM; its stacks before SIGKILL' in log
    assert 'hung_in_here' in log, log


@pytest.mark.parametrize('node, timing, asked, flags', [
    ('controller', 'realtime', None, ['--rt-priority', '50']),
    ('rig', 'realtime', 30, ['--rt-priority', '30']),
    ('tdo', 'realtime', 0, ['--rt-priority', '0']),
    ('recorder', 'realtime', None, []),
    ('recorder', 'realtime', 50, []),
    ('controller', 'lockstep', None, []),
    ('controller', 'lockstep', 50, []),
    ('rig', 'lockstep', None, []),
    ('rig', 'lockstep', 0, ['--rt-priority', '0']),
])
def test_the_loop_s_own_processes_get_the_real_time_priority(node, timing, asked, flags):
    from hoist_experiments.graph import process_flags_for
    assert process_flags_for(node, timing, asked) == flags
