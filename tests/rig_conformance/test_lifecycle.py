"""Lifecycle conformance: both rigs driven through their managed-node transitions from outside.

One session per rig (rig_sim; rig_driver + fake_rig_target), the rig started with
``autostart: false`` and every transition requested with ``hoist-lifecycle`` (the
lifecycle_msgs services), while the in-test commander answers every measurement with a
non-zero command:

unconfigured -> configure -> inactive -> activate -> active -> deactivate -> inactive ->
activate -> active -> deactivate -> cleanup -> unconfigured -> configure -> shutdown.

0 V outside *active* is checked from outside the rig: no ``rig/measurement`` and no
``rig/applied_voltage`` record while unconfigured or inactive (commands published then are
ignored), and the last applied record before each inactive period is 0 V in the safe state.
A failed configure (no target listening; a target whose INFO the driver refuses) exits the
CLI with 1 and an error naming the cause, and the driver stays unconfigured until a configure
against a good target succeeds.

With ``HOIST_RIG_TARGET=host:port`` the driver's session runs against that target (its
profile must outlast the session, about 30 s of lock-step samples at ~1 kHz); the checks that
start fake targets of their own are skipped then.
"""

from __future__ import annotations

import re
import socket
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np
import pytest

from hoist_msgs_py import contract
from hoist_msgs_py.domains import DomainLeases
from hoist_msgs_py.contract import RIG_APPLIED, VALVE_COMMAND

from .commander import Commander, normal_v, rig_statuses, status_values
from .sessions import (BIN, EXTERNAL_TARGET, Proc, rig_params, ros_env, scenario_path,
                       write_params)

I_U = [RIG_APPLIED.index('valve_voltage_1'), RIG_APPLIED.index('valve_voltage_2')]
I_SAFE = RIG_APPLIED.index('safe_state')
#: ROS_DOMAIN_ID of the lifecycle sessions and of the failed-configure checks, leased from the
#: machine-wide allocator (a lifecycle request must never reach another checkout's rig).
LIFECYCLE_DOMAIN = DomainLeases()
#: Settings of the lifecycle sessions: the paper rig's 30 s profile (it must not end during the
#: session), a watchdog a loaded machine does not trip (this is not the watchdog's test), a
#: quick status.
LIFECYCLE_PARAMS = {'autostart': False, 'command_timeout_s': 0.5, 'diagnostics_period_s': 0.2}
#: The commander answers each measurement this much later, s: at most ~1000 samples/s, so the
#: profile outlasts the session.
ANSWER_DELAY_S = 0.001
#: After a transition has returned, messages already in flight may still arrive this long, s.
IN_FLIGHT_S = 0.3
#: How long an inactive or unconfigured rig is watched for samples, s.
QUIET_S = 1.0


def lifecycle(domain: int, *args: str, timeout_s: float = 60.0) -> subprocess.CompletedProcess:
    """Run ``hoist-lifecycle rig ARGS`` in ``domain``."""
    return subprocess.run([str(BIN / 'hoist-lifecycle'), '--timeout', '30', 'rig', *args],
                          env=ros_env(domain), capture_output=True, text=True,
                          timeout=timeout_s)


@dataclass
class Step:
    """One transition requested: what the CLI said and when it returned."""

    command: str
    rc: int
    out: str
    err: str
    t_call: float
    t_done: float


@dataclass
class LifecycleRun:
    """What one lifecycle session saw."""

    rig: str
    steps: List[Step] = field(default_factory=list)
    marks: Dict[str, float] = field(default_factory=dict)
    seen: Any = None
    ignored_sent: List[Tuple[float, int]] = field(default_factory=list)
    rig_log: str = ''
    target_log: str = ''
    rig_rc: Optional[int] = None

    def step(self, command: str, n: int = 1) -> Step:
        """Return the n-th request of ``command``."""
        return [s for s in self.steps if s.command == command][n - 1]

    def y_between(self, t0: float, t1: float) -> List[Tuple[float, int, np.ndarray]]:
        return [y for y in self.seen.y if t0 < y[0] < t1]

    def applied_between(self, t0: float, t1: float) -> List[Tuple[float, int, np.ndarray]]:
        return [a for a in self.seen.applied if t0 < a[0] < t1]


