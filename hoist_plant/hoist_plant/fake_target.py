"""A fake real-time target: a small rig model behind UDP, for tests of the real-rig driver.

It plays the part an xPC or Speedgoat target plays on the real rig: it owns the DAQ (here a
:class:`hoist_plant.backend.SimBackend` over :class:`hoist_plant.rig.RigModel`), answers a
``RESET`` with ``INFO`` and the measurement of sample 0, takes ``COMMAND`` datagrams and serves
``MEASUREMENT`` datagrams in the layout of :mod:`hoist_plant.udp_protocol`.

Modes:

- ``lockstep``: the model steps when the command for the current sample k arrives, and the
  target answers with y[k+1]. A repeated command for sample k-1 (a host retransmission) is
  answered with the cached y[k] without stepping.
- ``realtime``: the model steps on the target's own 1 kHz clock with the newest command, as a
  real-time target does; a target-side watchdog holds 0 V when no command came for
  ``target_timeout_s``.

Malformed datagrams (length, magic, version, kind, checksum, session, sequence) are rejected,
counted and logged. Non-finite voltages are replaced by 0 V and voltages are clamped to
+-10 V on the target too (a second line of defence; the rig node does both first).

For tests, ``--inject-every N`` sends, before every N-th measurement, one malformed datagram,
cycling through the faults of :data:`INJECTED_FAULTS`, so that the host's rejection counters
can be checked exactly.

Console script ``fake_rig_target``; exits cleanly on SIGINT and SIGTERM.
"""

from __future__ import annotations

import argparse
import logging
import math
import select
import signal
import socket
import sys
import threading
import time
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

from hoist_plant import udp_protocol as up

LOG = logging.getLogger('fake_rig_target')

#: Malformed datagrams the target can inject, in cycling order, and the host's Reject reason.
INJECTED_FAULTS: Tuple[Tuple[str, up.Reject], ...] = (
    ('checksum', up.Reject.CHECKSUM),
    ('length', up.Reject.LENGTH),
    ('version', up.Reject.VERSION),
    ('sequence', up.Reject.SEQUENCE),
    ('session', up.Reject.SESSION),
    ('magic', up.Reject.MAGIC),
)

#: Largest valve voltage the target applies, V.
VOLTAGE_MAX_V = 10.0


class TargetError(ValueError):
    """An invalid fake-target setting; the message names it."""


def corrupt(fault: str, good: bytes, previous: Optional[bytes]) -> bytes:
    """Return a malformed variant of the datagram ``good``.

    Parameters
    ----------
    fault : str
        One of the names of :data:`INJECTED_FAULTS`.
    good : bytes
        A valid datagram about to be sent.
    previous : bytes or None
        The datagram sent before it (for a duplicate sequence); ``good`` is reused if None.
    """
    b = bytearray(good)
    if fault == 'checksum':
        b[up.HEADER.size] ^= 0x01            # one flipped payload bit, CRC left as it was
        return bytes(b)
    if fault == 'length':
        return bytes(b[:-9])                 # one value short
    if fault == 'version':
        b[4] = up.PROTOCOL_VERSION + 1
        return _recrc(b)
    if fault == 'magic':
        b[0:4] = b'XRIG'
        return _recrc(b)
    if fault == 'session':
        b[8] ^= 0xFF
        return _recrc(b)
    if fault == 'sequence':
        return previous if previous is not None else good
    raise TargetError(f'inject fault {fault!r} unknown; use one of '
                      f'{", ".join(f for f, _ in INJECTED_FAULTS)}')


def _recrc(b: bytearray) -> bytes:
    import zlib

    body = bytes(b[:-up.TRAILER.size])
    return body + up.TRAILER.pack(zlib.crc32(body) & 0xFFFFFFFF)


