"""Conversion between channel records (``sensor_msgs/JointState``) and numpy vectors.

:func:`to_msg` builds a message (it imports ``sensor_msgs``); :func:`from_msg` reads any object
with ``header.stamp``, ``name`` and ``position``, so it works on rclpy messages and on messages
deserialised from a bag by rosbags alike.

:class:`RecordCodec` is the serialized form of the same records, the nodes' hot path: rclpy
publishes ``bytes`` as they are and a ``raw=True`` subscription hands them over, so a sample
never becomes a Python ``JointState`` with 19 name strings. It encodes with a CDR template of
the topic (the names block is fixed by the contract: only the stamp and the values change) and
decodes a record of the contract's layout by comparing its names block with the template's and
cutting the values out with numpy; anything else goes through the full decoder
(:func:`hoist_msgs_py.cdr.decode_joint_state`) and the checks of :func:`from_msg`, with the
same errors.
"""

from __future__ import annotations

import math
import struct
from typing import Any, Dict, Sequence, Tuple

import numpy as np

from hoist_msgs_py.cdr import (ENCAPSULATION_LE, CdrError, cdr_stamp_ns, decode_joint_state,
                               encode_joint_state)
from hoist_msgs_py.contract import SAMPLE_PERIOD_S, Topic

__all__ = ['RecordError', 'RecordCodec', 'to_msg', 'stamp_ns_of', 'sample_of', 'from_msg',
           'by_name', 'check_record', 'stamp_text']


class RecordError(ValueError):
    """A message does not match the contract of its topic."""


def to_msg(topic: Topic, stamp_ns: int, values: Sequence[float]) -> Any:
    """Build the ``JointState`` record of ``topic`` for one sample.

    Parameters
    ----------
    topic : Topic
        A channel-record topic of :mod:`hoist_msgs_py.contract`.
    stamp_ns : int
        Sample time in nanoseconds (``contract.stamp_to_ns(k)``).
    values : sequence of float
        One value per channel, in contract order.

    Returns
    -------
    sensor_msgs.msg.JointState
    """
    from sensor_msgs.msg import JointState

    if len(values) != len(topic.channels):
        raise RecordError(f'{topic.name}: {len(values)} values for {len(topic.channels)} '
                          f'channels ({", ".join(topic.channel_names)})')
    msg = JointState()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(stamp_ns), 1_000_000_000)
    msg.name = list(topic.channel_names)
    msg.position = [float(v) for v in values]
    return msg


def stamp_ns_of(msg: Any) -> int:
    """Return the header stamp of a message in integer nanoseconds."""
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def sample_of(msg: Any, dt_s: float = SAMPLE_PERIOD_S) -> int:
    """Return the sample index ``k`` a record is stamped with."""
    return int(round(stamp_ns_of(msg) / (dt_s * 1e9)))


def from_msg(topic: Topic, msg: Any, *, require_finite: bool = False) -> Tuple[int, np.ndarray]:
    """Read a channel record of ``topic``.

    Parameters
    ----------
    topic : Topic
        The contract topic the message came on.
    msg : JointState-like
        Any object with ``header.stamp``, ``name`` and ``position``.
    require_finite : bool
        Reject NaN and infinite values too.

    Returns
    -------
    stamp_ns : int
        The header stamp in nanoseconds.
    values : numpy.ndarray
        The channel values in contract order (float64).

    Raises
    ------
    RecordError
        If the names or the number of values differ from the contract, or (with
        ``require_finite``) a value is not finite.
    """
    values = np.asarray(msg.position, dtype=np.float64)
    check_record(topic, tuple(msg.name), values, require_finite)
    return stamp_ns_of(msg), values


def by_name(topic: Topic, msg: Any) -> Dict[str, float]:
    """Return a channel record of ``topic`` as ``{channel: value}`` (the checks of from_msg).

    Raises
    ------
    RecordError
        As :func:`from_msg`.
    """
    return dict(zip(topic.channel_names, from_msg(topic, msg)[1].tolist()))


def check_record(topic: Topic, names: Tuple[str, ...], values: np.ndarray,
                 require_finite: bool = False) -> None:
    """Check the names and values of a record of ``topic`` (the rules of :func:`from_msg`).

    Raises
    ------
    RecordError
        If the names or the number of values differ from the contract, or (with
        ``require_finite``) a value is not finite; the message names what is wrong.
    """
    if names != topic.channel_names:
        raise RecordError(f'{topic.name}: channel names {list(names)} differ from the contract '
                          f'{list(topic.channel_names)}')
    if values.shape != (len(topic.channels),):
        raise RecordError(f'{topic.name}: {values.size} values in position[] for '
                          f'{len(topic.channels)} channels')
    if require_finite and not all(math.isfinite(v) for v in values):
        bad = [n for n, v in zip(names, values) if not math.isfinite(v)]
        raise RecordError(f'{topic.name}: non-finite value in {", ".join(bad)}')