def _publish_commands(cmd: Commander, run: LifecycleRun, n: int = 5) -> None:
    """Publish ``n`` non-zero commands stamped like the next samples (the rig must ignore
    them while it is not active)."""
    from hoist_msgs_py.records import to_msg
    k0 = cmd.last_k() + 1
    for i in range(n):
        cmd.pub.publish(to_msg(VALVE_COMMAND, contract.stamp_to_ns(k0 + i), (2.0, -2.0)))
        run.ignored_sent.append((time.monotonic(), k0 + i))
        time.sleep(0.01)


def run_lifecycle(rig: str, tmp: Path) -> LifecycleRun:
    """The lifecycle script of the module docstring, on ``rig``."""
    domain = LIFECYCLE_DOMAIN[rig]
    run = LifecycleRun(rig)
    target = None
    port = None
    if rig == 'rig_driver' and EXTERNAL_TARGET:
        port = int(EXTERNAL_TARGET.rpartition(':')[2])
    elif rig == 'rig_driver':
        target, port = _target(tmp, domain, 'fake_rig_target', 0, paper_rig=True)
    extra = dict(LIFECYCLE_PARAMS, **({'scenario': ''} if rig == 'rig_sim' else {}))
    params = write_params(tmp / 'rig.yaml', rig_params(rig, 'lockstep', port, extra))
    cmd = Commander(domain)

    def policy(k: int) -> List[Tuple[float, float]]:
        time.sleep(ANSWER_DELAY_S)
        return [normal_v(k)]

    cmd.policy = policy
    proc = Proc(rig, [str(BIN / rig), '--ros-args', '--params-file', str(params)],
                ros_env(domain), tmp)
    run.seen = cmd.seen

    def do(command: str) -> Step:
        t_call = time.monotonic()
        r = lifecycle(domain, command)
        s = Step(command, r.returncode, r.stdout.strip(), r.stderr.strip(), t_call,
                 time.monotonic())
        run.steps.append(s)
        assert proc.alive(), f'{rig} exited after {command}:\n{proc.text()[-3000:]}'
        return s

    def quiet(label: str) -> None:
        time.sleep(IN_FLIGHT_S)
        run.marks[f'{label}_from'] = time.monotonic()
        _publish_commands(cmd, run)
        time.sleep(QUIET_S)
        run.marks[f'{label}_to'] = time.monotonic()

    def wait_samples(n: int, what: str) -> None:
        k_end = cmd.last_k() + n
        t_end = time.monotonic() + 60.0
        while cmd.last_k() < k_end:
            assert time.monotonic() < t_end, f'timed out waiting for {what}:\n{proc.text()}'
            assert proc.alive(), f'{rig} exited:\n{proc.text()[-3000:]}'
            time.sleep(0.01)

    try:
        do('get')                                  # waits for the node's services
        quiet('unconfigured')
        do('transitions')
        do('configure')
        quiet('inactive_1')
        do('activate')
        wait_samples(100, '100 samples after the first activate')
        do('deactivate')
        quiet('inactive_2')
        do('activate')
        wait_samples(50, '50 samples after the second activate')
        do('deactivate')
        do('cleanup')
        quiet('unconfigured_2')
        do('configure')
        do('shutdown')
        quiet('finalized')
        time.sleep(0.3)                            # the last status
    finally:
        cmd.policy = lambda k: []
        run.rig_rc = proc.stop()
        if target is not None:
            target.stop()
        cmd.close()
    run.rig_log = proc.text()
    run.target_log = target.text() if target is not None else ''
    return run


_CACHE: Dict[str, LifecycleRun] = {}


