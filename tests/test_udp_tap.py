"""The UDP tap: relays both ways, stamps each datagram on arrival, counts what it injects."""

import socket
import time

from udp_tap import FLAG_TARGET_SAFE, KIND_COMMAND, KIND_MEASUREMENT, UdpTap

from hoist_plant import udp_protocol as up


def _recv_all(sock, n, timeout_s=2.0):
    out, t_end = [], time.monotonic() + timeout_s
    sock.settimeout(0.05)
    while len(out) < n and time.monotonic() < t_end:
        try:
            out.append(sock.recv(2048))
        except socket.timeout:
            pass
    return out


def test_tap_relays_stamps_and_injects():
    target = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    target.bind(('127.0.0.1', 0))
    tap = UdpTap(target.getsockname()[1], inject_every=3, inject_before_sample=7)
    host = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    host.bind(('127.0.0.1', 0))
    host.connect(('127.0.0.1', tap.port))
    y = [0.0] * up.N_MEASUREMENT
    try:
        t0 = time.monotonic()
        host.send(up.pack_command(1, 0, 0, [1.0, -1.0], 0))
        data, relay = target.recvfrom(2048)
        t1 = time.monotonic()
        assert up.unpack(data).kind == up.Kind.COMMAND
        for k in range(10):
            flags = up.Flag.TARGET_SAFE if k >= 8 else 0
            target.sendto(up.pack_measurement(1, k + 1, k, y, flags), relay)
        got = _recv_all(host, 10 + 2)
    finally:
        tap.close()
        host.close()
        target.close()
    cmds = tap.commands()
    assert len(cmds) == 1 and cmds[0].kind == KIND_COMMAND and t0 <= cmds[0].t <= t1
    meas = tap.measurements()
    assert [d.sample for d in meas] == list(range(10))
    assert all(d.kind == KIND_MEASUREMENT for d in meas)
    assert all(a.t <= b.t for a, b in zip(meas, meas[1:]))
    # before the 3rd and the 6th measurement (samples 2 and 5; the 9th is sample 8, not < 7)
    assert dict(tap.injected) == {'checksum': 1, 'length': 1}
    assert len(got) == 12                      # the host got every one, and the two injected

    def reason(g):
        try:
            up.unpack(g)
        except up.ProtocolError as exc:
            return exc.reason
        return None
    assert [reason(g) for g in got] == [None, None, up.Reject.CHECKSUM, None, None, None,
                                        up.Reject.LENGTH, None, None, None, None, None]
    safe = tap.first_target_safe_after(cmds[0].t)
    assert safe is not None and safe.sample == 8 and safe.flags & FLAG_TARGET_SAFE
