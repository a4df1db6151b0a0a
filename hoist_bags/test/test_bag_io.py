"""Bag writer and reader without ROS: encoding, determinism, recovery, bad input."""

import random
import warnings

import numpy as np
import pytest

from hoist_msgs_py import contract as c
from hoist_bags.bag_reader import BagError, BagTruncatedWarning, read_run
from hoist_bags.bag_writer import (BagWriteError, BagWriter, WriterParams, check_output_path,
                                   encode_clock, encode_record, header_stamp_ns, write_run)

from hoist_bags.synthetic import synthetic_run, write_incident_bag, write_ros2_bag_record_like


def _ts():
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


def test_encode_record_is_the_cdr_rosbags_writes():
    ts = _ts()
    js, hdr, tm = (ts.types[n] for n in ('sensor_msgs/msg/JointState', 'std_msgs/msg/Header',
                                         'builtin_interfaces/msg/Time'))
    for topic in c.RECORD_TOPICS:
        values = np.random.default_rng(2).normal(size=len(topic.channels))
        msg = js(header=hdr(stamp=tm(sec=12, nanosec=345_000_000), frame_id=''),
                 name=list(topic.channel_names), position=values, velocity=np.zeros(0),
                 effort=np.zeros(0))
        want = bytes(ts.serialize_cdr(msg, 'sensor_msgs/msg/JointState'))
        got = encode_record(12_345_000_000, topic.channel_names, values)
        assert got == want, topic.name
        assert header_stamp_ns(got) == 12_345_000_000
    clock = ts.types['rosgraph_msgs/msg/Clock'](clock=tm(sec=3, nanosec=7))
    assert encode_clock(3_000_000_007) == bytes(ts.serialize_cdr(clock,
                                                                 'rosgraph_msgs/msg/Clock'))


def test_write_run_then_read_run_is_exact(tmp_path):
    run = synthetic_run(1500, 'mdobc')
    counts = write_run(tmp_path / 'bag', run)
    assert counts[c.CLOCK.name] == 1500
    back = read_run(tmp_path / 'bag')
    assert back.controller == 'mdobc'
    assert back.meta['truncated'] is False and back.meta['missing_samples'] == 0
    for name, series in run.series.items():
        np.testing.assert_array_equal(back.series[name].stamps_ns, series.stamps_ns)
        np.testing.assert_array_equal(back.series[name].values, series.values)
    assert read_run(tmp_path / 'bag', controller='other').controller == 'other'


def _messages(n):
    run = synthetic_run(n)
    out = []
    for k in range(n):
        stamp = c.stamp_to_ns(k)
        out.append((c.CLOCK, encode_clock(stamp)))
        for topic in c.RECORD_TOPICS:
            out.append((topic, encode_record(stamp, topic.channel_names,
                                             run.series[topic.name].values[k].tolist())))
    return out


def _jitter(msgs, seed, spread):
    """Reorder across topics as a recorder sees it: each message late by up to `spread`."""
    rng = random.Random(seed)
    keyed = [(i + rng.uniform(0, spread) * (t is not c.RIG_MEASUREMENT), i, t, d)
             for i, (t, d) in enumerate(msgs)]
    # keep each topic in its publisher's order, as DDS delivers it
    by_topic = {}
    for key, i, t, d in sorted(keyed):
        by_topic.setdefault(t, []).append((key, i, d))
    fixed = []
    for t, items in by_topic.items():
        keys = sorted(k for k, _, _ in items)
        fixed.extend((k, t, d) for k, (_, _, d) in zip(keys, sorted(items, key=lambda x: x[1])))
    return [(t, d) for _, t, d in sorted(fixed, key=lambda x: x[0])]


