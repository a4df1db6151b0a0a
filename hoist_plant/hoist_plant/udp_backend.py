"""A :class:`~hoist_plant.backend.RigBackend` that talks to a real-time target over UDP.

The target (an xPC or Speedgoat box serving the rig's DAQ, or ``fake_rig_target`` in tests)
speaks the protocol of :mod:`hoist_plant.udp_protocol` (``docs/udp-protocol.md``):

- :meth:`UdpBackend.open` starts a session: it sends ``RESET`` (with a fresh session id),
  and waits for ``INFO`` (sample period, profile length, channel count, all checked) and the
  measurement of sample 0, which it returns. ``RESET`` is repeated every ``resend_after_s``
  until ``open_timeout_s`` has passed.
- :meth:`UdpBackend.step` sends the ``COMMAND`` for the current sample k and waits for the
  measurement of a later sample (k + 1 from a lock-step target; a real-time target may have
  moved on: the newest measurement queued is taken, and the skipped samples are counted).
  The command is resent every ``resend_after_s``; after ``timeout_s`` without an answer it raises
  :class:`~hoist_plant.backend.RigBackendError`, and the rig node goes to its safe state.
- Malformed or stale datagrams are dropped and counted by reason; :meth:`diagnostics` returns
  the counters for the rig node's ``/diagnostics``.

Pure Python (sockets, no rclpy). The socket is bound to ``local_host`` (loopback unless
configured otherwise) and *connected* to the target, so the kernel drops datagrams from any
other address.
"""

from __future__ import annotations

import math
import secrets
import socket
import time
from dataclasses import dataclass
from typing import Dict, Optional, Union

import numpy as np

from hoist_plant import udp_protocol as up
from hoist_plant.backend import RigBackend, RigBackendError
from hoist_msgs_py.contract import SAMPLE_PERIOD_S


class UdpBackendConfigError(ValueError):
    """An invalid UDP backend parameter; the message names it and the rule broken."""


@dataclass(frozen=True)
class UdpBackendConfig:
    """Parameters of :class:`UdpBackend`.

    Parameters
    ----------
    target_host : str
        Address of the real-time target.
    target_port : int
        UDP port of the target (1..65535).
    local_host : str
        Address to bind locally (loopback by default).
    local_port : int
        Local UDP port (0: any free port).
    timeout_s : float
        Longest wait for the answer to one command (and for a reply to RESET between
        retries), s.
    open_timeout_s : float
        Longest wait for the target to answer RESET, s.
    resend_after_s : float
        Resend an unanswered command or RESET after this long, s (0: never).
    expected_dt_s : float
        The sample period the graph runs at; the target's INFO must agree within 1e-9 s.
    """

    target_host: str = '127.0.0.1'
    target_port: int = 25000
    local_host: str = '127.0.0.1'
    local_port: int = 0
    timeout_s: float = 0.05
    open_timeout_s: float = 2.0
    resend_after_s: float = 0.01
    expected_dt_s: float = SAMPLE_PERIOD_S

    def __post_init__(self) -> None:
        for name in ('target_host', 'local_host'):
            v = getattr(self, name)
            if not isinstance(v, str) or not v:
                raise UdpBackendConfigError(f'{name} {v!r}: must be a non-empty host address')
        if not (isinstance(self.target_port, int) and 1 <= self.target_port <= 65535):
            raise UdpBackendConfigError(f'target_port {self.target_port!r}: must be an '
                                        f'integer in 1..65535')
        if not (isinstance(self.local_port, int) and 0 <= self.local_port <= 65535):
            raise UdpBackendConfigError(f'local_port {self.local_port!r}: must be an integer '
                                        f'in 0..65535 (0: any free port)')
        for name in ('timeout_s', 'open_timeout_s', 'expected_dt_s'):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise UdpBackendConfigError(f'{name} {v!r}: must be a finite number > 0')
        v = self.resend_after_s
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
            raise UdpBackendConfigError(f'resend_after_s {v!r}: must be a finite number >= 0')