@pytest.fixture(scope='module', params=('rig_sim', 'rig_driver'))
def lifecycle_run(request: Any, tmp_path_factory: Any) -> LifecycleRun:
    rig = request.param
    if rig not in _CACHE:
        _CACHE[rig] = run_lifecycle(rig, tmp_path_factory.mktemp(f'{rig}_lifecycle'))
    return _CACHE[rig]


# ------------------------------------------------------------------------- the transitions
def test_every_transition_succeeds_and_reaches_its_state(lifecycle_run):
    r = lifecycle_run
    expect = [('get', 'unconfigured [1]'), ('configure', 'inactive [2]'),
              ('activate', 'active [3]'), ('deactivate', 'inactive [2]'),
              ('activate', 'active [3]'), ('deactivate', 'inactive [2]'),
              ('cleanup', 'unconfigured [1]'), ('configure', 'inactive [2]'),
              ('shutdown', 'finalized [4]')]
    print(f'[{r.rig}] hoist-lifecycle round trips (process start, discovery, call), s: '
          + ', '.join(f'{s.command} {s.t_done - s.t_call:.2f}' for s in r.steps))
    got = [(s.command, s.out) for s in r.steps if s.command != 'transitions']
    assert got == expect, [(s.command, s.rc, s.out, s.err) for s in r.steps]
    assert all(s.rc == 0 for s in r.steps), [(s.command, s.err) for s in r.steps]
    labels = r.step('transitions').out
    assert 'configure [1]: unconfigured -> configuring' in labels
    assert 'shutdown' in labels and 'activate' not in labels
    assert r.rig_rc == 0, r.rig_log[-2000:]


def test_the_standard_lifecycle_services_are_served(lifecycle_run):
    """hoist-lifecycle only uses the lifecycle_msgs services; get_state answered at once."""
    assert lifecycle_run.step('get').rc == 0


# --------------------------------------------------------------------- 0 V outside active
@pytest.mark.parametrize('window', ['unconfigured', 'inactive_1', 'inactive_2',
                                    'unconfigured_2', 'finalized'])
def test_no_sample_and_no_applied_command_outside_active(lifecycle_run, window):
    r = lifecycle_run
    t0, t1 = r.marks[f'{window}_from'], r.marks[f'{window}_to']
    assert r.y_between(t0, t1) == []
    assert r.applied_between(t0, t1) == []
    sent = [k for t, k in r.ignored_sent if t0 < t < t1]
    assert len(sent) == 5                          # commands did come, and were ignored


def test_active_applies_the_commands(lifecycle_run):
    r = lifecycle_run
    applied = r.applied_between(r.step('activate').t_call, r.step('deactivate').t_call)
    assert len(applied) >= 90                    # wait_samples(100): y[k0 + 100] seen
    nonzero = [a for a in applied if np.any(a[2][I_U] != 0.0)]
    assert len(nonzero) >= 0.9 * len(applied)
    assert all(a[2][I_SAFE] == 0.0 for a in nonzero)


@pytest.mark.parametrize('n', [1, 2])
def test_deactivate_leaves_the_valves_at_0v_in_the_safe_state(lifecycle_run, n):
    r = lifecycle_run
    off = r.step('deactivate', n)
    t_next = r.step('activate', 2).t_call if n == 1 else r.steps[-1].t_done
    # the last record before the rig is active again: the deactivation's 0 V step, in the
    # safe state, taken while the deactivate request was under way
    last = [a for a in r.seen.applied if a[0] < t_next][-1]
    np.testing.assert_array_equal(last[2][I_U], [0.0, 0.0])
    assert last[2][I_SAFE] == 1.0
    assert off.t_call < last[0] < off.t_done + IN_FLIGHT_S, (off, last)
    # and the only safe-state record of the deactivation
    zero_safe = [a for a in r.applied_between(off.t_call, t_next) if a[2][I_SAFE] == 1.0]
    assert len(zero_safe) == 1, zero_safe