def test_arrival_order_does_not_change_the_bag_bytes(tmp_path):
    msgs = _messages(600)
    assert [t for t, _ in _jitter(msgs, 2, 40)] != [t for t, _ in msgs]
    files = []
    for seed, spread in ((1, 0), (2, 40), (3, 200)):
        path = tmp_path / str(seed) / 'bag'      # same name: the name is inside the MCAP
        params = WriterParams(chunk_span_s=0.05)
        with BagWriter(path, topics=c.RECORD_TOPICS + (c.CLOCK,), label='x',
                       params=params) as writer:
            for topic, data in _jitter(msgs, seed, spread):
                writer.write(topic, data)
        files.append((path / 'bag.mcap').read_bytes() + (path / 'metadata.yaml').read_bytes())
    assert files[0] == files[1] == files[2]


def test_write_many_gives_the_bag_of_one_write_a_message(tmp_path):
    """Batches of any size (the recorder's, a sample at a time) give the same bytes."""
    msgs = _jitter(_messages(400), 4, 30)
    files = []
    for batch in (1, 6, 7, 64):
        path = tmp_path / str(batch) / 'bag'
        with BagWriter(path, topics=c.RECORD_TOPICS + (c.CLOCK,), label='x',
                       params=WriterParams(chunk_span_s=0.05)) as writer:
            if batch == 1:
                for topic, data in msgs:
                    writer.write(topic, data)
            else:
                for i in range(0, len(msgs), batch):
                    writer.write_many(msgs[i:i + batch])
            assert writer.received[c.CLOCK.name] == 400
        files.append((path / 'bag.mcap').read_bytes() + (path / 'metadata.yaml').read_bytes())
    assert files[0] == files[1] == files[2] == files[3]


def test_chunks_close_on_sample_time_and_stay_small(tmp_path):
    with BagWriter(tmp_path / 'b', topics=c.RECORD_TOPICS + (c.CLOCK,),
                   params=WriterParams(chunk_span_s=0.1)) as writer:
        for topic, data in _messages(1000):
            writer.write(topic, data)
        assert writer.buffered <= 12          # only the newest samples wait for reordering
    assert writer.chunks_closed >= 9
    from mcap.reader import make_reader
    with open(tmp_path / 'b' / 'b.mcap', 'rb') as f:
        summary = make_reader(f).get_summary()
    spans = [(ci.message_start_time, ci.message_end_time) for ci in summary.chunk_indexes]
    assert all(end - start < 100_000_000 for start, end in spans)
    assert summary.statistics.message_count == 6000


def test_truncated_bag_is_read_up_to_the_cut_with_a_warning(tmp_path):
    write_run(tmp_path / 'full', synthetic_run(2000), params=WriterParams(chunk_span_s=0.1))
    data = (tmp_path / 'full' / 'full.mcap').read_bytes()
    previous = -1
    for fraction in (0.3, 0.55, 0.9):
        cut = tmp_path / f'cut{fraction}'
        cut.mkdir()
        (cut / 'cut.mcap').write_bytes(data[:int(len(data) * fraction)])
        with pytest.warns(BagTruncatedWarning, match=r'recovered \d+ messages.*ends at'):
            run = read_run(cut)
        n = len(run.series[c.RIG_MEASUREMENT.name])
        assert run.meta['truncated'] is True
        # complete chunks of 0.1 s: at most one chunk plus the summary share lost
        assert n >= 2000 * fraction - 100 - 2000 * 0.02
        assert n > previous
        previous = n
        k = run.channel(c.RIG_MEASUREMENT, 'sample_index')
        np.testing.assert_array_equal(k, np.arange(n))
        assert run.meta['end_stamp_ns'] == c.stamp_to_ns(n - 1)


def test_a_complete_mcap_without_metadata_is_not_truncated(tmp_path):
    write_run(tmp_path / 'b', synthetic_run(300))
    (tmp_path / 'b' / 'metadata.yaml').unlink()
    with warnings.catch_warnings():
        warnings.simplefilter('error')
        run = read_run(tmp_path / 'b')
    assert len(run.series[c.RIG_MEASUREMENT.name]) == 300 and not run.meta['truncated']


@pytest.mark.parametrize('kind', ['missing', 'empty_dir', 'text_file', 'empty_file',
                                  'garbage_mcap'])
