"""UdpBackend against an in-process FakeTarget over loopback (no rclpy, stub rig model)."""

import pathlib
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from hoist_plant import udp_protocol as up
from hoist_plant.backend import RigBackend, RigBackendError
from hoist_plant.fake_target import INJECTED_FAULTS, FakeTarget, TargetError
from hoist_plant.udp_backend import UdpBackend, UdpBackendConfigError
from hoist_msgs_py.contract import RIG_MEASUREMENT

I_K = RIG_MEASUREMENT.index('sample_index')
I_T1 = RIG_MEASUREMENT.index('tension_1')
I_T2 = RIG_MEASUREMENT.index('tension_2')


class StubRig(RigBackend):
    """y carries k and the last applied voltages, so what crossed the link is visible."""

    def __init__(self, n_steps=50):
        self.n_steps = n_steps
        self.k = 0
        self.closed = False

    def _y(self, u):
        y = np.zeros(len(RIG_MEASUREMENT.channels))
        y[I_K] = self.k
        y[I_T1], y[I_T2] = u
        return y

    def open(self):
        self.k = 0
        return self._y((0.0, 0.0))

    def step(self, u_v):
        self.k += 1
        return self._y(u_v)

    def close(self):
        self.closed = True


@pytest.fixture
def target_factory():
    started = []

    def make(n_steps=50, **kw):
        rigs = []

        def factory():
            rigs.append(StubRig(n_steps))
            return rigs[-1]

        t = FakeTarget(factory, '127.0.0.1', 0, **kw)
        stop = threading.Event()
        th = threading.Thread(target=t.serve, args=(stop, 0.01), daemon=True)
        th.start()
        started.append((t, stop, th))
        return t, rigs

    yield make
    for t, stop, th in started:
        stop.set()
        th.join(2.0)
        t.close()


def _backend(target, **kw):
    return UdpBackend(target_port=target.address[1], timeout_s=0.2, **kw)


def test_lockstep_session_carries_every_sample_and_value(target_factory):
    target, rigs = target_factory()
    b = _backend(target)
    y0 = b.open()
    assert y0[I_K] == 0 and b.n_steps == 50 and b.dt_s == 1e-3
    for k in range(50):
        y = b.step(np.array([k * 0.1, -k * 0.1]))
        assert y[I_K] == k + 1 and b.sample == k + 1
        assert y[I_T1] == pytest.approx(k * 0.1) and y[I_T2] == pytest.approx(-k * 0.1)
    d = b.diagnostics()
    assert d['rx_accepted'] == 52 and d['rx_rejected'] == 0 and d['timeouts'] == 0
    assert d['skipped_samples'] == 0 and 0 < d['rtt_mean_s'] < 0.2
    # the profile is over: the target answers the cached measurement, flagged done
    with pytest.raises(RigBackendError, match='no measurement for sample 51'):
        b.step(np.zeros(2))
    b.close()
    b.close()                      # idempotent
    time.sleep(0.05)
    assert rigs[0].closed and target.counts['steps'] == 50


def test_target_clamps_and_zeroes_nonfinite_commands(target_factory):
    target, _ = target_factory()
    b = _backend(target)
    b.open()
    y = b.step(np.array([20.0, -30.0]))
    assert (y[I_T1], y[I_T2]) == (10.0, -10.0)
    y = b.step(np.array([np.nan, np.inf]))
    assert (y[I_T1], y[I_T2]) == (0.0, 0.0)
    assert target.counts['clamped_command'] == 1 and target.counts['nonfinite_command'] == 1
    b.close()


def test_malformed_datagrams_are_dropped_and_counted_by_reason(target_factory):
    target, _ = target_factory(inject_every=2)
    b = _backend(target)
    b.open()
    for k in range(36):
        y = b.step(np.zeros(2))
        assert y[I_K] == k + 1                    # every good sample still arrives in order
    d = b.diagnostics()
    n_meas = 37                                   # y[0] .. y[36]
    n_inj = n_meas // 2
    assert target.counts['injected'] == n_inj == 18
    assert d['rx_rejected'] == n_inj
    for fault, reason in INJECTED_FAULTS:
        assert d[f'rx_rejected_{reason.name.lower()}'] == n_inj // len(INJECTED_FAULTS), fault
    assert d['rx_accepted'] == n_meas + 1        # + INFO
    b.close()


def test_timeout_raises_rig_backend_error_and_lost_command_is_resent(target_factory):
    target, _ = target_factory()
    b = UdpBackend(target_port=target.address[1], timeout_s=0.1, resend_after_s=0.02)
    b.open()
    b.step(np.zeros(2))
    # drop the next command on the floor: pause the target by closing its model
    target._backend, saved = None, target._backend
    t0 = time.monotonic()
    with pytest.raises(RigBackendError, match='within timeout_s 0.1'):
        b.step(np.zeros(2))
    assert 0.09 < time.monotonic() - t0 < 0.5
    assert b.diagnostics()['timeouts'] == 1 and b.diagnostics()['resends'] >= 3
    target._backend = saved
    y = b.step(np.ones(2))         # the link recovers: a resend of sample 1 is answered
    assert y[I_K] == 2
    b.close()


def test_open_without_target_fails_with_a_clear_error():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(('127.0.0.1', 0))
    port = s.getsockname()[1]
    s.close()
    b = UdpBackend(target_port=port, timeout_s=0.02, open_timeout_s=0.2)
    t0 = time.monotonic()
    with pytest.raises(RigBackendError, match=f'127.0.0.1:{port} did not answer RESET'):
        b.open()
    assert time.monotonic() - t0 < 1.0
    b.close()
    with pytest.raises(RigBackendError, match='before open'):
        b.step(np.zeros(2))


