"""A lean sequential walk over MCAP files, chunk by chunk, for reading long bags fast (pure).

mcap's ``StreamReader`` builds one Python object per message and per message-index entry, too
slow for an hour-long bag (docs/bags.md, Streaming). This walker reads the top-level records
itself and hands out each chunk's records as
one buffer with the record offsets of its messages per channel, taken from the chunk's
``MessageIndex`` records with numpy (no Python step per message); a chunk without them, or one
that brings new channels, is walked record by record. A reader then cuts the messages of one
topic out of many chunks at once (:mod:`hoist_bags.bag_stream`).

It reads what the MCAP specification calls the data section: ``Header``, ``Schema``,
``Channel``, ``Message`` (outside chunks too), ``Chunk`` (no compression, ``zstd`` or ``lz4``
through mcap's own dependencies) and ``MessageIndex``; other records are skipped. A file cut
short (no footer, a record cut in the middle) ends the walk at the last complete chunk and
:attr:`McapChunks.note` says where, as for :class:`hoist_bags.bag_reader.BagSource`.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, Callable, Dict, Iterator, List, Optional, Sequence, Tuple

import numpy as np

__all__ = ['McapChunks', 'ChunkRecords', 'MESSAGE_HEADER_BYTES']

MAGIC = b'\x89MCAP0\r\n'
OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_MESSAGE_INDEX = 2, 3, 4, 5, 6, 7
#: Bytes of a Message record before its data: opcode, length, channel id, sequence, log and
#: publish time.
MESSAGE_HEADER_BYTES = 1 + 8 + 2 + 4 + 8 + 8

_Q = struct.Struct('<Q')
_OPLEN = struct.Struct('<BQ')
_H = struct.Struct('<H')
_HH = struct.Struct('<HH')
_I = struct.Struct('<I')
_CHUNK_HEAD = struct.Struct('<QQQII')      # start, end, uncompressed size, crc, compression len


class _Cut(Exception):
    """The file ends inside a record."""


@dataclass
class ChunkRecords:
    """The records of one chunk (or of consecutive unchunked messages).

    Parameters
    ----------
    data : bytes
        The uncompressed records.
    offsets : dict
        ``{channel id: int64 array of the record offsets of its messages in data}``.
    start_ns, end_ns : int
        The chunk's message start and end (log) times.
    """

    data: bytes
    offsets: Dict[int, np.ndarray]
    start_ns: int
    end_ns: int


def _string(buf: bytes, pos: int) -> Tuple[str, int]:
    (n,) = _I.unpack_from(buf, pos)
    return bytes(buf[pos + 4:pos + 4 + n]).decode(), pos + 4 + n


def _covers(data: bytes, index: Dict[int, np.ndarray]) -> bool:
    """Whether the indexed messages are every record of ``data`` (no schema or channel)."""
    offs = np.concatenate(list(index.values()))
    if offs.size and (offs.min() < 0 or offs.max() + MESSAGE_HEADER_BYTES > len(data)):
        return False
    u8 = np.frombuffer(data, dtype=np.uint8)
    if offs.size and np.any(u8[offs] != OP_MESSAGE):
        return False
    lengths = u8[offs[:, None] + np.arange(1, 9)].copy().view('<u8').ravel()
    return int(lengths.sum()) + 9 * offs.size == len(data)


class McapChunks:
    """Walk the data section of MCAP files; the channel table persists between walks.

    Parameters
    ----------
    files : sequence of Path
        The storage files, in order.
    validate_crc : bool
        Check each chunk's CRC (zlib.crc32).
    """

    def __init__(self, files: Sequence[Path], validate_crc: bool = True) -> None:
        self.files = [Path(f) for f in files]
        self.validate_crc = validate_crc
        #: ``{schema id: schema name}`` and ``{channel id: (topic, schema name)}`` seen so far.
        self.schemas: Dict[int, str] = {}
        self.channels: Dict[int, Tuple[str, str]] = {}
        self._schema_of: Dict[int, int] = {}
        self.note = ''
        self.complete = True

    @property
    def total_bytes(self) -> int:
        """Return the size of the files."""
        return sum(f.stat().st_size for f in self.files)

    # -- records --------------------------------------------------------------------------
    def _schema(self, buf: bytes, pos: int) -> None:
        (sid,) = _H.unpack_from(buf, pos)
        name, _ = _string(buf, pos + 2)
        self.schemas[sid] = name
        for cid, schema_id in self._schema_of.items():
            if schema_id == sid:
                self.channels[cid] = (self.channels[cid][0], name)

    def _channel(self, buf: bytes, pos: int) -> None:
        cid, sid = _HH.unpack_from(buf, pos)
        topic, _ = _string(buf, pos + 4)
        self._schema_of[cid] = sid
        self.channels[cid] = (topic, self.schemas.get(sid, ''))

    def _walk(self, data: bytes) -> Dict[int, np.ndarray]:
        """Offsets of the messages per channel, walking the records one by one."""
        at: List[int] = []
        pos, n = 0, len(data)
        unpack = _OPLEN.unpack_from
        while pos + 9 <= n:
            op, length = unpack(data, pos)
            if op == OP_MESSAGE:
                at.append(pos)
            elif op == OP_SCHEMA:
                self._schema(data, pos + 9)
            elif op == OP_CHANNEL:
                self._channel(data, pos + 9)
            pos += 9 + length
        if not at:
            return {}
        offs = np.asarray(at, dtype=np.int64)
        u8 = np.frombuffer(data, dtype=np.uint8)
        cids = u8[offs + 9].astype(np.int64) | (u8[offs + 10].astype(np.int64) << 8)
        return {int(c): offs[cids == c] for c in np.unique(cids)}

    # -- the walk -------------------------------------------------------------------------
    def chunks(self, start_ns: Optional[int] = None, stop_ns: Optional[int] = None,
               progress: Optional[Callable[[int], None]] = None) -> Iterator[ChunkRecords]:
        """Yield the chunks of every file in order (those overlapping ``[start, stop]``).

        ``progress(n)`` is called with the bytes read since its last call. A chunk outside the
        time range is skipped without being read (its channels must be known from an earlier
        walk, as in a second pass).
        """
        self.note, self.complete = '', True
        for path in self.files:
            with path.open('rb') as f:
                yield from self._file(path, f, start_ns, stop_ns, progress)

    def _file(self, path: Path, f: BinaryIO, start_ns: Optional[int],
              stop_ns: Optional[int], progress) -> Iterator[ChunkRecords]:
        size = path.stat().st_size
        last = 0

        def read(n: int) -> bytes:
            data = f.read(n)
            if len(data) != n:
                raise _Cut('EndOfFile')
            return data

        pending: Optional[Tuple[bytes, int, int]] = None
        index: Dict[int, np.ndarray] = {}
        loose = bytearray()
        loose_t = [0, 0]

        def flush():
            nonlocal pending, index
            out = []
            if pending is not None:
                data, t0, t1 = pending
                known = (index and all(c in self.channels for c in index)
                         and _covers(data, index))
                out.append(ChunkRecords(data, index if known else self._walk(data), t0, t1))
                pending, index = None, {}
            if loose:
                data = bytes(loose)
                loose.clear()
                out.append(ChunkRecords(data, self._walk(data), loose_t[0], loose_t[1]))
            return out

        footer = False
        try:
            if read(len(MAGIC)) != MAGIC:
                raise _Cut('no MCAP magic')
            while True:
                head = f.read(9)
                if not head:
                    break
                if len(head) != 9:
                    raise _Cut('EndOfFile')
                op, length = _OPLEN.unpack(head)
                if op != OP_MESSAGE_INDEX and op != OP_MESSAGE:
                    yield from flush()
                if progress is not None:
                    pos = f.tell()
                    progress(pos - last)
                    last = pos
                if op == OP_CHUNK:
                    c_head = read(_CHUNK_HEAD.size)
                    t0, t1, usize, crc, clen = _CHUNK_HEAD.unpack(c_head)
                    compression = read(clen).decode()
                    (rlen,) = _Q.unpack(read(8))
                    rest = length - _CHUNK_HEAD.size - clen - 8 - rlen
                    if rest < 0:
                        raise _Cut('chunk record shorter than its records')
                    outside = ((start_ns is not None and t1 < start_ns)
                               or (stop_ns is not None and t0 > stop_ns))
                    if outside:
                        f.seek(rlen + rest, 1)
                        if f.tell() > size:
                            raise _Cut('EndOfFile')
                        continue
                    data = self._decompress(read(rlen), compression, usize, crc)
                    f.seek(rest, 1)
                    pending = (data, t0, t1)
                elif op == OP_MESSAGE_INDEX:
                    content = read(length)
                    if pending is not None:
                        (cid,) = _H.unpack_from(content, 0)
                        (n,) = _I.unpack_from(content, 2)
                        pairs = np.frombuffer(content, dtype='<u8', count=n // 8, offset=6)
                        index[cid] = pairs[1::2].astype(np.int64)
                elif op == OP_MESSAGE:
                    content = read(length)
                    (t,) = _Q.unpack_from(content, 6)
                    if not loose:
                        loose_t[0] = t
                    loose_t[1] = t
                    loose.extend(head)
                    loose.extend(content)
                elif op in (OP_SCHEMA, OP_CHANNEL):
                    content = read(length)
                    (self._schema if op == OP_SCHEMA else self._channel)(content, 0)
                elif op == OP_FOOTER:
                    footer = True
                    break
                else:
                    f.seek(length, 1)
                    if f.tell() > size:
                        raise _Cut('EndOfFile')
        except _Cut as why:
            self.note = f'{path.name} ends in an incomplete record at byte {f.tell()} ({why})'
            self.complete = False
        except (ValueError, zlib.error, UnicodeDecodeError, struct.error, OverflowError,
                MemoryError, IndexError) as err:
            self.note = (f'{path.name} ends in an unreadable record at byte {f.tell()} '
                         f'({type(err).__name__}: {err})')
            self.complete = False
        yield from flush()
        if not footer and self.complete:
            self.note = f'{path.name} ends without its summary and footer'
            self.complete = False
        if progress is not None:
            progress(max(size - last, 0))

    def _decompress(self, raw: bytes, compression: str, usize: int, crc: int) -> bytes:
        if compression == '':
            data = raw
        elif compression == 'zstd':
            import zstandard
            data = zstandard.decompress(raw, usize)
        elif compression == 'lz4':
            import lz4.frame
            data = lz4.frame.decompress(raw)
        else:
            raise ValueError(f'chunk compression {compression!r} is not supported')
        if len(data) != usize:
            raise ValueError(f'chunk of {len(data)} bytes, its header says {usize}')
        if self.validate_crc and crc and zlib.crc32(data) != crc:
            raise ValueError('chunk CRC mismatch')
        return data

    def scan_channels(self) -> List[Tuple[str, str]]:
        """Walk every file once for its channels; return the ``(topic, schema name)`` pairs."""
        for _ in self.chunks():
            pass
        return sorted(set(self.channels.values()))
