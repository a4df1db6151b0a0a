"""The CDR codec of the graph's messages: ``sensor_msgs/JointState`` channel records and Clock.

One module for the bytes, so that the bag writer (which builds bags without ROS), the bag
reader (which cuts stamps and values out of thousands of messages at once) and the replay tool
agree on one layout. The layout is XCDR1 (plain CDR) as rmw_fastrtps and rosbags write it:
a 4-byte encapsulation header (``00 01`` little endian, ``00 00`` big endian, then two option
bytes), then the fields, each aligned to its size counted from the end of the header::

    header.stamp.sec  int32      header.stamp.nanosec  uint32
    header.frame_id   uint32 length (with the NUL) + bytes + NUL
    name[]            uint32 count, then per string: align 4, uint32 length + bytes + NUL
    position[]        align 4, uint32 count, align 8, count float64
    velocity[]        align 4, uint32 count (0 here), ...
    effort[]          align 4, uint32 count (0 here), ...

The encoder writes little endian with zero padding, byte for byte what ``rosbags``'
``serialize_cdr`` gives; ``rclpy.serialization`` reads it back to the same message and writes
the same field layout (its padding bytes are not zeroed and it may append trailing bytes, so
only those differ). Both are tested
in ``test/test_cdr.py``; the decoders read both byte orders.

Pure Python and numpy: no rclpy, no rosbags import.
"""

from __future__ import annotations

import struct
from typing import List, Optional, Sequence, Tuple

import numpy as np

__all__ = ['CdrError', 'ENCAPSULATION_LE', 'encode_joint_state', 'encode_clock', 'cdr_stamp_ns',
           'decode_joint_state', 'decode_joint_states', 'decode_joint_state_rows']

#: Encapsulation header of little-endian plain CDR.
ENCAPSULATION_LE = b'\x00\x01\x00\x00'

_STAMP_LE = struct.Struct('<iI')
_STAMP_BE = struct.Struct('>iI')
_U32 = struct.Struct('<I')
_NS = 1_000_000_000


class CdrError(ValueError):
    """A buffer is not the CDR of the expected message (the message says what is wrong)."""


def _align(buf: bytearray, n: int) -> None:
    pad = (-(len(buf) - 4)) % n
    if pad:
        buf.extend(b'\x00' * pad)


def encode_joint_state(stamp_ns: int, names: Sequence[str], values: Sequence[float]) -> bytes:
    """Serialize a channel record (``sensor_msgs/JointState``, CDR little endian).

    Parameters
    ----------
    stamp_ns : int
        Header stamp in nanoseconds (>= 0).
    names : sequence of str
        ``name[]``, the channel names.
    values : sequence of float
        ``position[]``, one per name; ``velocity`` and ``effort`` are empty, ``frame_id`` is
        empty.
    """
    sec, nsec = divmod(int(stamp_ns), _NS)
    buf = bytearray(ENCAPSULATION_LE)
    buf += _STAMP_LE.pack(sec, nsec)
    buf += _U32.pack(1) + b'\x00'                   # frame_id ''
    _align(buf, 4)
    buf += _U32.pack(len(names))
    for name in names:
        raw = name.encode()
        _align(buf, 4)
        buf += _U32.pack(len(raw) + 1) + raw + b'\x00'
    _align(buf, 4)
    buf += _U32.pack(len(values))
    if len(values):
        _align(buf, 8)
        buf += struct.pack(f'<{len(values)}d', *values)
    _align(buf, 4)
    buf += _U32.pack(0)                              # velocity []
    _align(buf, 4)
    buf += _U32.pack(0)                              # effort []
    return bytes(buf)


def encode_clock(stamp_ns: int) -> bytes:
    """Serialize a ``rosgraph_msgs/Clock`` (CDR little endian)."""
    return ENCAPSULATION_LE + _STAMP_LE.pack(*divmod(int(stamp_ns), _NS))