class FakeTarget:
    """A rig backend served over UDP, as a real-time target serves the DAQ.

    Parameters
    ----------
    backend_factory : callable
        Returns a fresh :class:`hoist_plant.backend.RigBackend` (not yet opened); called on
        every RESET.
    bind_host : str
        Address to bind; loopback by default.
    port : int
        UDP port to bind; 0 picks a free one (see :attr:`address`).
    mode : str
        ``'lockstep'`` or ``'realtime'``.
    inject_every : int
        0: no fault injection; N > 0: a malformed datagram before every N-th measurement.
    target_timeout_s : float
        Realtime mode: target-side watchdog, s (0 disables it).
    """

    def __init__(self, backend_factory: Callable[[], Any], bind_host: str = '127.0.0.1',
                 port: int = 0, mode: str = 'lockstep', inject_every: int = 0,
                 target_timeout_s: float = 0.1) -> None:
        if mode not in ('lockstep', 'realtime'):
            raise TargetError(f'mode {mode!r}: must be lockstep or realtime')
        if not 0 <= int(port) <= 65535:
            raise TargetError(f'port {port}: must be 0..65535')
        if int(inject_every) < 0:
            raise TargetError(f'inject_every {inject_every}: must be >= 0')
        if not (target_timeout_s >= 0 and math.isfinite(target_timeout_s)):
            raise TargetError(f'target_timeout_s {target_timeout_s}: must be finite and >= 0')
        self.mode = mode
        self.inject_every = int(inject_every)
        self.target_timeout_s = float(target_timeout_s)
        self._factory = backend_factory
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((bind_host, int(port)))
        self.sock.setblocking(False)
        self.address: Tuple[str, int] = self.sock.getsockname()
        self.validator = up.PacketValidator([up.Kind.RESET, up.Kind.COMMAND, up.Kind.STOP])
        self._seq = up.Sequencer()
        self._peer: Optional[Tuple[str, int]] = None
        self._backend: Any = None
        self._k = 0
        self._n_steps: Optional[int] = None
        self._y: Optional[np.ndarray] = None
        self._u = np.zeros(2)
        self._u_sample = -1
        self._u_wall = 0.0
        self._safe = False             # realtime: the target's watchdog holds 0 V
        self._last_sent: Optional[bytes] = None
        self._n_measurements = 0
        self._fault_i = 0
        self.counts: Dict[str, int] = {'resets': 0, 'commands': 0, 'steps': 0, 'resent': 0,
                                       'unexpected_sample': 0, 'foreign_peer': 0,
                                       'nonfinite_command': 0, 'clamped_command': 0,
                                       'injected': 0, 'target_safe_ticks': 0}
        self._n_logged = 0
        #: Per step: sample k stepped, wall time, applied voltages, stamp of the command, its
        #: age, s; filled only if :meth:`start_record` was called (``--record``).
        self.record: Optional[List[Tuple[float, ...]]] = None
        #: Per command received: wall time, stamp, flags; with :attr:`record`.
        self.record_rx: Optional[List[Tuple[float, ...]]] = None

    def start_record(self) -> None:
        """Keep a per-step and per-command record (see :meth:`save_record`)."""
        self.record, self.record_rx = [], []

    def save_record(self, path: str) -> None:
        """Write the record to ``path`` (``.npz``: arrays ``steps`` and ``commands``).

        ``steps`` columns: sample k stepped (y[k+1] answered), wall time (``time.monotonic``),
        u1, u2 (V, as applied), stamp of the applied command (-1: none yet), its age (s).
        ``commands`` columns: wall time received, stamp, flags.
        """
        steps = np.array(self.record or [], dtype=np.float64).reshape(-1, 6)
        cmds = np.array(self.record_rx or [], dtype=np.float64).reshape(-1, 3)
        np.savez(path, steps=steps, commands=cmds)

    # ---- sending
    def _send(self, data: bytes) -> None:
        if self._peer is None:
            return
        try:
            self.sock.sendto(data, self._peer)
        except OSError as exc:       # the host went away: keep serving, it may come back
            LOG.warning('send to %s:%d failed: %s', *self._peer, exc)

    def _send_measurement(self, flags: int = 0) -> None:
        assert self._y is not None
        if self._n_steps is not None and self._k >= self._n_steps:
            flags |= up.Flag.PROFILE_DONE
        data = up.pack_measurement(self.validator.session or 0, self._seq.next(), self._k,
                                   self._y, flags)
        self._n_measurements += 1
        if self.inject_every and self._n_measurements % self.inject_every == 0:
            fault = INJECTED_FAULTS[self._fault_i % len(INJECTED_FAULTS)][0]
            self._fault_i += 1
            self.counts['injected'] += 1
            self._send(corrupt(fault, data, self._last_sent))
        self._send(data)
        self._last_sent = data

    # ---- receiving
    def _log_reject(self, reason: up.Reject) -> None:
        self._n_logged += 1
        if self._n_logged <= 10 or self._n_logged % 100 == 0:
            LOG.warning('rejected datagram #%d (%s)', self.validator.rejected,
                        self.validator.last_error)

    def _on_datagram(self, data: bytes, addr: Tuple[str, int]) -> None:
        is_reset = len(data) >= up.HEADER.size and data[5] == up.Kind.RESET
        reason, pkt = self.validator.check(data, any_session=is_reset)
        if pkt is None:
            self._log_reject(reason)
            return
        if pkt.kind == up.Kind.RESET:
            self._reset(pkt, addr)
            return
        if addr != self._peer:
            self.counts['foreign_peer'] += 1
            return
        if pkt.kind == up.Kind.STOP:
            LOG.info('STOP from %s:%d at sample %d', addr[0], addr[1], self._k)
            self._close_backend()
            return
        self._on_command(pkt)

    def _reset(self, pkt: up.Packet, addr: Tuple[str, int]) -> None:
        self.counts['resets'] += 1
        self._close_backend()
        self._peer = addr
        self.validator.start_session(pkt.session, pkt.sequence)
        self._backend = self._factory()
        self._y = np.asarray(self._backend.open(), dtype=np.float64)
        self._k = 0
        n = self._backend.n_steps
        self._n_steps = None if n is None else int(n)
        self._u = np.zeros(2)
        self._u_sample = -1
        self._u_wall = time.monotonic()
        self._safe = False
        self._last_sent = None
        self._send(up.pack_info(pkt.session, self._seq.next(), self._backend.dt_s,
                                self._n_steps))
        self._send_measurement()
        self._next_tick = time.monotonic() + self._backend.dt_s
        LOG.info('RESET session %#010x from %s:%d (dt %.6f s, %s steps, %s)', pkt.session,
                 addr[0], addr[1], self._backend.dt_s, self._n_steps, self.mode)

    def _on_command(self, pkt: up.Packet) -> None:
        self.counts['commands'] += 1
        if self.record_rx is not None:
            self.record_rx.append((time.monotonic(), pkt.sample, pkt.flags))
        u = np.array(pkt.values, dtype=np.float64)
        if not np.all(np.isfinite(u)):
            self.counts['nonfinite_command'] += 1
            u = np.zeros(2)
        elif np.any(np.abs(u) > VOLTAGE_MAX_V):
            self.counts['clamped_command'] += 1
            u = np.clip(u, -VOLTAGE_MAX_V, VOLTAGE_MAX_V)
        if self._backend is None:
            self.counts['unexpected_sample'] += 1
            return
        if self.mode == 'realtime':
            if pkt.sample >= self._u_sample:
                self._u, self._u_sample, self._u_wall = u, pkt.sample, time.monotonic()
            return
        if pkt.sample == self._k and not self._done():
            self._u, self._u_sample, self._u_wall = u, pkt.sample, time.monotonic()
            self._step()
        elif pkt.sample == self._k - 1 or (pkt.sample == self._k and self._done()):
            self.counts['resent'] += 1          # the host did not get y[k]: send it again
            self._send_measurement()
        else:
            self.counts['unexpected_sample'] += 1

    def _done(self) -> bool:
        return self._n_steps is not None and self._k >= self._n_steps

    def _step(self, flags: int = 0) -> None:
        if self.record is not None:
            now = time.monotonic()
            self.record.append((self._k, now, self._u[0], self._u[1], self._u_sample,
                                now - self._u_wall))
        self._y = np.asarray(self._backend.step(self._u), dtype=np.float64)
        self._k += 1
        self.counts['steps'] += 1
        self._send_measurement(flags)

    def _tick(self) -> None:
        """Realtime mode: one step of the target's own clock with the newest command.

        The watchdog's transitions are logged with the wall time (``time.monotonic``, the
        machine's clock: a test compares it with the moment it killed the host) and the age of
        the last command: ``watchdog: valves at 0 V ...`` and ``watchdog: commands again ...``.
        """
        flags = 0
        now = time.monotonic()
        if self.target_timeout_s > 0 and now - self._u_wall > self.target_timeout_s:
            self._u = np.zeros(2)
            flags = up.Flag.TARGET_SAFE
            self.counts['target_safe_ticks'] += 1
            if not self._safe:
                self._safe = True
                LOG.warning('watchdog: valves at 0 V at sample %d, t=%.6f s: no command for '
                            '%.1f ms (timeout %.1f ms; last command stamped %d)', self._k, now,
                            (now - self._u_wall) * 1e3, self.target_timeout_s * 1e3,
                            self._u_sample)
        elif self._safe:
            self._safe = False
            LOG.warning('watchdog: commands again at sample %d, t=%.6f s', self._k, now)
        if not self._done():
            self._step(flags)

    def _close_backend(self) -> None:
        if self._backend is not None:
            try:
                self._backend.close()
            finally:
                self._backend = None

    # ---- loop
    def serve(self, stop: threading.Event, poll_s: float = 0.05) -> None:
        """Serve until ``stop`` is set.

        Parameters
        ----------
        stop : threading.Event
            Set it (from a signal handler or another thread) to end the loop.
        poll_s : float
            Longest wait between checks of ``stop``, s.
        """
        while not stop.is_set():
            wait = poll_s
            realtime = self.mode == 'realtime' and self._backend is not None
            if realtime:
                wait = max(0.0, min(poll_s, self._next_tick - time.monotonic()))
            ready, _, _ = select.select([self.sock], [], [], wait)
            if ready:
                for _ in range(64):          # drain what is queued, then look at the clock
                    try:
                        data, addr = self.sock.recvfrom(2048)
                    except (BlockingIOError, InterruptedError):
                        break
                    except ConnectionError:
                        continue
                    self._on_datagram(data, addr)
            if self.mode == 'realtime' and self._backend is not None:
                now = time.monotonic()
                if now >= self._next_tick:
                    self._tick()
                    self._next_tick += self._backend.dt_s
                    if now - self._next_tick > 0.1:  # fell far behind: do not burst
                        self._next_tick = now + self._backend.dt_s

    def close(self) -> None:
        """Close the model and the socket."""
        self._close_backend()
        self.sock.close()

    def diagnostics(self) -> Dict[str, int]:
        """Return the target's counters and the validator's."""
        out = dict(self.counts)
        out.update(self.validator.diagnostics('rx_'))
        out['sample'] = self._k
        return out