def test_no_bag_gets_a_clear_error(tmp_path, kind):
    path = tmp_path / 'thing'
    if kind == 'empty_dir':
        path.mkdir()
    elif kind == 'text_file':
        path.write_text('hello\n')
    elif kind == 'empty_file':
        path.write_bytes(b'')
    elif kind == 'garbage_mcap':
        path = tmp_path / 'x.mcap'
        path.write_bytes(b'\x89MCAP0\r\n' + b'\x00' * 50)
    with pytest.raises(BagError, match=str(path.name)) as err:
        read_run(path)
    assert str(path) in str(err.value)


def test_bag_of_another_namespace_and_storage_as_ros2_bag_record_writes_it(tmp_path):
    """A ros2-bag-record-like bag: sqlite3 storage, receive-time log times, /rig7, extras."""
    run = synthetic_run(200)
    path = write_ros2_bag_record_like(tmp_path / 'rosbag2_2026_12_14', run)
    back = read_run(path)
    assert back.meta['namespace'] == '/rig7' and back.controller == path.name
    np.testing.assert_array_equal(back.series[c.TDO_ESTIMATE.name].values,
                                  run.series[c.TDO_ESTIMATE.name].values)


def test_two_namespaces_need_a_choice(tmp_path):
    with BagWriter(tmp_path / 'a', namespace='/rig1', topics=(c.RIG_MEASUREMENT,)) as w:
        w.write(c.RIG_MEASUREMENT, encode_record(0, c.RIG_MEASUREMENT.channel_names,
                                                 [0.0] * 19))
    from rosbags.rosbag2 import StoragePlugin, Writer
    ts = _ts()
    path = tmp_path / 'two'
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        for ns in ('/rig1', '/rig2'):
            conn = writer.add_connection(f'{ns}/rig/measurement', c.RECORD_TYPE, typestore=ts)
            writer.write(conn, 0, encode_record(0, c.RIG_MEASUREMENT.channel_names,
                                                [1.0 if ns == '/rig2' else 0.0] * 19))
    with pytest.raises(BagError, match='several namespaces'):
        read_run(path)
    run = read_run(path, namespace='rig2')
    assert run.channel(c.RIG_MEASUREMENT, 'tension_1')[0] == 1.0
    with pytest.raises(BagError, match="no contract topic under namespace '/rig3'"):
        read_run(path, namespace='/rig3')


def test_records_breaking_the_contract_are_left_out_with_a_warning(tmp_path):
    """An incident's bag (a faulty client's commands) is read: bad messages skipped, counted."""
    from hoist_bags.bag_reader import BagSkippedWarning, decode_records

    names = list(c.VALVE_COMMAND.channel_names)
    write_incident_bag(tmp_path / 'b')
    with pytest.warns(BagSkippedWarning, match=r'left out 3 message\(s\).*valve_command 3'):
        run = read_run(tmp_path / 'b')
    cmd = run.series[c.VALVE_COMMAND.name]
    np.testing.assert_array_equal(cmd.stamps_ns, np.arange(4) * 1_000_000)
    np.testing.assert_array_equal(cmd.values, [[1.0, 2.0]] * 4)
    assert run.meta['skipped'] == {c.VALVE_COMMAND.name: 3}
    assert run.meta['end_stamp_ns'] == 3_000_000
    # The decoder itself stays strict unless asked to skip.
    with pytest.raises(BagError, match='controller/valve_command: message 0 has channels'):
        decode_records(c.VALVE_COMMAND, [encode_record(0, names[::-1], [1.0, 2.0])])


def test_output_path_is_never_overwritten(tmp_path):
    full = tmp_path / 'full'
    full.mkdir()
    (full / 'x').write_text('data')
    with pytest.raises(BagWriteError, match='not empty'):
        BagWriter(full)
    (tmp_path / 'file').write_text('data')
    with pytest.raises(BagWriteError, match='existing file'):
        check_output_path(tmp_path / 'file')
    (tmp_path / 'empty').mkdir()
    assert check_output_path(tmp_path / 'empty') == tmp_path / 'empty'
    assert (full / 'x').read_text() == 'data'


@pytest.mark.parametrize('field,value', [('chunk_span_s', 0.0), ('chunk_bytes', 10),
                                         ('reorder_horizon_s', -1.0)])