def cdr_stamp_ns(data: bytes) -> int:
    """Return the first ``builtin_interfaces/Time`` of a CDR message, in nanoseconds.

    That is ``header.stamp`` of a JointState or DiagnosticArray and ``clock`` of a Clock: in all
    three it is the first field, right after the 4-byte encapsulation header.

    Raises
    ------
    CdrError
        If the buffer is too short to hold a stamp.
    """
    if len(data) < 12:
        raise CdrError(f'serialized message of {len(data)} bytes is too short for a stamp')
    sec, nsec = (_STAMP_BE if data[1] == 0 else _STAMP_LE).unpack_from(data, 4)
    return sec * _NS + nsec


def decode_joint_state(data: bytes) -> Tuple[int, Tuple[str, ...], np.ndarray, int]:
    """Parse a JointState CDR message: ``(stamp_ns, names, positions, position offset)``.

    ``position offset`` is where the float64 positions start in ``data`` (the batch decoder
    cuts them out of many messages of one layout at once).

    Raises
    ------
    CdrError
        If ``data`` is not a JointState in plain CDR.
    """
    if len(data) < 16 or data[0] != 0 or data[1] not in (0, 1):
        raise CdrError('not a CDR message')
    end = '<' if data[1] == 1 else '>'
    u32 = struct.Struct(end + 'I')
    pos = 4

    def align(n: int) -> None:
        nonlocal pos
        pos += (-(pos - 4)) % n

    try:
        sec, nsec = struct.unpack_from(end + 'iI', data, pos)
        pos += 8
        (flen,) = u32.unpack_from(data, pos)
        pos += 4 + flen
        align(4)
        (count,) = u32.unpack_from(data, pos)
        pos += 4
        names = []
        for _ in range(count):
            align(4)
            (slen,) = u32.unpack_from(data, pos)
            names.append(data[pos + 4:pos + 3 + slen].decode())
            pos += 4 + slen
        align(4)
        (count,) = u32.unpack_from(data, pos)
        pos += 4
        if count:
            align(8)
        values = np.frombuffer(data, dtype=end + 'f8', count=count,
                               offset=pos).astype(np.float64)
    except (struct.error, UnicodeDecodeError, ValueError) as err:
        raise CdrError(str(err)) from None
    return sec * _NS + nsec, tuple(names), values, pos


def decode_joint_states(datas: Sequence[bytes], names: Sequence[str],
                        skipped: Optional[List[str]] = None) -> Tuple[np.ndarray, np.ndarray]:
    """Decode many JointState messages of the channels ``names``: ``(stamps_ns, values)``.

    The messages of one topic share one byte layout (same names, same frame id): after the
    first message is parsed, every message of the same size, names and tail is cut out at once
    with numpy; the others are parsed one by one.

    Parameters
    ----------
    datas : sequence of bytes
        The CDR messages.
    names : sequence of str
        The channels every message must carry, in order.
    skipped : list of str, optional
        If given, a malformed message, or one with other channels, is left out of the result
        and why is appended here, instead of raising.

    Returns
    -------
    stamps_ns : numpy.ndarray
        ``(n,)`` int64 (n: the messages not left out).
    values : numpy.ndarray
        ``(n, len(names))`` float64, the positions.

    Raises
    ------
    CdrError
        If a message is malformed or carries other channels (the message names its index),
        unless ``skipped`` is given.
    """
    names = tuple(names)
    n_ch = len(names)
    n = len(datas)
    stamps = np.zeros(n, dtype=np.int64)
    values = np.zeros((n, n_ch), dtype=np.float64)
    if not n:
        return stamps, values
    bad = np.zeros(n, dtype=bool)

    def refuse(i: int, why: str) -> int:
        if skipped is None:
            raise CdrError(why)
        bad[i] = True
        skipped.append(why)
        return -1

    def slow(i: int) -> int:
        try:
            stamp, got, vals, off = decode_joint_state(datas[i])
        except CdrError as err:
            return refuse(i, f'message {i} is not a JointState record ({err})')
        if got != names or vals.shape != (n_ch,):
            return refuse(i, f'message {i} has channels {list(got)} ({vals.size} values), '
                             f'the contract says {list(names)}')
        stamps[i] = stamp
        values[i] = vals
        return off

    i_first = 0
    off = slow(0)
    while off < 0:                      # the first good message is the layout's template
        i_first += 1
        if i_first == n:
            return stamps[:0], values[:0]
        off = slow(i_first)
    first = datas[i_first]
    size = len(first)
    end = off + 8 * n_ch
    head, tail = first[12:off], first[end:]
    if first[1] == 1:
        fast = [i for i, d in enumerate(datas)
                if len(d) == size and d[12:off] == head and d[end:] == tail]
    else:
        fast = []
    if fast:
        idx = np.asarray(fast, dtype=np.int64)
        blob = np.frombuffer(b''.join([datas[i] for i in fast]), dtype=np.uint8)
        blob = blob.reshape(len(fast), size)
        stamps[idx], values[idx] = _cut_rows(blob, off, n_ch)
    if len(fast) != n:
        done = np.zeros(n, dtype=bool)
        done[fast] = True
        done[:i_first + 1] = True
        for i in np.flatnonzero(~done):
            slow(int(i))
    if bad.any():
        return stamps[~bad], values[~bad]
    return stamps, values