_STAMP = struct.Struct('<iI')
_NS = 1_000_000_000
#: The last record decoded per topic, ``[data, stamp_ns, values]``: the composed graph hands
#: one bytes object to every local subscriber, and each gets a copy of one decode.
_LAST_DECODED: Dict[str, list] = {}


def stamp_text(data: bytes) -> str:
    """Return ``'stamp <sec> s <nanosec> ns'`` of a serialized record, for an error message."""
    try:
        sec, nsec = divmod(cdr_stamp_ns(data), _NS)
    except CdrError:
        return f'no stamp: {len(data)} bytes'
    return f'stamp {sec} s {nsec} ns'


class RecordCodec:
    """The serialized (CDR) records of one contract topic: :meth:`encode` and :meth:`decode`.

    The bytes are those of :func:`hoist_msgs_py.cdr.encode_joint_state` (little endian, zero
    padding, empty ``frame_id``, ``velocity`` and ``effort``): the template is encoded once and
    split at the stamp and at the values, so that a record is three joins.

    Parameters
    ----------
    topic : Topic
        A channel-record topic of :mod:`hoist_msgs_py.contract`.
    """

    __slots__ = ('topic', 'n', 'offset', 'end', '_block', '_tail', '_last')

    def __init__(self, topic: Topic) -> None:
        self.topic = topic
        self.n = len(topic.channels)
        template = encode_joint_state(0, topic.channel_names, [0.0] * self.n)
        #: Where the float64 values start in a record, and where they end.
        self.offset = decode_joint_state(template)[3]
        self.end = self.offset + 8 * self.n
        self._block = template[12:self.offset]        # frame_id, names, count, padding
        self._tail = template[self.end:]              # velocity [], effort []
        self._last = _LAST_DECODED.setdefault(topic.name, [None, 0, None])

    def encode(self, stamp_ns: int, values: Any) -> bytes:
        """Return the CDR of the record stamped ``stamp_ns`` with ``values`` (contract order).

        Raises
        ------
        RecordError
            If the number of values is not the number of channels.
        """
        v = np.asarray(values, dtype=np.float64)
        if v.shape != (self.n,):
            raise RecordError(f'{self.topic.name}: {v.size} values for {self.n} channels '
                              f'({", ".join(self.topic.channel_names)})')
        return b''.join((ENCAPSULATION_LE, _STAMP.pack(*divmod(int(stamp_ns), _NS)),
                         self._block, v.tobytes(), self._tail))

    def decode(self, data: bytes, require_finite: bool = False) -> Tuple[int, np.ndarray]:
        """Read a serialized record: ``(stamp_ns, values)``, as :func:`from_msg` reads a message.

        A record of the contract's layout (little endian, the template's names block) is cut
        out at the known offset; any other buffer is parsed by the full decoder and checked by
        :func:`check_record`, so that what is refused and why is the same as for a message.

        Raises
        ------
        RecordError
            If ``data`` is not a JointState, its names or number of values differ from the
            contract, or (with ``require_finite``) a value is not finite.
        """
        if type(data) is not bytes:
            data = bytes(data)
        last = self._last
        if data is last[0]:                 # decoded (and found finite) already
            return last[1], last[2].copy()
        if data.startswith(self._block, 12) and data.startswith(b'\x00\x01') \
                and len(data) >= self.end:
            sec, nsec = _STAMP.unpack_from(data, 4)
            values = np.frombuffer(data, dtype='<f8', count=self.n, offset=self.offset).copy()
            # A sum of Python floats is finite unless a value is not (or they overflow,
            # then the exact check below passes them): no numpy call, no numpy warning.
            if not math.isfinite(sum(values.tolist())):
                if require_finite:
                    check_record(self.topic, self.topic.channel_names, values, True)
                return sec * _NS + nsec, values
            stamp_ns = sec * _NS + nsec
            last[0], last[1], last[2] = data, stamp_ns, values.copy()
            return stamp_ns, values
        try:
            stamp_ns, names, values, _ = decode_joint_state(bytes(data))
        except CdrError as exc:
            raise RecordError(f'{self.topic.name}: not a JointState record ({exc})') from None
        check_record(self.topic, names, values, require_finite)
        return stamp_ns, values