def test_stale_session_and_foreign_packets_do_not_disturb_a_new_session(target_factory):
    target, _ = target_factory()
    b = _backend(target)
    b.open()
    b.step(np.zeros(2))
    old_session = b._session
    y0 = b.open()                                   # a second session on a fresh socket
    assert b._session != old_session and y0[I_K] == 0
    # a datagram of the old session sent to the host from the target's address is rejected
    target.sock.sendto(up.pack_measurement(old_session, 999, 1, y0), b._sock.getsockname())
    y = b.step(np.zeros(2))
    assert y[I_K] == 1 and b.diagnostics()['rx_rejected_session'] == 1
    # a stranger's datagram to the target is rejected (no session of its own)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.sendto(up.pack_command(1234, 0, 0, np.zeros(2)), target.address)
    s.close()
    assert b.step(np.zeros(2))[I_K] == 2
    assert target.validator.counts['session'] == 1
    b.close()


def test_realtime_target_steps_on_its_own_clock(target_factory):
    target, _ = target_factory(mode='realtime', n_steps=None)
    b = _backend(target)
    t_open = time.monotonic()
    b.open()
    assert b.n_steps is None
    last = 0
    for _ in range(100):
        y = b.step(np.array([1.0, 2.0]))
        assert y[I_K] > last
        last = y[I_K]
    wall = time.monotonic() - t_open
    # paced by the target's 1 kHz clock: never ahead of it, and not held back by the host
    assert 100 <= last <= wall * 1000.0 + 5
    assert wall < 1.0
    assert b.diagnostics()['skipped_samples'] == last - 100
    b.close()


def test_target_record_says_what_was_applied_at_each_step_and_when(target_factory, tmp_path):
    target, _ = target_factory(n_steps=10)
    target.start_record()
    b = _backend(target)
    b.open()
    for k in range(5):
        b.step(np.array([0.5 * k, -1.0]))
    b.close()
    target.save_record(str(tmp_path / 'r.npz'))
    r = np.load(tmp_path / 'r.npz')
    steps, cmds = r['steps'], r['commands']
    assert steps[:, 0].tolist() == list(range(5)) and steps[:, 4].tolist() == list(range(5))
    assert steps[:, 2].tolist() == [0.0, 0.5, 1.0, 1.5, 2.0] and np.all(steps[:, 3] == -1.0)
    assert np.all(np.diff(steps[:, 1]) >= 0) and np.all(steps[:, 5] >= 0)
    assert cmds[:, 1].tolist() == list(range(5))


def test_realtime_step_takes_the_newest_measurement_not_the_oldest_queued(target_factory):
    # The target ticks from RESET on; what it sent before the first step waits in the socket.
    target, _ = target_factory(mode='realtime', n_steps=None)
    b = _backend(target)
    b.open()
    deadline = time.monotonic() + 10.0
    while target.diagnostics()['sample'] < 100 and time.monotonic() < deadline:
        time.sleep(0.01)
    queued = target.diagnostics()['sample']
    assert queued >= 100
    y = b.step(np.array([1.0, 2.0]))
    assert y[I_K] >= queued               # not y[1], the oldest one queued
    assert b.sample == y[I_K]
    assert b.diagnostics()['skipped_samples'] == y[I_K] - 1
    y2 = b.step(np.array([1.0, 2.0]))
    assert y2[I_K] > y[I_K]
    b.close()


@pytest.mark.parametrize('kw, match', [
    (dict(target_port=0), 'target_port'),
    (dict(target_port=70000), 'target_port'),
    (dict(local_port=-1), 'local_port'),
    (dict(timeout_s=0.0), 'timeout_s'),
    (dict(open_timeout_s=float('nan')), 'open_timeout_s'),
    (dict(resend_after_s=-1.0), 'resend_after_s'),
    (dict(target_host=''), 'target_host'),
    (dict(bogus=1), 'bogus'),
])
def test_bad_backend_parameters_are_refused_by_name(kw, match):
    with pytest.raises(UdpBackendConfigError, match=match):
        UdpBackend(**kw)


def test_bad_target_settings_are_refused_by_name():
    with pytest.raises(TargetError, match='mode'):
        FakeTarget(StubRig, mode='fast')
    with pytest.raises(TargetError, match='inject_every'):
        FakeTarget(StubRig, inject_every=-1)


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_fake_target_process_serves_and_exits_cleanly_on_signal(tmp_path, sig):
    port_file = tmp_path / 'port'
    exe = pathlib.Path(sys.executable).parent / 'fake_rig_target'
    proc = subprocess.Popen([str(exe), '--port', '0', '--port-file', str(port_file),
                             '--overrides', '{profile.hoist_height_m: 0.1}', '--inject-every',
                             '3'], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        t_end = time.monotonic() + 60.0
        while not port_file.exists():
            assert proc.poll() is None and time.monotonic() < t_end
            time.sleep(0.02)
        b = UdpBackend(target_port=int(port_file.read_text()), timeout_s=0.5)
        y0 = b.open()
        assert y0[I_T1] > 500.0                      # the rig model: ropes carry the load
        for k in range(30):
            assert b.step(np.zeros(2))[I_K] == k + 1
        assert b.diagnostics()['rx_rejected'] == 31 // 3
        b.close()
    finally:
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=10)
    assert proc.returncode == 0, err
    assert 'listening on 127.0.0.1:' in out
    assert 'stopped:' in err and 'injected=10' in err


def test_fake_target_refuses_a_bad_scenario_override():
    exe = pathlib.Path(sys.executable).parent / 'fake_rig_target'
    r = subprocess.run([str(exe), '--set', 'profile.no_such_key=1'], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2 and 'no_such_key' in r.stderr
