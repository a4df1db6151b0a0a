"""Messages into rosbags' open MCAP chunk at a fraction of ``Writer.write``'s cost (pure).

rosbags' ``Writer.write`` looks the connection up in a list of dataclasses and builds each
Message record field by field in a ``BytesIO`` of its own: about nine microseconds a message,
a fifth of a real-time sample's recording (docs/bags.md, Writing). :class:`McapAppend` writes
the same bytes (opcode 5, the record length, channel id, sequence 0, log time = publish time,
the data) with one ``struct`` pack, and keeps the counters that rosbags' ``close()`` writes into
the summary and ``metadata.yaml``: ``Writer.counts`` and its time span, ``McapWriter``'s
``channel_stats``, its time span and the open chunk's (``PendingChunk``: span, ``bio``,
``msgs``).

This is the one place that writes into rosbags' internals; :func:`check_release` refuses a
release whose attributes differ, and ``hoist_bags/test/test_rosbags_append.py`` compares a bag
written here with one written by ``Writer.write``, byte for byte.
"""

from __future__ import annotations

import collections
import struct
from io import BytesIO
from typing import Any

import numpy as np

__all__ = ['McapAppend', 'RosbagsReleaseError', 'check_release', 'MCAP_CHUNK_LIMIT']

#: rosbags closes its open chunk once it holds more than this, bytes (``McapWriter.write``).
MCAP_CHUNK_LIMIT = 2 ** 20
#: opcode, record length, channel id, sequence, log time, publish time.
_MESSAGE = struct.Struct('<BQHIQQ')
_MESSAGE_BODY = _MESSAGE.size - 9          # the record length without opcode and length field
_OP_MESSAGE, _OP_CHUNK, _OP_MESSAGE_INDEX = 0x05, 0x06, 0x07
_OPLEN = struct.Struct('<BQ')
#: Chunk record up to its compression: start, end, uncompressed size, crc (0, as rosbags).
_CHUNK_HEAD = struct.Struct('<QQQI')
_INDEX_HEAD = struct.Struct('<BQHI')       # opcode, record length, channel id, entries bytes
_CHUNK_INDEX_HEAD = struct.Struct('<QQQQI')
_CHANNEL_OFFSET = struct.Struct('<HQ')
_Q = struct.Struct('<Q')
_QQ = struct.Struct('<QQ')


class RosbagsReleaseError(RuntimeError):
    """The installed rosbags does not have the writer internals this module writes into."""


def check_release(writer: Any) -> None:
    """Raise :class:`RosbagsReleaseError` unless ``writer`` (an open rosbags ``Writer``) has them.

    Checked: the writer's ``counts``, ``min_timestamp``, ``max_timestamp``, no message
    compression, and an MCAP storage with ``chunk`` (``bio``, ``msgs``, its time span),
    ``close_chunk()``, ``bio``, ``channel_stats`` and its time span.
    """
    storage = getattr(writer, 'storage', None)
    chunk = getattr(storage, 'chunk', None)
    wanted = [(writer, ('counts', 'min_timestamp', 'max_timestamp', 'compression_mode')),
              (storage, ('chunks', 'bio', 'channel_stats', 'message_start_time',
                         'message_end_time', 'compression')),
              (chunk, ('bio', 'msgs', 'message_start_time', 'message_end_time'))]
    missing = [name for obj, names in wanted for name in names if not hasattr(obj, name)]
    if missing:
        raise RosbagsReleaseError(f'this rosbags release has no {", ".join(missing)} in its '
                                  'MCAP writer; pin rosbags==0.11.9 (requirements-rig.txt)')
    if getattr(writer.compression_mode, 'name', '') != 'NONE' or \
            getattr(storage, 'compression', None) != '':
        raise RosbagsReleaseError('McapAppend writes uncompressed chunks only, the writer '
                                  f'has compression mode {writer.compression_mode!r}')
    try:
        from rosbags.rosbag2.storage_mcap import PendingChunk
        PendingChunk(2 ** 63 - 1, 0, BytesIO(), {})
    except (ImportError, TypeError) as err:
        raise RosbagsReleaseError(f'this rosbags release has no PendingChunk(start, end, bio, '
                                  f'msgs): {err}; pin rosbags==0.11.9') from None