def test_reactivation_carries_on_at_the_next_sample(lifecycle_run):
    r = lifecycle_run
    last_before = [y for y in r.seen.y if y[0] < r.marks['inactive_2_to']][-1]
    first_after = r.y_between(r.step('activate', 2).t_call, float('inf'))[0]
    # the 0 V step moved the rig one sample on: y[k + 1] is the first one published again
    assert first_after[1] == last_before[1] + 1, (last_before[1], first_after[1])


def test_diagnostics_report_the_lifecycle_state_in_every_state(lifecycle_run):
    r = lifecycle_run
    states = [status_values(st).get('lifecycle_state') for _, st in rig_statuses(r.seen)]
    for label in ('unconfigured', 'inactive', 'active'):
        assert label in states, sorted(set(filter(None, states)))
    names = {st.name for _, arr in r.seen.diag for st in arr.status
             if st.name.startswith('rig')}
    assert names == {contract.RIG_STATUS.name}
    for _, st in rig_statuses(r.seen):
        assert st.hardware_id, st
        assert contract.level_of(st.level) in (contract.Level.OK, contract.Level.WARN)
    ignored = max(s['commands_while_inactive'] for _, s in r.seen.statistics)
    assert ignored >= 5


def test_driver_opens_one_session_per_configure_and_stops_it_at_cleanup(lifecycle_run):
    r = lifecycle_run
    if r.rig != 'rig_driver' or EXTERNAL_TARGET:
        pytest.skip("read from fake_rig_target's log (the driver's own target)")
    sessions = re.findall(r'RESET session (0x[0-9a-f]+)', r.target_log)
    assert len(sessions) == len(set(sessions)) == 2, r.target_log[-2000:]
    assert len(re.findall(r'STOP from', r.target_log)) == 2, r.target_log[-2000:]


# ----------------------------------------------------------------------- failed configure
def _free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(('127.0.0.1', 0))
    port = s.getsockname()[1]
    s.close()
    return port


def _target(tmp: Path, domain: int, name: str, port: int, extra: Sequence[str] = (),
            paper_rig: bool = False) -> Tuple[Proc, int]:
    """Start ``fake_rig_target`` on ``port`` (0: a free one); return it and its port.

    It serves the short scenario if it ships, or the paper rig if ``paper_rig``.
    """
    port_file = tmp / f'{name}.port'
    argv = [str(BIN / 'fake_rig_target'), '--port', str(port), '--port-file', str(port_file)]
    argv += ['--scenario', scenario_path()] if scenario_path() and not paper_rig else []
    proc = Proc(name, argv + list(extra), ros_env(domain), tmp)
    t_end = time.monotonic() + 30.0
    while not port_file.exists():
        assert proc.alive() and time.monotonic() < t_end, proc.text()
        time.sleep(0.02)
    return proc, int(port_file.read_text())


@pytest.mark.parametrize('cause', ['target down', 'handshake refused'])
def test_failed_configure_names_the_cause_and_stays_unconfigured(cause, tmp_path):
    if EXTERNAL_TARGET:
        pytest.skip('starts its own fake_rig_target')
    domain = LIFECYCLE_DOMAIN['failed_configure']
    bad_target = None
    if cause == 'target down':
        port = _free_udp_port()                    # nothing listens there
        expect = f'127.0.0.1:{port} did not answer RESET'
    else:                                          # INFO says 2 ms: the driver refuses it
        bad_target, port = _target(tmp_path, domain, 'bad_target', 0, ['--set', 'sim.dt_s=0.002'])
        expect = 'runs at dt_s 0.002'
    params = write_params(tmp_path / 'rig.yaml', rig_params(
        'rig_driver', 'lockstep', port, dict(LIFECYCLE_PARAMS, open_timeout_s=0.5)))
    proc = Proc('rig_driver', [str(BIN / 'rig_driver'), '--ros-args', '--params-file',
                               str(params)], ros_env(domain), tmp_path)
    target = None
    try:
        r = lifecycle(domain, 'configure')
        assert r.returncode == 1, (r.stdout, r.stderr)
        assert expect in r.stderr, r.stderr          # the CLI shows the rig's rig/error
        assert 'state unconfigured [1]' in r.stderr
        assert proc.alive(), proc.text()
        assert 'configure failed: ' in proc.text() and expect in proc.text()
        again = lifecycle(domain, 'get')
        assert again.stdout.strip() == 'unconfigured [1]'
        # a good target, and the same node configures
        if bad_target is not None:
            bad_target.stop()
        # target_port is read-only: the good target listens where the bad one did
        target, _ = _target(tmp_path, domain, 'fake_rig_target', port)
        ok = lifecycle(domain, 'configure')
        assert ok.returncode == 0 and ok.stdout.strip() == 'inactive [2]', (ok.stdout,
                                                                            ok.stderr)
    finally:
        rc = proc.stop()
        for p in (bad_target, target):
            if p is not None:
                p.stop()
    assert rc == 0, proc.text()[-2000:]


