"""A UDP relay between ``rig_driver`` and its target that times every datagram from outside.

The driver is pointed at the tap's port instead of the target's; the tap forwards each
datagram to the other end and records its arrival: the kernel's receive stamp
(``SO_TIMESTAMPNS``, taken when the datagram reached the tap's socket, whatever the tap's own
scheduling), put on ``CLOCK_MONOTONIC`` (``time.monotonic``, the clock of the test's other
figures and of the host probe). It reads the header itself (docs/udp-protocol.md), with no
code of the driver's. On request it injects, before every ``inject_every``-th measurement
towards the host, one malformed datagram (cycling through the host's reject reasons) and
counts what it injected, so a test compares the driver's rejection counters with what was
sent, not with what the driver says it received.
"""

from __future__ import annotations

import select
import socket
import struct
import threading
import time
from collections import Counter
from dataclasses import dataclass
from typing import List, Optional, Tuple

#: The datagram header (docs/udp-protocol.md): magic, version, kind, flags, session, sequence,
#: sample.
HEADER = struct.Struct('<4sBBHIIq')
KIND_COMMAND, KIND_MEASUREMENT = 4, 3
FLAG_TARGET_SAFE = 2
#: Linux's SO_TIMESTAMPNS (also the control message type); the socket module lacks it.
SO_TIMESTAMPNS = getattr(socket, 'SO_TIMESTAMPNS', 35)
_TIMESPEC = struct.Struct('@ll')


@dataclass(frozen=True)
class Datagram:
    """One datagram through the tap: arrival (s, monotonic), direction, header fields."""

    t: float
    to_target: bool
    kind: int
    flags: int
    sample: int
    size: int


class UdpTap:
    """Relay host <-> target on loopback; see the module docstring.

    Parameters
    ----------
    target_port : int
        The target's UDP port on 127.0.0.1.
    inject_every : int
        0: relay only; N > 0: a malformed datagram before every N-th measurement to the host.
    inject_before_sample : int or None
        Inject only before measurements of samples below this (the counts then stand still).
    """

    def __init__(self, target_port: int, inject_every: int = 0,
                 inject_before_sample: Optional[int] = None) -> None:
        self.host_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.host_side.bind(('127.0.0.1', 0))
        self.target_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.target_side.bind(('127.0.0.1', 0))
        self.target_side.connect(('127.0.0.1', int(target_port)))
        for s in (self.host_side, self.target_side):
            s.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            s.setblocking(False)
        self.port = self.host_side.getsockname()[1]
        self.inject_every = int(inject_every)
        self.inject_before_sample = inject_before_sample
        #: Every datagram relayed, in arrival order (the tap's thread appends).
        self.log: List[Datagram] = []
        #: reason -> malformed datagrams injected towards the host.
        self.injected: Counter = Counter()
        self._host: Optional[Tuple[str, int]] = None
        self._n_meas = 0
        self._fault_i = 0
        self._previous: Optional[bytes] = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name='udp_tap', daemon=True)
        self._thread.start()

    # ---- relay
    def _recv(self, sock: socket.socket) -> Optional[Tuple[bytes, Tuple[str, int], float]]:
        try:
            data, anc, _, addr = sock.recvmsg(2048, socket.CMSG_SPACE(_TIMESPEC.size))
        except (BlockingIOError, InterruptedError, ConnectionError):
            return None
        offset = time.time() - time.monotonic()          # realtime -> monotonic, now
        t = time.monotonic()
        for level, kind, raw in anc:
            if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
                sec, nsec = _TIMESPEC.unpack(raw[:_TIMESPEC.size])
                t = sec + nsec * 1e-9 - offset
        return data, addr, t

    def _note(self, data: bytes, t: float, to_target: bool) -> None:
        if len(data) >= HEADER.size:
            _, _, kind, flags, _, _, sample = HEADER.unpack_from(data)
            self.log.append(Datagram(t, to_target, kind, flags, sample, len(data)))

    def _to_host(self, data: bytes) -> None:
        if self._host is None:
            return
        try:
            self.host_side.sendto(data, self._host)
        except OSError:                                  # the host is gone: keep recording
            pass

    def _inject(self, data: bytes) -> None:
        from hoist_plant.fake_target import INJECTED_FAULTS, corrupt

        _, _, kind, _, _, _, sample = HEADER.unpack_from(data)
        if kind != KIND_MEASUREMENT:
            return
        self._n_meas += 1
        if self.inject_before_sample is not None and sample >= self.inject_before_sample:
            return
        if self._n_meas % self.inject_every == 0:
            fault, reason = INJECTED_FAULTS[self._fault_i % len(INJECTED_FAULTS)]
            self._fault_i += 1
            self._to_host(corrupt(fault, data, self._previous))
            self.injected[reason.name.lower()] += 1
        self._previous = data

    def _run(self) -> None:
        socks = [self.host_side, self.target_side]
        while not self._stop.is_set():
            ready, _, _ = select.select(socks, [], [], 0.05)
            for sock in ready:
                while True:
                    got = self._recv(sock)
                    if got is None:
                        break
                    data, addr, t = got
                    if sock is self.host_side:
                        self._host = addr
                        self._note(data, t, True)
                        try:
                            self.target_side.send(data)
                        except OSError:
                            pass
                    else:
                        self._note(data, t, False)
                        if self.inject_every and len(data) >= HEADER.size:
                            self._inject(data)
                        self._to_host(data)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.host_side.close()
        self.target_side.close()

    # ---- figures
    def commands(self) -> List[Datagram]:
        """Return the COMMAND datagrams the host sent, in order."""
        return [d for d in list(self.log) if d.to_target and d.kind == KIND_COMMAND]

    def measurements(self) -> List[Datagram]:
        """Return the MEASUREMENT datagrams the target sent, in order."""
        return [d for d in list(self.log) if not d.to_target and d.kind == KIND_MEASUREMENT]

    def first_target_safe_after(self, t: float) -> Optional[Datagram]:
        """Return the target's first measurement flagged TARGET_SAFE that arrived after ``t``."""
        return next((d for d in self.measurements()
                     if d.t > t and d.flags & FLAG_TARGET_SAFE), None)