def _parse_overrides(text: str, items: Sequence[str]) -> Dict[str, Any]:
    import yaml

    out: Dict[str, Any] = {}
    if text.strip():
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise TargetError(f'--overrides is not valid YAML: {exc}') from None
        if not isinstance(data, dict):
            raise TargetError(f'--overrides must be a mapping of dotted scenario keys, '
                              f'got {text!r}')
        out.update(data)
    for item in items:
        key, sep, value = item.partition('=')
        if not sep or not key:
            raise TargetError(f'--set {item!r}: expected KEY=VALUE')
        out[key] = yaml.safe_load(value)
    return out


def warm_up(backend_factory: Callable[[], Any]) -> None:
    """Open and step a throw-away backend once, so the first real step is not slow.

    The rig model's compiled kernels load on first use; a real-time target is warm before the
    host connects, and so is the fake one.
    """
    b = backend_factory()
    try:
        b.open()
        b.step(np.zeros(2))
    finally:
        b.close()


def build_parser() -> argparse.ArgumentParser:
    """Return the command-line parser of ``fake_rig_target``."""
    p = argparse.ArgumentParser(
        prog='fake_rig_target',
        description='A fake real-time target: the rig model behind the UDP protocol of '
                    'docs/udp-protocol.md, for tests of the rig_driver.')
    p.add_argument('--port', type=int, default=0,
                   help='UDP port to bind (0: a free port, printed and written to --port-file)')
    p.add_argument('--bind', default='127.0.0.1', help='address to bind (default loopback)')
    p.add_argument('--scenario', default=None, help='scenario YAML (default: the paper rig)')
    p.add_argument('--overrides', default='',
                   help="YAML mapping of dotted scenario keys, as rig_sim's 'overrides' "
                        "parameter, e.g. '{profile.hoist_height_m: 0.3}'")
    p.add_argument('--set', action='append', default=[], metavar='KEY=VALUE',
                   help='scenario override (repeatable), as load_scenario(overrides=...)')
    p.add_argument('--seed', type=int, default=None, help='random seed (default: scenario)')
    p.add_argument('--mode', choices=('lockstep', 'realtime'), default='lockstep',
                   help='lockstep: step on each command; realtime: own 1 kHz clock')
    p.add_argument('--target-timeout-s', type=float, default=0.1,
                   help='realtime: target-side watchdog to 0 V, s (0 disables)')
    p.add_argument('--inject-every', type=int, default=0,
                   help='tests: a malformed datagram before every N-th measurement')
    p.add_argument('--record', default=None, metavar='PATH',
                   help='write a per-step record (what was applied, when) to PATH (.npz)')
    p.add_argument('--port-file', default=None,
                   help='write the bound port to this file once listening')
    p.add_argument('--log-level', default='INFO', help='logging level')
    return p


