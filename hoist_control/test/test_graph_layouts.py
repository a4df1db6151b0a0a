"""The graph runner's layouts and the ``realtime`` object of ``metrics.json`` (no ROS graph)."""

import pytest

from hoist_control.graph import (CONTAINER, GraphError, process_units, realtime_summary,
                                 start_container)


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


def test_realtime_summary_reads_the_rigs_status_as_numbers():
    status = {'ticks': '29900', 'share_age_ge_1': '0.000301', 'share_age_ge_2': '0',
              'latency_p50_ms': '0.41', 'latency_p99_ms': '0.93', 'overruns': '3',
              'faults': '0', 'latency_max_ms': 'nan'}
    got = realtime_summary(status)
    assert got['ticks'] == 29900 and isinstance(got['ticks'], int)
    assert got['share_age_ge_1'] == 0.000301 and got['share_age_ge_2'] == 0.0
    assert got['latency_p99_ms'] == 0.93 and got['overruns'] == 3 and got['faults'] == 0
    assert got['latency_max_ms'] != got['latency_max_ms']           # NaN stays NaN (null)
    assert realtime_summary({})['ticks'] is None


def test_the_container_gets_each_node_with_its_own_ros_args(tmp_path, monkeypatch):
    import hoist_control.graph as graph

    seen = {}
    monkeypatch.setattr(graph, 'start_process',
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
