"""The recorder as a process, fed by a fake 1 kHz graph: format, clean close, kill -9, drops."""

import json
import signal
import socket
import time

import numpy as np
import pytest
import yaml

from hoist_msgs_py import contract as c

from toolkit import Procs, isolated_env, published_by, wait_for

SAMPLES = 2000


def _record(tmp, domain, samples, stop_signal):
    """Record a fake graph run of ``samples`` at 1 kHz, stop the recorder with a signal."""
    procs = Procs(isolated_env(domain), tmp)
    try:
        rec = procs.recorder(tmp / 'bag', 'label:=pi')
        graph = procs.fake_graph(samples)
        assert graph.wait(60) == 0, procs.output(graph)
        rc = procs.stop(rec, stop_signal)
        return rc, procs.output(rec)
    finally:
        procs.close()


@pytest.fixture(scope='module')
def sigint_bag(tmp_path_factory, new_domain_id):
    tmp = tmp_path_factory.mktemp('sigint')
    rc, log = _record(tmp, new_domain_id(), SAMPLES, signal.SIGINT)
    return tmp / 'bag', rc, log


def test_sigint_closes_the_bag_with_summary_index_and_metadata(sigint_bag):
    bag, rc, log = sigint_bag
    assert rc == 0, log
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['version'] == 9 and meta['storage_identifier'] == 'mcap'
    assert meta['custom_data']['hoist.label'] == 'pi'
    from mcap.reader import make_reader
    with open(bag / 'bag.mcap', 'rb') as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert len(summary.chunk_indexes) >= SAMPLES // 100
        assert {s.encoding for s in summary.schemas.values()} == {'ros2msg'}
        assert {ch.message_encoding for ch in summary.channels.values()} == {'cdr'}
        by_topic = {ch.topic: ch for ch in summary.channels.values()}
        for topic in c.topics_by_name(c.DEFAULT_NAMESPACE):
            assert topic in by_topic, topic
            assert 'reliability' in by_topic[topic].metadata['offered_qos_profiles']
        n = sum(1 for _ in reader.iter_messages())
        assert n == summary.statistics.message_count >= 6 * SAMPLES
    assert 'closed' in log and f'/hoist/rig/measurement: received {SAMPLES}' in log


def test_bag_opens_with_anyreader_and_holds_every_contract_topic(sigint_bag):
    from rosbags.highlevel import AnyReader
    bag, _, _ = sigint_bag
    with AnyReader([bag]) as reader:
        topics = {con.topic: con.msgtype for con in reader.connections}
        for name, topic in c.topics_by_name('/hoist').items():
            assert topics.get(name) == topic.msg_type, name
        qos = {con.topic: con.ext.offered_qos_profiles[0] for con in reader.connections}
        assert qos['/clock'].reliability.name == 'BEST_EFFORT'
        assert qos['/hoist/rig/measurement'].reliability.name == 'RELIABLE'
        con = next(x for x in reader.connections if x.topic == '/hoist/rig/measurement')
        raw = next(r for _, _, r in reader.messages(connections=[con]))
        msg = reader.deserialize(raw, con.msgtype)
        assert tuple(msg.name) == c.RIG_MEASUREMENT.channel_names
        # the fake graph's status is recorded, the recorder's own (published every 1 s) not
        diag = [x for x in reader.connections if x.topic == '/diagnostics']
        names = [s.name for _, _, r in reader.messages(connections=diag)
                 for s in reader.deserialize(r, diag[0].msgtype).status]
        assert names and set(names) == {'fake_graph'}


def test_recorder_keeps_up_at_1khz_without_drops(sigint_bag):
    from hoist_bags.bag_reader import read_run
    bag, _, _ = sigint_bag
    run = read_run(bag)
    for topic in c.RECORD_TOPICS:
        assert len(run.series[topic.name]) == SAMPLES, topic.name
    k = run.channel(c.RIG_MEASUREMENT, 'sample_index')
    np.testing.assert_array_equal(k, np.arange(SAMPLES))
    np.testing.assert_array_equal(run.series[c.RIG_MEASUREMENT.name].stamps_ns,
                                  [c.stamp_to_ns(i) for i in range(SAMPLES)])
    assert run.meta['messages'][c.CLOCK.name] == SAMPLES
    assert run.meta['missing_samples'] == 0


