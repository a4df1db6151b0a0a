"""The UDP packet protocol between the rig driver and a real-time target (pure, no rclpy).

A real rig's DAQ is served by a real-time target (an xPC or Speedgoat box, or any controller
that can send and receive UDP datagrams). The rig driver (host) and the target exchange small
fixed-layout datagrams, little-endian, one per message, described in ``docs/udp-protocol.md``:

========  ======  =====  ===============================================================
offset    size    type   field
========  ======  =====  ===============================================================
0         4       4s     magic ``b'HRIG'``
4         1       u8     protocol version (:data:`PROTOCOL_VERSION`)
5         1       u8     message kind (:class:`Kind`)
6         2       u16    flags (:class:`Flag`)
8         4       u32    session id (chosen by the host in ``RESET``, echoed by the target)
12        4       u32    sequence number (per sender and session, +1 per datagram, wraps)
16        8       i64    sample index k
24        n       ...    payload (by kind, below)
24 + n    4       u32    CRC-32 (zlib/IEEE 802.3) of bytes ``0 .. 24 + n - 1``
========  ======  =====  ===============================================================

Payloads: ``MEASUREMENT`` carries the ``RIG_MEASUREMENT`` channels of sample k in contract
order as float64; ``COMMAND`` carries the two valve voltages (float64, V) to apply over sample
k, and its header's sample index is the sample k of the measurement it answers; ``INFO`` (the
target's answer to ``RESET``) carries the sample period, the profile length and the channel
count; ``RESET`` and ``STOP`` carry nothing.

:class:`PacketValidator` checks every received datagram (length, magic, version, kind,
checksum, session, sequence) and counts the rejections by :class:`Reject` reason.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass, field
from enum import IntEnum, IntFlag
from typing import Dict, Iterable, Optional, Tuple

import numpy as np

from hoist_msgs_py.contract import RIG_MEASUREMENT

#: First four bytes of every datagram.
MAGIC = b'HRIG'
#: Version of this layout; a receiver rejects any other.
PROTOCOL_VERSION = 1
#: Header: magic, version, kind, flags, session, sequence, sample index.
HEADER = struct.Struct('<4sBBHIIq')
#: Trailer: CRC-32 of everything before it.
TRAILER = struct.Struct('<I')
#: Number of float64 values in a measurement (the RIG_MEASUREMENT channels).
N_MEASUREMENT = len(RIG_MEASUREMENT.channels)
#: Number of valve voltages in a command.
N_COMMAND = 2
#: ``INFO`` payload: sample period (s), profile length (-1 if endless), channel count, reserved.
INFO_PAYLOAD = struct.Struct('<dqII')
#: Sequence numbers are 32-bit and wrap.
SEQ_MODULO = 1 << 32


class Kind(IntEnum):
    """Message kind (header byte 5)."""

    RESET = 1        #: host -> target: reset the rig model / DAQ and start a session
    INFO = 2         #: target -> host: answer to RESET (dt_s, n_steps, channel count)
    MEASUREMENT = 3  #: target -> host: y[k]
    COMMAND = 4      #: host -> target: u[k], applied over sample k
    STOP = 5         #: host -> target: end the session, valves to 0 V


class Flag(IntFlag):
    """Header flags (u16)."""

    NONE = 0
    #: MEASUREMENT: the profile has ended (k == n_steps); no further step will be taken.
    PROFILE_DONE = 1
    #: MEASUREMENT: the target's own interlock holds the valves at 0 V.
    TARGET_SAFE = 2
    #: COMMAND: the host's rig node is in the safe state (voltages are 0 V for a fault).
    HOST_SAFE = 4
    #: COMMAND: a retransmission of a command already sent for this sample.
    RESEND = 8


class Reject(IntEnum):
    """Why a received datagram was rejected (0 means accepted)."""

    OK = 0
    LENGTH = 1      #: shorter than header + trailer, or wrong length for its kind
    MAGIC = 2       #: first four bytes are not MAGIC
    VERSION = 3     #: unknown protocol version
    KIND = 4        #: unknown kind, or a kind this receiver does not take
    CHECKSUM = 5    #: CRC-32 mismatch
    SESSION = 6     #: session id of another (older) session
    SEQUENCE = 7    #: duplicate or out-of-order sequence number


#: Payload length in bytes by kind.
PAYLOAD_BYTES: Dict[Kind, int] = {
    Kind.RESET: 0,
    Kind.INFO: INFO_PAYLOAD.size,
    Kind.MEASUREMENT: 8 * N_MEASUREMENT,
    Kind.COMMAND: 8 * N_COMMAND,
    Kind.STOP: 0,
}


def packet_bytes(kind: Kind) -> int:
    """Return the total datagram length of ``kind`` (header + payload + trailer)."""
    return HEADER.size + PAYLOAD_BYTES[kind] + TRAILER.size


@dataclass(frozen=True)
class Packet:
    """A decoded datagram.

    Parameters
    ----------
    kind : Kind
        Message kind.
    session : int
        Session id (u32).
    sequence : int
        Sequence number (u32) of the sender.
    sample : int
        Sample index k.
    flags : Flag
        Header flags.
    values : numpy.ndarray
        MEASUREMENT: the channels (float64, contract order); COMMAND: the two voltages;
        otherwise empty.
    dt_s : float
        INFO only: sample period of the target.
    n_steps : int
        INFO only: profile length in samples, -1 if endless.
    n_channels : int
        INFO only: measurement channel count of the target (must equal N_MEASUREMENT).
    """

    kind: Kind
    session: int
    sequence: int
    sample: int
    flags: Flag = Flag.NONE
    values: np.ndarray = field(default_factory=lambda: np.zeros(0))
    dt_s: float = 0.0
    n_steps: int = -1
    n_channels: int = 0


class ProtocolError(ValueError):
    """A datagram that cannot be encoded or decoded, with the reason."""

    def __init__(self, reason: Reject, message: str) -> None:
        super().__init__(f'{reason.name.lower()}: {message}')
        self.reason = reason


def _finish(head: bytes, payload: bytes) -> bytes:
    body = head + payload
    return body + TRAILER.pack(zlib.crc32(body) & 0xFFFFFFFF)


def _head(kind: Kind, session: int, sequence: int, sample: int, flags: int) -> bytes:
    return HEADER.pack(MAGIC, PROTOCOL_VERSION, int(kind), int(flags) & 0xFFFF,
                       int(session) % SEQ_MODULO, int(sequence) % SEQ_MODULO, int(sample))


def pack_reset(session: int, sequence: int) -> bytes:
    """Encode a RESET request (host -> target) that opens ``session``."""
    return _finish(_head(Kind.RESET, session, sequence, 0, 0), b'')


def pack_stop(session: int, sequence: int, sample: int) -> bytes:
    """Encode a STOP request (host -> target)."""
    return _finish(_head(Kind.STOP, session, sequence, sample, 0), b'')


def pack_info(session: int, sequence: int, dt_s: float, n_steps: Optional[int],
              n_channels: int = N_MEASUREMENT) -> bytes:
    """Encode an INFO answer (target -> host); ``n_steps`` None means endless."""
    payload = INFO_PAYLOAD.pack(float(dt_s), -1 if n_steps is None else int(n_steps),
                                int(n_channels), 0)
    return _finish(_head(Kind.INFO, session, sequence, 0, 0), payload)


def pack_measurement(session: int, sequence: int, sample: int, y: np.ndarray,
                     flags: int = 0) -> bytes:
    """Encode the measurement ``y`` of sample ``sample`` (target -> host).

    Raises
    ------
    ProtocolError
        If ``y`` does not hold exactly :data:`N_MEASUREMENT` values.
    """
    y = np.ascontiguousarray(y, dtype='<f8')
    if y.shape != (N_MEASUREMENT,):
        raise ProtocolError(Reject.LENGTH, f'measurement needs {N_MEASUREMENT} values, '
                            f'got shape {y.shape}')
    return _finish(_head(Kind.MEASUREMENT, session, sequence, sample, flags), y.tobytes())


def pack_command(session: int, sequence: int, sample: int, u_v: np.ndarray,
                 flags: int = 0) -> bytes:
    """Encode the command ``u_v`` (two voltages) answering measurement ``sample``.

    Raises
    ------
    ProtocolError
        If ``u_v`` does not hold exactly two values.
    """
    u = np.ascontiguousarray(u_v, dtype='<f8')
    if u.shape != (N_COMMAND,):
        raise ProtocolError(Reject.LENGTH, f'command needs {N_COMMAND} voltages, '
                            f'got shape {u.shape}')
    return _finish(_head(Kind.COMMAND, session, sequence, sample, flags), u.tobytes())


def unpack(data: bytes) -> Packet:
    """Decode one datagram, checking length, magic, version, kind and checksum.

    Session and sequence are not judged here (they need the receiver's state, see
    :class:`PacketValidator`).

    Raises
    ------
    ProtocolError
        With the :class:`Reject` reason of the first check that failed.
    """
    n = len(data)
    if n < HEADER.size + TRAILER.size:
        raise ProtocolError(Reject.LENGTH, f'{n} bytes, shorter than header + trailer '
                            f'({HEADER.size + TRAILER.size})')
    magic, version, kind_b, flags, session, sequence, sample = HEADER.unpack_from(data, 0)
    if magic != MAGIC:
        raise ProtocolError(Reject.MAGIC, f'magic {magic!r}, expected {MAGIC!r}')
    if version != PROTOCOL_VERSION:
        raise ProtocolError(Reject.VERSION, f'version {version}, this end speaks '
                            f'{PROTOCOL_VERSION}')
    try:
        kind = Kind(kind_b)
    except ValueError:
        raise ProtocolError(Reject.KIND, f'unknown kind {kind_b}') from None
    if n != packet_bytes(kind):
        raise ProtocolError(Reject.LENGTH, f'{kind.name} of {n} bytes, expected '
                            f'{packet_bytes(kind)}')
    (crc,) = TRAILER.unpack_from(data, n - TRAILER.size)
    if crc != zlib.crc32(memoryview(data)[:n - TRAILER.size]) & 0xFFFFFFFF:
        raise ProtocolError(Reject.CHECKSUM, f'CRC-32 mismatch in {kind.name} '
                            f'seq {sequence}')
    payload = memoryview(data)[HEADER.size:n - TRAILER.size]
    flags = Flag(flags)  # unknown bits are kept (IntFlag), and ignored by the receiver
    if kind in (Kind.MEASUREMENT, Kind.COMMAND):
        values = np.frombuffer(payload, dtype='<f8').astype(np.float64)
        return Packet(kind, session, sequence, sample, flags, values)
    if kind == Kind.INFO:
        dt_s, n_steps, n_channels, _ = INFO_PAYLOAD.unpack(payload)
        return Packet(kind, session, sequence, sample, flags, dt_s=dt_s, n_steps=n_steps,
                      n_channels=n_channels)
    return Packet(kind, session, sequence, sample, flags)


def seq_newer(seq: int, last: int) -> int:
    """Return how far ``seq`` is ahead of ``last`` in serial-number arithmetic (RFC 1982).

    Positive: newer (1 is the next one, more means datagrams were lost); zero or negative:
    a duplicate or out-of-order datagram.
    """
    d = (int(seq) - int(last)) % SEQ_MODULO
    return d if d < SEQ_MODULO // 2 else d - SEQ_MODULO


class PacketValidator:
    """Judge received datagrams and count what was rejected and why.

    Parameters
    ----------
    accept : iterable of Kind
        The kinds this receiver takes; any other is rejected with ``Reject.KIND``.

    Notes
    -----
    The session is set by :meth:`start_session` (the host when it sends RESET, the target when
    it accepts one). Inside a session, each datagram's sequence must be newer than the last
    accepted one; a gap is accepted and counted in ``lost`` (UDP may drop datagrams), a
    duplicate or older sequence is rejected with ``Reject.SEQUENCE``.
    """

    def __init__(self, accept: Iterable[Kind]) -> None:
        self.accept = frozenset(Kind(k) for k in accept)
        self.session: Optional[int] = None
        self._last_seq: Optional[int] = None
        self.counts: Dict[str, int] = {r.name.lower(): 0 for r in Reject if r != Reject.OK}
        self.accepted = 0
        self.lost = 0
        self.last_error = ''

    def start_session(self, session: int, last_sequence: Optional[int] = None) -> None:
        """Accept only ``session`` from now on.

        Parameters
        ----------
        session : int
            The session id.
        last_sequence : int, optional
            Sequence number of the datagram that opened the session (the RESET), if this end
            received it; None accepts any first sequence.
        """
        self.session = int(session) % SEQ_MODULO
        self._last_seq = None if last_sequence is None else int(last_sequence) % SEQ_MODULO

    @property
    def rejected(self) -> int:
        """Return the total number of rejected datagrams."""
        return sum(self.counts.values())

    def _reject(self, reason: Reject, message: str) -> Tuple[Reject, None]:
        self.counts[reason.name.lower()] += 1
        self.last_error = f'{reason.name.lower()}: {message}'
        return reason, None

    def check(self, data: bytes, *,
              any_session: bool = False) -> Tuple[Reject, Optional[Packet]]:
        """Validate one datagram.

        Parameters
        ----------
        data : bytes
            The received datagram.
        any_session : bool
            Skip the session and sequence checks (for a RESET, which opens a session).

        Returns
        -------
        reason : Reject
            ``Reject.OK`` if accepted.
        packet : Packet or None
            The decoded packet if accepted.
        """
        try:
            pkt = unpack(data)
        except ProtocolError as exc:
            return self._reject(exc.reason, str(exc).split(': ', 1)[-1])
        if pkt.kind not in self.accept:
            return self._reject(Reject.KIND, f'{pkt.kind.name} not taken here')
        if not any_session:
            if self.session is None or pkt.session != self.session:
                current = 'none' if self.session is None else f'{self.session:#010x}'
                return self._reject(Reject.SESSION, f'session {pkt.session:#010x}, current '
                                    f'{current}')
            if self._last_seq is not None:
                ahead = seq_newer(pkt.sequence, self._last_seq)
                if ahead <= 0:
                    return self._reject(Reject.SEQUENCE, f'seq {pkt.sequence} after '
                                        f'{self._last_seq} (duplicate or out of order)')
                self.lost += ahead - 1
            self._last_seq = pkt.sequence
        self.accepted += 1
        return Reject.OK, pkt

    def diagnostics(self, prefix: str = '') -> Dict[str, int]:
        """Return the counters as a flat dict (``accepted``, ``lost``, ``rejected_<reason>``)."""
        out = {f'{prefix}accepted': self.accepted, f'{prefix}lost': self.lost,
               f'{prefix}rejected': self.rejected}
        out.update({f'{prefix}rejected_{k}': v for k, v in self.counts.items()})
        return out


class Sequencer:
    """The sending side's sequence counter (u32, wraps)."""

    def __init__(self, start: int = 0) -> None:
        self._next = int(start) % SEQ_MODULO

    def next(self) -> int:
        """Return the next sequence number and advance."""
        s = self._next
        self._next = (self._next + 1) % SEQ_MODULO
        return s