class McapAppend:
    """Append Message records to an open rosbags MCAP ``Writer``, as ``Writer.write`` does.

    Parameters
    ----------
    writer : rosbags.rosbag2.Writer
        Opened with ``StoragePlugin.MCAP`` and no compression; checked by
        :func:`check_release`.
    """

    __slots__ = ('_writer', '_storage', '_pending')

    def __init__(self, writer: Any) -> None:
        check_release(writer)
        from rosbags.rosbag2.storage_mcap import PendingChunk

        self._writer = writer
        self._storage = writer.storage
        self._pending = PendingChunk

    def append(self, channel_id: int, stamp_ns: int, data: bytes) -> int:
        """Write one message of connection ``channel_id`` at log time ``stamp_ns``.

        Returns the bytes the open chunk holds after it (rosbags closes it past
        :data:`MCAP_CHUNK_LIMIT`, as its own ``write`` does).
        """
        writer, storage = self._writer, self._storage
        chunk = storage.chunk
        bio = chunk.bio
        if stamp_ns < writer.min_timestamp:
            writer.min_timestamp = stamp_ns
        if stamp_ns > writer.max_timestamp:
            writer.max_timestamp = stamp_ns
        if stamp_ns < storage.message_start_time:
            storage.message_start_time = stamp_ns
        if stamp_ns > storage.message_end_time:
            storage.message_end_time = stamp_ns
        if stamp_ns < chunk.message_start_time:
            chunk.message_start_time = stamp_ns
        if stamp_ns > chunk.message_end_time:
            chunk.message_end_time = stamp_ns
        writer.counts[channel_id] += 1
        storage.channel_stats[channel_id] += 1
        chunk.msgs[channel_id].append((stamp_ns, bio.tell()))
        bio.write(_MESSAGE.pack(_OP_MESSAGE, _MESSAGE_BODY + len(data), channel_id, 0,
                                stamp_ns, stamp_ns))
        bio.write(data)
        size = bio.tell()
        if size > MCAP_CHUNK_LIMIT:
            self._write_chunk()
            return 0
        return size

    def chunk_bytes(self) -> int:
        """Return the bytes of the open chunk."""
        return self._storage.chunk.bio.tell()

    def close_chunk(self) -> bool:
        """Close and flush the open chunk if it holds a message; return whether it did."""
        storage = self._storage
        if storage.chunk.bio.tell() and storage.chunk.msgs:
            self._write_chunk()
            storage.bio.flush()
            return True
        return False

    def _write_chunk(self) -> None:
        """Write the open chunk, its message indexes and its chunk index entry.

        The bytes of rosbags' ``McapWriter.close_chunk`` (uncompressed), with the index entries
        packed by numpy instead of two calls per message.
        """
        storage = self._storage
        chunk = storage.chunk
        start, end = chunk.message_start_time, chunk.message_end_time
        records = chunk.bio.getvalue()
        size = len(records)
        body = b''.join((_CHUNK_HEAD.pack(start, end, size, 0), b'\0\0\0\0',
                         _Q.pack(size), records))
        out = storage.bio
        chunk_start = out.tell()
        out.write(_OPLEN.pack(_OP_CHUNK, len(body)))
        out.write(body)
        chunk_end = out.tell()
        offsets = []
        for cid, msgs in chunk.msgs.items():
            offsets.append((cid, out.tell()))
            entries = np.asarray(msgs, dtype='<u8').tobytes()
            out.write(_INDEX_HEAD.pack(_OP_MESSAGE_INDEX, 6 + len(entries), cid, len(entries)))
            out.write(entries)
        index = BytesIO()
        index.write(_CHUNK_INDEX_HEAD.pack(start, end, chunk_start, chunk_end - chunk_start,
                                           _CHANNEL_OFFSET.size * len(offsets)))
        for cid, offset in offsets:
            index.write(_CHANNEL_OFFSET.pack(cid, offset))
        index.write(_Q.pack(out.tell() - chunk_end))
        index.write(b'\0\0\0\0')
        index.write(_QQ.pack(size, size))
        storage.chunks.append(index)
        storage.chunk = self._pending(2 ** 63 - 1, 0, BytesIO(), collections.defaultdict(list))