def test_sigterm_closes_the_bag_cleanly(tmp_path, domain_id):
    rc, log = _record(tmp_path, domain_id, 300, signal.SIGTERM)
    assert rc == 0, log
    assert (tmp_path / 'bag' / 'metadata.yaml').is_file(), log
    from mcap.reader import make_reader
    with open(tmp_path / 'bag' / 'bag.mcap', 'rb') as f:
        assert make_reader(f).get_summary().statistics.message_count >= 6 * 300


def test_kill_9_mid_run_loses_under_10_percent(tmp_path, domain_id):
    procs = Procs(isolated_env(domain_id), tmp_path)
    try:
        rec = procs.recorder(tmp_path / 'bag')
        graph = procs.fake_graph(4000)
        wait_for(lambda: 'published 3000 ' in procs.output(graph), 30, '3000 samples out')
        rec.send_signal(signal.SIGKILL)
        killed_ns = time.time_ns()
        rec.wait(5)
        assert graph.wait(30) == 0
        out = procs.output(graph)
    finally:
        procs.close()
    assert not (tmp_path / 'bag' / 'metadata.yaml').exists()
    published = published_by(out, killed_ns)
    from hoist_experiments.analyze import main as analyze_main
    assert analyze_main([str(tmp_path / 'bag'), '--out', str(tmp_path / 'an'),
                         '--no-figures']) == 0
    found = json.loads((tmp_path / 'an' / 'bags.json').read_text())['bag']
    assert found['truncated'] is True
    recovered = found['messages']
    for topic in c.RECORD_TOPICS + (c.CLOCK,):
        assert recovered[topic.name] >= 0.9 * published, (topic.name, recovered, published)
    metrics = json.loads((tmp_path / 'an' / 'metrics.json').read_text())
    assert metrics['controllers']['bag']['steps'] == recovered[c.RIG_MEASUREMENT.name]
    print(f'kill -9 after {published} samples: recovered {recovered}')


def test_recorder_refuses_a_non_empty_output_and_bad_parameters(tmp_path, domain_id):
    (tmp_path / 'old').mkdir()
    (tmp_path / 'old' / 'keep.txt').write_text('precious')
    procs = Procs(isolated_env(domain_id), tmp_path)
    try:
        p = procs.recorder(tmp_path / 'old', name='old')
        assert p.wait(20) == 2
        assert 'not empty' in procs.output(p) and 'refusing to overwrite' in procs.output(p)
        p = procs.recorder(tmp_path / 'new', 'chunk_span_s:=0.0', name='span')
        assert p.wait(20) == 2
        assert 'chunk_span_s must be > 0' in procs.output(p)
        p = procs.recorder(tmp_path / 'new2', 'topics:=[rig/nothing]', name='topics')
        assert p.wait(20) == 2
        assert "parameter topics: unknown ['rig/nothing']" in procs.output(p)
        p = procs.recorder(tmp_path / 'new3', 'live_view.port:=70000', name='live_port')
        assert p.wait(20) == 2
        assert ("parameter 'live_view.port' must be -1 (no live view) or an integer in "
                '0..65535') in procs.output(p)
        with socket.socket() as taken:          # a port in use: refused, naming host and port
            taken.bind(('127.0.0.1', 0))
            taken.listen()
            port = taken.getsockname()[1]
            p = procs.recorder(tmp_path / 'new4', f'live_view.port:={port}', name='live_used')
            assert p.wait(20) == 2
        assert f'cannot serve on 127.0.0.1:{port}' in procs.output(p)
    finally:
        procs.close()
    assert (tmp_path / 'old' / 'keep.txt').read_text() == 'precious'
    for refused in ('new', 'new3', 'new4'):
        assert not (tmp_path / refused).exists(), refused