def main(argv: Optional[List[str]] = None) -> int:
    """Run the fake target until SIGINT or SIGTERM."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), stream=sys.stderr,
                        format='[fake_rig_target] %(levelname)s %(message)s')
    try:
        overrides = _parse_overrides(args.overrides, args.set)
        from hoist_plant.backend import SimBackend
        from hoist_msgs_py.scenario import load_scenario

        scenario = load_scenario(args.scenario, overrides or None)

        def factory() -> SimBackend:
            return SimBackend(scenario, seed=args.seed)

        warm_up(factory)
        target = FakeTarget(factory, args.bind, args.port, args.mode, args.inject_every,
                            args.target_timeout_s)
        if args.record:
            target.start_record()
    except (TargetError, OSError, ValueError) as exc:   # ScenarioError is a ValueError
        print(f'fake_rig_target: error: {exc}', file=sys.stderr)
        return 2
    stop = threading.Event()

    def _on_signal(signum: int, _frame: Any) -> None:
        stop.set()

    signal.signal(signal.SIGINT, _on_signal)
    signal.signal(signal.SIGTERM, _on_signal)
    host, port = target.address
    if args.port_file:
        with open(args.port_file + '.tmp', 'w') as f:
            f.write(f'{port}\n')
        import os

        os.replace(args.port_file + '.tmp', args.port_file)
    print(f'fake_rig_target: listening on {host}:{port} ({args.mode})', flush=True)
    try:
        target.serve(stop)
    finally:
        diag = target.diagnostics()
        target.close()
        if args.record:
            target.save_record(args.record)
        LOG.info('stopped: %s', ', '.join(f'{k}={v}' for k, v in diag.items() if v))
    return 0


if __name__ == '__main__':
    sys.exit(main())
