"""McapAppend writes the bytes rosbags' own Writer.write and close_chunk write (pure)."""

from __future__ import annotations

import random
from pathlib import Path
from types import SimpleNamespace

import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from hoist_bags.rosbags_append import (MCAP_CHUNK_LIMIT, McapAppend, RosbagsReleaseError,
                                       check_release)

TOPICS = (('/hoist/rig/measurement', 'sensor_msgs/msg/JointState'),
          ('/clock', 'rosgraph_msgs/msg/Clock'),
          ('/hoist/tdo/estimate', 'sensor_msgs/msg/JointState'))


def _write(path: Path, ours: bool, events) -> bytes:
    """Write ``events`` (('msg', topic index, stamp, data) or ('close',)) one way or the other."""
    store = get_typestore(Stores.ROS2_JAZZY)
    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.set_custom_data('hoist.label', 'append')
    writer.open()
    conns = [writer.add_connection(t, m, typestore=store) for t, m in TOPICS]
    append = McapAppend(writer) if ours else None
    for event in events:
        if event[0] == 'close':
            if ours:
                append.close_chunk()
            elif writer.storage.chunk.msgs:
                writer.storage.close_chunk()
            continue
        _, i, stamp, data = event
        if ours:
            append.append(conns[i].id, stamp, data)
        else:
            writer.write(conns[i], stamp, data)
    writer.close()
    return (path / f'{path.name}.mcap').read_bytes() + (path / 'metadata.yaml').read_bytes()


def _events(seed: int, n: int, big: bool = False):
    rng = random.Random(seed)
    stamp = 0
    out = []
    for _ in range(n):
        stamp += rng.choice((0, 1, 1_000_000))
        size = rng.choice((0, 12, 200, 4000)) * (60 if big and rng.random() < 0.05 else 1)
        out.append(('msg', rng.randrange(len(TOPICS)), stamp, rng.randbytes(size)))
        if rng.random() < 0.02:
            out.append(('close',))
    return out


@pytest.mark.parametrize('seed', [1, 2, 3])
def test_same_bytes_as_rosbags(tmp_path: Path, seed: int) -> None:
    events = _events(seed, 3000)
    assert _write(tmp_path / 'ours' / 'bag', True, events) == \
        _write(tmp_path / 'theirs' / 'bag', False, events)


def test_same_bytes_past_the_chunk_limit(tmp_path: Path) -> None:
    # Chunks that rosbags closes itself at its 1 MiB limit, with no close of ours.
    events = [e for e in _events(4, 4000, big=True) if e[0] == 'msg']
    assert sum(len(e[3]) for e in events) > 3 * MCAP_CHUNK_LIMIT
    assert _write(tmp_path / 'ours' / 'bag', True, events) == \
        _write(tmp_path / 'theirs' / 'bag', False, events)


def test_an_empty_chunk_is_not_closed(tmp_path: Path) -> None:
    store = get_typestore(Stores.ROS2_JAZZY)
    writer = Writer(tmp_path / 'b', version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    conn = writer.add_connection(*TOPICS[0], typestore=store)
    append = McapAppend(writer)
    assert not append.close_chunk()          # schemas and channels only, no message
    assert append.append(conn.id, 5, b'x') == append.chunk_bytes() > 0
    assert append.close_chunk() and append.chunk_bytes() == 0
    writer.close()


def test_another_release_is_refused() -> None:
    chunk = SimpleNamespace(bio=None, msgs={}, message_start_time=0, message_end_time=0)
    storage = SimpleNamespace(chunks=[], bio=None, channel_stats={}, message_start_time=0,
                              message_end_time=0, compression='', chunk=chunk)
    writer = SimpleNamespace(counts={}, min_timestamp=0, max_timestamp=0,
                             compression_mode=SimpleNamespace(name='NONE'), storage=storage)
    check_release(writer)                    # the shape of 0.11.9 passes
    del storage.channel_stats
    with pytest.raises(RosbagsReleaseError, match='channel_stats'):
        check_release(writer)
    storage.channel_stats = {}
    storage.compression = 'zstd'
    with pytest.raises(RosbagsReleaseError, match='uncompressed'):
        check_release(writer)
