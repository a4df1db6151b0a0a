"""BagStream: its batches equal read_run's series, in bounded batches, whatever the bag."""

import pathlib
import warnings

import numpy as np
import pytest

from hoist_msgs_py import contract as c
from hoist_bags.bag_reader import BagSkippedWarning, BagTruncatedWarning, read_run
from hoist_bags.bag_stream import BagStream, SampleIndexTally
from hoist_bags.bag_writer import write_run
from hoist_msgs_py.cdr import encode_joint_state as encode_record
from hoist_bags.mcap_chunks import McapChunks

from hoist_bags.synthetic import synthetic_run, write_incident_bag, write_ros2_bag_record_like

FIXTURE = pathlib.Path(__file__).resolve().parents[2] / 'bags' / 'fixtures' / 'tiny'


def _collect(stream, **kw):
    parts, sizes = {}, []
    for batch in stream.batches(**kw):
        sizes.append(len(batch.get(c.RIG_MEASUREMENT.name, [])))
        for name, s in batch.items():
            parts.setdefault(name, []).append(s)
    joined = {name: (np.concatenate([p.stamps_ns for p in v]),
                     np.concatenate([p.values for p in v])) for name, v in parts.items()}
    return joined, sizes


def _same_as_read_run(bag, batch_bytes):
    with warnings.catch_warnings(record=True) as w_read:
        warnings.simplefilter('always')
        run = read_run(bag)
    stream = BagStream(bag, batch_bytes=batch_bytes)
    joined, sizes = _collect(stream)
    with warnings.catch_warnings(record=True) as w_stream:
        warnings.simplefilter('always')
        meta = stream.finish()
    assert set(joined) == set(run.series)
    for name, s in run.series.items():
        np.testing.assert_array_equal(joined[name][0], s.stamps_ns)
        np.testing.assert_array_equal(joined[name][1], s.values)
    for key in ('source', 'namespace', 'custom_data', 'truncated', 'messages', 'end_stamp_ns',
                'missing_samples', 'skipped'):
        assert meta[key] == run.meta[key], key
    assert stream.controller == run.controller
    # The same warnings; "first:" may name another bad message (AnyReader orders messages of
    # one log time its own way).
    assert ([str(w.message).split('first:')[0] for w in w_stream]
            == [str(w.message).split('first:')[0] for w in w_read])
    return stream, sizes, w_stream


def test_batches_equal_read_run_on_the_fixture_and_a_synthetic_bag(tmp_path):
    _same_as_read_run(FIXTURE, 1 << 20)
    write_run(tmp_path / 's', synthetic_run(6000))
    stream, sizes, _ = _same_as_read_run(tmp_path / 's', 200_000)
    assert len(sizes) > 5                                   # really in batches


def test_batches_stay_bounded_by_batch_bytes(tmp_path):
    write_run(tmp_path / 's', synthetic_run(6000))
    chunks = McapChunks(list((tmp_path / 's').glob('*.mcap')))
    biggest_chunk = max(len(ch.data) for ch in chunks.chunks())
    batch_bytes = 100_000
    _, sizes = _collect(BagStream(tmp_path / 's', batch_bytes=batch_bytes))
    y_bytes = len(encode_record(0, c.RIG_MEASUREMENT.channel_names,
                                np.zeros(len(c.RIG_MEASUREMENT.channels))))
    # A batch closes at the first chunk that takes it past batch_bytes.
    assert max(sizes) * y_bytes <= batch_bytes + biggest_chunk
    assert sum(sizes) == 6000


def test_a_truncated_bag_streams_up_to_the_cut_with_read_runs_warning(tmp_path):
    write_run(tmp_path / 's', synthetic_run(5000))
    data = next((tmp_path / 's').glob('*.mcap')).read_bytes()
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(data[:len(data) // 2 + 777])
    stream, _, caught = _same_as_read_run(cut, 150_000)
    assert stream.info.truncated
    assert any(issubclass(w.category, BagTruncatedWarning) for w in caught)


def test_an_incident_bag_streams_with_the_bad_messages_skipped(tmp_path):
    write_incident_bag(tmp_path / 'b')
    stream, _, caught = _same_as_read_run(tmp_path / 'b', 1 << 20)
    assert [w.category for w in caught] == [BagSkippedWarning]
    assert 'left out 3 message(s)' in str(caught[0].message)


def test_the_sample_index_tally_counts_gaps_and_holds_only_incomplete_blocks():
    tally = SampleIndexTally()
    k = np.arange(300_000, dtype=np.float64)
    for part in np.array_split(np.delete(k, [5, 70_000, 70_001]), 37):
        tally.add(part)
    assert tally.missing == 3
    assert tally.held_blocks == 3                      # two blocks with gaps, the last one
    tally.add(np.array([5.0, 5.0]))                    # a late sample, and a duplicate
    assert tally.missing == 2 and tally.held_blocks == 2


def test_a_second_pass_reads_only_the_time_window(tmp_path):
    write_run(tmp_path / 's', synthetic_run(6000))
    stream = BagStream(tmp_path / 's', batch_bytes=100_000)
    _collect(stream)
    joined, _ = _collect(stream, start_ns=2_000_000_000, stop_ns=2_499_000_000, tally=False)
    t = joined[c.RIG_MEASUREMENT.name][0]
    np.testing.assert_array_equal(t, np.arange(2000, 2500) * 1_000_000)
    assert stream.finish()['messages'][c.RIG_MEASUREMENT.name] == 6000


@pytest.mark.parametrize('batch_bytes', [1, 50_000])
def test_any_batch_size_gives_the_same_samples(tmp_path, batch_bytes):
    write_run(tmp_path / 's', synthetic_run(1500))
    _same_as_read_run(tmp_path / 's', batch_bytes)


@pytest.mark.parametrize('storage', ['SQLITE3', 'MCAP'])
def test_a_ros2_bag_record_like_bag_streams_as_read_run_reads_it(tmp_path, storage):
    """Receive-time log times, namespace /rig7, a foreign topic; sqlite3 or MCAP storage."""
    path = write_ros2_bag_record_like(tmp_path / 'rosbag2_2026_12_14', synthetic_run(300),
                                      storage)
    stream, _, _ = _same_as_read_run(path, 20_000)
    assert stream.info.namespace == '/rig7'