def _change_state(node: Any, executor: Any, transition_id: int, timeout_s: float = 20.0
                  ) -> Optional[bool]:
    """Send ChangeState(id) to the rig; its success, None if it did not answer."""
    from lifecycle_msgs.srv import ChangeState
    cli = node.create_client(ChangeState, f'{contract.DEFAULT_NAMESPACE}/rig/change_state')
    try:
        t_end = time.monotonic() + timeout_s
        while not cli.service_is_ready() and time.monotonic() < t_end:
            executor.spin_once(timeout_sec=0.05)
        req = ChangeState.Request()
        req.transition.id = transition_id
        fut = cli.call_async(req)
        while not fut.done() and time.monotonic() < t_end:
            executor.spin_once(timeout_sec=0.05)
        return bool(fut.result().success) if fut.done() else None
    finally:
        node.destroy_client(cli)


@pytest.mark.parametrize('host', ['rig_sim', 'hoist_container'])
def test_a_transition_the_state_lacks_is_refused_and_the_rig_runs_on(tmp_path, host):
    """rig_sim alone or composed in hoist_container, autostarted (active, running its
    samples): ChangeState by id for CONFIGURE, CLEANUP, ACTIVATE and an unknown id 200 are
    answered false; the rig stays active, keeps sending samples, and then deactivates on
    request. rclpy's own lifecycle node raised 'Transition is not registered' in the service
    callback and the process (the whole container) died."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    domain = LIFECYCLE_DOMAIN[('bad_transition', host)]
    params = write_params(tmp_path / 'rig.yaml', rig_params(
        'rig_sim', 'lockstep', None, dict(LIFECYCLE_PARAMS, autostart=True, scenario='')))
    cmd = Commander(domain)
    cmd.policy = lambda k: (time.sleep(ANSWER_DELAY_S), [normal_v(k)])[1]
    argv = [str(BIN / host)] + (['--node', 'rig_sim'] if host == 'hoist_container' else [])
    proc = Proc(host, argv + ['--ros-args', '--params-file', str(params)], ros_env(domain),
                tmp_path)
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node('bad_lifecycle_client', context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    try:
        cmd.wait_for(lambda: len(cmd.seen.y) >= 50, 60, 'the first 50 samples')
        answers = {tid: _change_state(node, ex, tid) for tid in (1, 2, 3, 200)}
        assert answers == {1: False, 2: False, 3: False, 200: False}, (answers, proc.text())
        n = len(cmd.seen.y)
        cmd.wait_for(lambda: len(cmd.seen.y) >= n + 50, 30, '50 samples after the requests')
        assert proc.alive(), proc.text()
        assert 'Transition is not registered' not in proc.text()
        assert 'transition 1 refused' in proc.text()
        assert _change_state(node, ex, 4) is True     # deactivate: still a managed node
        assert proc.alive(), proc.text()
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        cmd.close()
        rc = proc.stop()
    assert rc == 0, proc.text()