def _cut_rows(blob: np.ndarray, off: int, n_ch: int) -> Tuple[np.ndarray, np.ndarray]:
    """Cut stamps and positions out of ``(n, size)`` little-endian records of one layout."""
    sec = np.ascontiguousarray(blob[:, 4:8]).view('<i4').ravel().astype(np.int64)
    nsec = np.ascontiguousarray(blob[:, 8:12]).view('<u4').ravel().astype(np.int64)
    values = np.ascontiguousarray(blob[:, off:off + 8 * n_ch]).view('<f8')
    return sec * _NS + nsec, values.reshape(blob.shape[0], n_ch)


def decode_joint_state_rows(rows: np.ndarray, names: Sequence[str],
                            skipped: Optional[List[str]] = None
                            ) -> Tuple[np.ndarray, np.ndarray]:
    """Decode JointState messages of one size given as the rows of a ``uint8`` matrix.

    The batch form of :func:`decode_joint_states` for a reader that cuts the messages of a
    topic out of its storage chunks at once (``hoist_bags.bag_stream``): when every row
    has the layout of the first (same names, frame id and tail, little endian), the stamps and
    values are cut out without one Python step per message; otherwise the rows are decoded by
    :func:`decode_joint_states`, with the same results and errors.

    Parameters
    ----------
    rows : numpy.ndarray
        ``(n, size)`` uint8, one serialized message per row.
    names : sequence of str
        The channels every message must carry, in order.
    skipped : list of str, optional
        As for :func:`decode_joint_states`.

    Returns
    -------
    stamps_ns, values : numpy.ndarray
        As for :func:`decode_joint_states`.
    """
    names = tuple(names)
    n_ch = len(names)
    n = rows.shape[0]
    if n and rows.shape[1] >= 16 and rows[0, 1] == 1:
        try:
            _, got, vals, off = decode_joint_state(rows[0].tobytes())
        except CdrError:
            got, off = None, 0
        end = off + 8 * n_ch
        if got == names and vals.shape == (n_ch,) and end <= rows.shape[1]:
            same = np.all(rows[:, 12:off] == rows[0, 12:off], axis=1)
            same &= np.all(rows[:, end:] == rows[0, end:], axis=1)
            same &= np.all(rows[:, :4] == rows[0, :4], axis=1)
            if same.all():
                return _cut_rows(rows, off, n_ch)
    return decode_joint_states([r.tobytes() for r in rows], names, skipped)