class UdpBackend(RigBackend):
    """The rig's I/O through a real-time target over UDP.

    Parameters
    ----------
    config : UdpBackendConfig, optional
        All parameters; keyword arguments override its fields (``UdpBackend(target_port=P)``).
    """

    def __init__(self, config: Optional[UdpBackendConfig] = None, **kwargs: object) -> None:
        base = config if config is not None else UdpBackendConfig()
        if kwargs:
            fields = {**base.__dict__, **kwargs}
            unknown = set(kwargs) - set(base.__dict__)
            if unknown:
                raise UdpBackendConfigError(f'unknown UdpBackend parameter(s) '
                                            f'{", ".join(sorted(unknown))}')
            base = UdpBackendConfig(**fields)  # type: ignore[arg-type]
        self.config = base
        self.hardware_id = f'udp://{base.target_host}:{base.target_port}'
        self.dt_s = base.expected_dt_s
        self.n_steps = None
        self._sock: Optional[socket.socket] = None
        self._seq = up.Sequencer()
        self.validator = up.PacketValidator([up.Kind.INFO, up.Kind.MEASUREMENT])
        self._session = 0
        self._k = 0
        self._target_flags = up.Flag.NONE
        self._rtt_sum = 0.0
        self._rtt_n = 0
        self.counts: Dict[str, int] = {'tx_packets': 0, 'rx_packets': 0, 'resends': 0,
                                       'timeouts': 0, 'stale_samples': 0, 'skipped_samples': 0,
                                       'target_safe': 0}
        self.rtt_last_s = math.nan
        self.rtt_max_s = 0.0

    # ---- I/O
    def _send(self, data: bytes) -> None:
        assert self._sock is not None
        try:
            self._sock.send(data)
        except OSError as exc:
            raise RigBackendError(f'UDP send to target {self._target()} failed: {exc}') from exc
        self.counts['tx_packets'] += 1

    def _target(self) -> str:
        return f'{self.config.target_host}:{self.config.target_port}'

    def _recv(self, timeout_s: float) -> Optional[up.Packet]:
        """Return the next valid packet within ``timeout_s``, or None.

        ``timeout_s`` 0: only what is queued already, without waiting.
        """
        assert self._sock is not None
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = max(0.0, deadline - time.monotonic())
            if remaining == 0.0 and timeout_s != 0:
                return None
            self._sock.settimeout(remaining)        # 0: non-blocking
            try:
                data = self._sock.recv(2048)
            except (socket.timeout, BlockingIOError):
                return None
            except ConnectionRefusedError as exc:
                raise RigBackendError(f'target {self._target()} refused the connection '
                                      f'(nothing listening on that port?)') from exc
            except OSError as exc:
                raise RigBackendError(f'UDP receive from {self._target()} failed: '
                                      f'{exc}') from exc
            self.counts['rx_packets'] += 1
            _, pkt = self.validator.check(data)
            if pkt is not None:
                return pkt

    # ---- RigBackend
    def open(self) -> np.ndarray:
        """Start a session with the target and return y[0].

        Raises
        ------
        RigBackendError
            If the target does not answer RESET within ``open_timeout_s``, or its INFO
            disagrees with the graph (sample period, channel count). ``dt_s`` and ``n_steps``
            are the target's from then on (the rig node reads them after this call).
        """
        self.close()
        c = self.config
        try:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.bind((c.local_host, c.local_port))
            sock.connect((c.target_host, c.target_port))
        except OSError as exc:
            raise RigBackendError(f'cannot bind {c.local_host}:{c.local_port} and connect to '
                                  f'{self._target()}: {exc}') from exc
        self._sock = sock
        self._session = secrets.randbits(32) or 1
        self.validator.start_session(self._session)
        self._k = 0
        deadline = time.monotonic() + c.open_timeout_s
        retry_s = c.resend_after_s if c.resend_after_s > 0 else c.timeout_s
        retry_s = max(retry_s, c.timeout_s)
        info: Optional[up.Packet] = None
        while time.monotonic() < deadline:
            self._send(up.pack_reset(self._session, self._seq.next()))
            wait_until = min(deadline, time.monotonic() + retry_s)
            while time.monotonic() < wait_until:
                try:
                    pkt = self._recv(wait_until - time.monotonic())
                except RigBackendError:
                    time.sleep(min(retry_s, max(0.0, deadline - time.monotonic())))
                    break            # target not up yet: retry RESET until the deadline
                if pkt is None:
                    break
                if pkt.kind == up.Kind.INFO:
                    self._check_info(pkt)
                    info = pkt
                elif info is not None and pkt.sample == 0:
                    self._accept(pkt)
                    return pkt.values
        raise RigBackendError(f'target {self._target()} did not answer RESET within '
                              f'{c.open_timeout_s} s')

    def _check_info(self, pkt: up.Packet) -> None:
        if pkt.n_channels != up.N_MEASUREMENT:
            raise RigBackendError(f'target {self._target()} serves {pkt.n_channels} '
                                  f'measurement channels, the contract has {up.N_MEASUREMENT}')
        if not abs(pkt.dt_s - self.config.expected_dt_s) <= 1e-9:
            raise RigBackendError(f'target {self._target()} runs at dt_s {pkt.dt_s}, the graph '
                                  f'at expected_dt_s {self.config.expected_dt_s}')
        self.dt_s = float(pkt.dt_s)
        self.n_steps = None if pkt.n_steps < 0 else int(pkt.n_steps)

    def _accept(self, pkt: up.Packet) -> None:
        self._k = pkt.sample
        self._target_flags = pkt.flags
        if pkt.flags & up.Flag.TARGET_SAFE:
            self.counts['target_safe'] += 1

    def _newest(self, pkt: up.Packet) -> up.Packet:
        """Return the newest measurement queued behind ``pkt`` (``pkt`` if none is).

        A target on its own clock sends one measurement per sample whether the host reads it
        or not; what queued in the socket while the host was not reading (before sample 0, or
        during a late step) is older than the target's state, so only the newest one is used
        and the ones before it count as skipped samples.
        """
        while True:
            newer = self._recv(0.0)
            if newer is None:
                return pkt
            if newer.kind == up.Kind.MEASUREMENT and newer.sample > pkt.sample:
                pkt = newer
            else:
                self.counts['stale_samples'] += 1

    def step(self, u_v: Union[np.ndarray, list]) -> np.ndarray:
        """Send the command for sample k and return the measurement of the next sample.

        Raises
        ------
        RigBackendError
            If the session is not open, the send fails, or no measurement newer than k
            arrives within ``timeout_s``.
        """
        if self._sock is None:
            raise RigBackendError('UdpBackend.step before open()')
        u = np.asarray(u_v, dtype=np.float64).reshape(2)
        c = self.config
        k = self._k
        t0 = time.monotonic()
        deadline = t0 + c.timeout_s
        flags = 0
        while True:
            self._send(up.pack_command(self._session, self._seq.next(), k, u, flags))
            resend_at = (time.monotonic() + c.resend_after_s if c.resend_after_s > 0
                         else deadline)
            while True:
                pkt = self._recv(min(deadline, resend_at) - time.monotonic())
                if pkt is None:
                    break
                if pkt.kind != up.Kind.MEASUREMENT or pkt.sample <= k:
                    self.counts['stale_samples'] += 1     # an old answer (e.g. to a resend)
                    continue
                pkt = self._newest(pkt)
                rtt = time.monotonic() - t0
                self.rtt_last_s = rtt
                self.rtt_max_s = max(self.rtt_max_s, rtt)
                self._rtt_sum += rtt
                self._rtt_n += 1
                self.counts['skipped_samples'] += pkt.sample - k - 1
                self._accept(pkt)
                return pkt.values
            if time.monotonic() >= deadline:
                self.counts['timeouts'] += 1
                raise RigBackendError(f'no measurement for sample {k + 1} from target '
                                      f'{self._target()} within timeout_s {c.timeout_s}')
            self.counts['resends'] += 1
            flags = up.Flag.RESEND

    def close(self) -> None:
        """Send STOP (best effort) and close the socket; idempotent."""
        if self._sock is None:
            return
        try:
            self._sock.send(up.pack_stop(self._session, self._seq.next(), self._k))
            self.counts['tx_packets'] += 1
        except OSError:
            pass
        self._sock.close()
        self._sock = None

    # ---- diagnostics
    @property
    def sample(self) -> int:
        """Return the sample index of the last measurement received."""
        return self._k

    def diagnostics(self) -> Dict[str, Union[int, float]]:
        """Return link counters and round-trip times for ``/diagnostics``.

        Keys: ``tx_packets``, ``rx_packets``, ``resends``, ``timeouts``, ``stale_samples``,
        ``skipped_samples``, ``target_safe`` (measurements flagged by the target's interlock),
        ``rx_accepted``, ``rx_lost`` (sequence gaps), ``rx_rejected`` and
        ``rx_rejected_<reason>`` for each :class:`~hoist_plant.udp_protocol.Reject` reason,
        ``rtt_last_s``, ``rtt_mean_s``, ``rtt_max_s``. The rig node merges them into its
        ``/diagnostics`` status (:meth:`hoist_plant.backend.RigBackend.diagnostics`).
        """
        out: Dict[str, Union[int, float]] = dict(self.counts)
        out.update(self.validator.diagnostics('rx_'))
        out['rtt_last_s'] = self.rtt_last_s
        out['rtt_mean_s'] = self._rtt_sum / self._rtt_n if self._rtt_n else math.nan
        out['rtt_max_s'] = self.rtt_max_s
        return out