def test_writer_params_are_validated(field, value):
    with pytest.raises(BagWriteError, match=field):
        WriterParams(**{field: value})


def test_a_late_topic_holds_the_release_until_it_stalls(tmp_path):
    now = [0.0]
    msgs = _messages(400)
    topics = c.RECORD_TOPICS + (c.CLOCK,)
    with BagWriter(tmp_path / 'b', topics=topics, clock=lambda: now[0],
                   params=WriterParams(stall_timeout_s=1.0)) as writer:
        for topic, data in msgs:
            if topic is c.CDO_ESTIMATE and header_stamp_ns(data) > c.stamp_to_ns(100):
                continue                       # the cdo falls silent after sample 100
            writer.write(topic, data)
        held = writer.buffered
        assert held >= 5 * 299                 # everything after sample 100 waits for it
        now[0] = 1.5                           # ... until it has been silent for 1 s
        writer.write(c.CLOCK, encode_clock(c.stamp_to_ns(400)))
        assert writer.buffered <= 6
    run = read_run(tmp_path / 'b')
    assert len(run.series[c.CDO_ESTIMATE.name]) == 101
    assert len(run.series[c.TDO_ESTIMATE.name]) == 400


def test_a_topic_that_never_comes_costs_only_the_horizon(tmp_path):
    topics = c.RECORD_TOPICS + (c.CLOCK,)
    with BagWriter(tmp_path / 'b', topics=topics,
                   params=WriterParams(reorder_horizon_s=0.05)) as writer:
        for topic, data in _messages(300):
            if topic is not c.CDO_ESTIMATE:
                writer.write(topic, data)
            assert writer.buffered <= 5 * 52
    assert writer.written[c.RIG_MEASUREMENT.name] == 300


def test_rogue_stamps_are_recorded_at_the_newest_sample_time(tmp_path):
    """A faulty client's stamps (sec = -1, hours ahead, no stamp at all) never lose the bag."""
    from rosbags.rosbag2 import Reader

    ts = _ts()
    js, hdr, tm = (ts.types[n] for n in ('sensor_msgs/msg/JointState', 'std_msgs/msg/Header',
                                         'builtin_interfaces/msg/Time'))

    def command(sec: int, nanosec: int = 0) -> bytes:
        msg = js(header=hdr(stamp=tm(sec=sec, nanosec=nanosec), frame_id=''),
                 name=list(c.VALVE_COMMAND.channel_names), position=np.array([1.0, 2.0]),
                 velocity=np.zeros(0), effort=np.zeros(0))
        return bytes(ts.serialize_cdr(msg, 'sensor_msgs/msg/JointState'))

    rogue = [command(-1), command(28 * 3600), command(2 ** 31 - 1), b'\x00\x01\x00\x00']
    w = BagWriter(tmp_path / 'bag', topics=[c.RIG_MEASUREMENT, c.VALVE_COMMAND]).open()
    names = c.RIG_MEASUREMENT.channel_names
    for k in range(5):
        stamp = k * 1_000_000
        w.write(c.RIG_MEASUREMENT, encode_record(stamp, names, np.zeros(len(names))))
        w.write(c.VALVE_COMMAND, encode_record(stamp, c.VALVE_COMMAND.channel_names, [0, 0]))
        if k == 2:
            for data in rogue:
                w.write(c.VALVE_COMMAND, data)
    w.close()
    assert w.relogged[c.VALVE_COMMAND.name] == 4 and w.relogged[c.RIG_MEASUREMENT.name] == 0
    assert '4 at the newest sample time' in w.summary()
    with Reader(tmp_path / 'bag') as reader:
        got = [(conn.topic, t, data) for conn, t, data in reader.messages()]
        assert reader.duration < 10_000_000                # the rogue stamps did not stretch it
    commands = [(t, data) for topic, t, data in got if topic.endswith(c.VALVE_COMMAND.name)]
    assert len(commands) == 9
    assert [bytes(d) for t, d in commands if t == 2_000_000][1:] == rogue   # bytes as received
