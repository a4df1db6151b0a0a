"""The rig conformance suite's sessions: a rig process, the in-test commander, a recorder.

Every check runs against both rigs of :data:`RIGS`:

- ``rig_sim``: the simulated rig process;
- ``rig_driver``: the real-rig driver process talking UDP to a ``fake_rig_target`` process
  (which injects one malformed datagram every :data:`INJECT_EVERY` measurements, so that the
  driver's rejection counters are exercised during every check; in lock-step the test's own
  UDP tap between them injects instead, and counts what it sent, tests/udp_tap.py).

Each rig is run through two scripted sessions, each one set of processes started once:

- :func:`run_lockstep` (``timing: lockstep``): normal commands, clamping (+-20 V), NaN and
  infinite commands, bad input (:func:`bad_commands`: the refused kinds of the one table of
  bad records, ``tests/bad_input.py``: a negative stamp, stamps 10 s, 28 h and 2^31-1 s
  ahead, wrong or duplicated names, wrong counts, empty messages, NaN and infinite values,
  each before the normal command),
  a watchdog trip, a late command while latched, reset, e-stop, reset.
- :func:`run_realtime` (``timing: realtime``, with the ``recorder`` process writing a bag):
  1 kHz operation, one burst of the same bad input (the recorder must record or skip it and
  close a readable bag), a watchdog trip measured from the bag, reset, then a differential
  drive into the tension-difference limit.

The commander (commander.py) is a small rclpy node in the test process, not the project's
controller, so the suite tests the rig alone. Nothing here spells a topic name: everything
comes from the contract. The fixtures that run each session once are in conftest.py.

The lock-step sessions run the rig's watchdog at :data:`LOCKSTEP_WATCHDOG_S` (250 ms), the
realtime ones at the 20 ms default, their processes under ``SCHED_RR`` once up where permitted
(:func:`realtime_scheduling`). A safe state the script did not cause fails the session at the
step that met it, with the rig's fault text (:class:`UnexpectedSafeState`), except one: a
realtime watchdog trip right after the loop stood still for a host hiccup's time, a silence the
host probe saw too (:class:`HostStall`), runs the session once more, once per suite run (the
re-runs are printed in the terminal summary); every fault the script causes it resets itself
(the last, the limit fault, ends the session). Timing checks take their figures from the
outside: the bag's stamps name the samples, the commander's receive times time them, and the
host probe (:class:`hoist_msgs_py.host_probe.HostProbe`: a ``SCHED_FIFO`` clock-reading loop
on each CPU, beside every realtime session) says when the host itself stood still.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple

from udp_tap import UdpTap

from hoist_msgs_py import contract
from hoist_msgs_py.contract import RIG_APPLIED, RIG_MEASUREMENT, VALVE_COMMAND
from hoist_msgs_py.domains import DomainLeases
from hoist_msgs_py.host_probe import Gap, HostProbe, stolen_gaps

from .commander import (NS, PRIORITY_NICE, Commander, Seen, normal_v, rig_statuses,
                        status_values)


RIGS = ('rig_sim', 'rig_driver')
#: ROS_DOMAIN_ID of each session, keyed (rig, timing): leased from the machine-wide allocator
#: at first use and held until the test process ends (hoist_msgs_py.domains).
DOMAIN = DomainLeases()
#: The fake target sends a malformed datagram before every INJECT_EVERY-th measurement
#: (realtime sessions).
INJECT_EVERY = 50
#: Lock-step sessions: the test's UDP tap between rig_driver and the target sends one before
#: every TAP_INJECT_EVERY-th measurement of a sample below TAP_INJECT_BEFORE (so the counts
#: stand still long before the final status).
TAP_INJECT_EVERY = 20
TAP_INJECT_BEFORE = 300
#: Scenario of every session: the packaged short scenario if it ships, else the paper rig
#: (the sessions are bounded by max_steps anyway).
SCENARIO_OVERRIDES = ''
BIN = Path(sys.executable).parent
#: ``HOIST_RIG_TARGET=host:port`` runs the rig_driver sessions against that target (a real-time
#: target in HIL or dry mode, see docs/real-rig.md) instead of starting fake_rig_target.
EXTERNAL_TARGET = os.environ.get('HOIST_RIG_TARGET', '').strip()
#: Lock-step script (sample indices).
CLAMP_FROM, CLAMP_TO = 100, 120          # commands of +-20 V
NAN_FROM, NAN_TO = 130, 140              # a NaN and an inf command before each valid one
WATCHDOG_AT = 200                        # no command for this sample: the watchdog trips
ESTOP_AFTER = 300                        # e-stop once the rig has passed this sample
END_AT = 360
CLAMP_V = (20.0, -20.0)
BAD_FROM, BAD_TO = 150, 160              # bad input (bad_commands) before each normal command
#: Realtime script.
RT_SILENT_AT = 1300                      # > 1 s of normal 1 kHz operation before the silence
RT_BAD_AT = 300                          # one burst of bad input before the normal command
RT_WARMUP_SAMPLES = 50
#: The rig's watchdog in the lock-step sessions, s: far from the 20 ms default (so a rig that
#: ignores ``command_timeout_s`` fails), and long enough that the commander in this process
#: answers every sample in time on a loaded machine (sample time stands still in lock-step;
#: at 100 ms the commander once left the rig 108 ms without a command at load 11). As the
#: fault-injection tests' lock-step watchdog.
LOCKSTEP_WATCHDOG_S = 0.25
#: The rig's watchdog in the realtime sessions, s: the default of a real rig.
RT_WATCHDOG_S = 0.02
#: SCHED_RR priorities of the realtime sessions' processes (best effort, see
#: realtime_scheduling): the rig (and its target) above the commander, so that on the one CPU
#: they share the rig's tick never waits for the commander's thread.
RT_PRIORITY_RIG = 20
RT_PRIORITY = 10
#: Keep the real-time threads on the last CPU (the others to the rest of the machine); off:
#: see realtime_scheduling.
ONE_RT_CPU = False
RT_DRIVE_V = (10.0, -10.0)
#: Longest wait at the end of a realtime session for the recorder to have received every
#: measurement the commander did, s (its status comes once a second).
RECORDER_CATCH_UP_S = 10.0
#: Tension-difference limit of the realtime session (N); the differential drive crosses it.
RT_TENSION_DIFF_LIMIT_N = 1200.0
#: SCHED_FIFO priority of the host probe: above every real-time thread of the sessions.
PROBE_PRIORITY = 50


def scenario_path() -> str:
    """Return the short scenario's path if it exists, else '' (the paper rig)."""
    from hoist_msgs_py.scenario import packaged_scenario_path

    p = Path(packaged_scenario_path('short.yaml'))
    return str(p) if p.is_file() else ''


# ---------------------------------------------------------------------------- processes
def _raise_priority() -> None:
    """Run a process under test at nice PRIORITY_NICE if permitted (best effort).

    The rig's watchdog runs on wall time (20 ms); on a shared 2-core machine the other work
    would otherwise trip it spuriously. A rig host runs its control processes at a raised
    priority for the same reason.
    """
    try:
        os.setpriority(os.PRIO_PROCESS, 0, PRIORITY_NICE)
    except OSError:
        pass


def realtime_scheduling(pids: Sequence[int], on: bool = True, priority: int = RT_PRIORITY
                        ) -> str:
    """Put every thread of ``pids`` under ``SCHED_RR`` at ``priority`` on the last CPU (or back
    to ``SCHED_OTHER`` on every CPU); return what was done, for the checks' messages.

    A rig host runs its control loop under a real-time policy; on this shared machine the
    kernel's autogroups share the CPU between login sessions whatever a process's nice value,
    so a 1 kHz session started beside other sessions' jobs got about 1 core and fell behind its
    schedule (seen: 762 samples/s, a watchdog tripping 32 ms after the last command at load
    4-5). The realtime sessions switch the rig, its target and this process (the commander)
    only once they are up (start-up is CPU-heavy), and back at the end; the recorder stays at
    the default policy (its history holds 1 s). Without the permission nothing changes, and
    the checks meet the machine's load as it is.
    """
    policy = os.SCHED_RR if on else os.SCHED_OTHER
    param = os.sched_param(priority if on else 0)
    # With the recorder too under SCHED_RR, lock-step graph runs beside the suite lost their
    # controller for more than 250 ms (2 of 4 runs); without it, 4 of 4 passed at load 6-7.
    # With every real-time thread on one CPU (ONE_RT_CPU), 4 of 4 passed too, but the
    # commander then left the rig 20 ms without a command at load 9-10.
    n_cpu = os.cpu_count() or 1
    mask = {n_cpu - 1} if on and n_cpu > 1 and ONE_RT_CPU else set(range(n_cpu))
    done = 0
    for pid in pids:
        try:
            tids = [int(t) for t in os.listdir(f'/proc/{pid}/task')]
        except OSError:
            continue
        for tid in tids:
            try:
                os.sched_setaffinity(tid, mask)
                os.sched_setscheduler(tid, policy, param)
                done += 1
            except OSError:
                pass
    name = 'SCHED_RR' if on else 'SCHED_OTHER'
    where = f' on CPU {n_cpu - 1}' if on and n_cpu > 1 and ONE_RT_CPU else ''
    return f'{name}{where} on {done} threads' if done else f'{name} refused (not permitted)'


class Proc:
    """A child process with its output in a file, always stopped at teardown."""

    def __init__(self, name: str, argv: Sequence[str], env: Dict[str, str], log_dir: Path):
        self.name = name
        self.log = log_dir / f'{name}.log'
        self._f = open(self.log, 'wb')
        self.p = subprocess.Popen(list(argv), env=env, stdout=self._f, stderr=subprocess.STDOUT,
                                  preexec_fn=_raise_priority)
        self.rc: Optional[int] = None

    def alive(self) -> bool:
        return self.p.poll() is None

    def stop(self, sig: int = signal.SIGINT, timeout_s: float = 8.0) -> int:
        """Send ``sig``, wait, kill if it does not exit; return the exit code."""
        if self.p.poll() is None:
            self.p.send_signal(sig)
            try:
                self.p.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait(5.0)
        self._f.close()
        if self.rc is None:
            self.rc = self.p.returncode
        return self.rc

    def text(self) -> str:
        if not self._f.closed:
            self._f.flush()
        return self.log.read_text(errors='replace')


def ros_env(domain: int) -> Dict[str, str]:
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONUNBUFFERED='1')
    return env


def write_params(path: Path, params: Dict[str, Any]) -> Path:
    """Write a ROS 2 params file for any node (``/**``)."""
    import yaml

    path.write_text(yaml.safe_dump({'/**': {'ros__parameters': params}}, sort_keys=False))
    return path


def start_target(log_dir: Path, domain: int, mode: str = 'lockstep',
                 inject_every: int = INJECT_EVERY) -> Tuple[Proc, int]:
    """Start ``fake_rig_target`` on a free loopback port; return it and the port."""
    port_file = log_dir / 'target.port'
    argv = [str(BIN / 'fake_rig_target'), '--port', '0', '--bind', '127.0.0.1', '--mode', mode,
            '--port-file', str(port_file), '--inject-every', str(inject_every)]
    if scenario_path():
        argv += ['--scenario', scenario_path()]
    if SCENARIO_OVERRIDES:
        argv += ['--overrides', SCENARIO_OVERRIDES]
    proc = Proc('fake_rig_target', argv, ros_env(domain), log_dir)
    t_end = time.monotonic() + 30.0
    while not port_file.exists():
        if not proc.alive() or time.monotonic() > t_end:
            proc.stop()
            raise RuntimeError(f'fake_rig_target did not come up:\n{proc.text()}')
        time.sleep(0.02)
    return proc, int(port_file.read_text())


def rig_params(rig: str, timing: str, port: Optional[int], extra: Dict[str, Any]) -> Dict:
    p: Dict[str, Any] = {
        'timing': timing, 'command_timeout_s': RT_WATCHDOG_S, 'diagnostics_period_s': 0.1,
        'start.measurement_subscribers': 1, 'start.command_publishers': 1,
        'start.settle_s': 0.3, 'start.timeout_s': 30.0, 'exit_on_fault': False,
        'exit_at_end': False,
        # configure and activate at start (rig_driver's default is false); the lifecycle
        # transitions have sessions of their own (test_lifecycle.py)
        'autostart': True}
    if rig == 'rig_sim':
        p['scenario'] = scenario_path()
        p['overrides'] = SCENARIO_OVERRIDES
    else:
        host = EXTERNAL_TARGET.rpartition(':')[0] if EXTERNAL_TARGET else '127.0.0.1'
        p.update(target_host=host, target_port=int(port), timeout_s=0.2,
                 open_timeout_s=20.0)
    p.update(extra)
    return p


@dataclass
class Run:
    """The outcome of one scripted session."""

    rig: str
    timing: str
    seen: Seen
    events: Dict[str, Any]
    rig_rc: Optional[int]
    rig_log: str
    target_log: str = ''
    bag: Optional[Path] = None
    graph: Dict[str, Any] = field(default_factory=dict)
    #: The stretches the host took (the probe's gaps its steal time accounts for),
    #: every gap the probe saw (start, end, steal s), and each probe's policy.
    host_gaps: List[Gap] = field(default_factory=list)
    host_records: List[Tuple[float, float, float]] = field(default_factory=list)
    host_policies: List[str] = field(default_factory=list)


def _graph_snapshot(cmd: Commander) -> Dict[str, Any]:
    """Return the rig's publishers, subscriptions and services as seen over the graph."""
    node = cmd.node
    out: Dict[str, Any] = {}
    for name, types in node.get_topic_names_and_types():
        pubs = [i for i in node.get_publishers_info_by_topic(name) if i.node_name == 'rig']
        subs = [i for i in node.get_subscriptions_info_by_topic(name) if i.node_name == 'rig']
        out[name] = {'types': list(types), 'rig_pub': len(pubs), 'rig_sub': len(subs),
                     'qos': [i.qos_profile.reliability.name for i in pubs]}
    out['__services__'] = {
        n: list(t) for n, t in node.get_service_names_and_types_by_node('rig', NS)}
    return out


def _start_rig(rig: str, timing: str, tmp: Path, extra: Dict[str, Any]
               ) -> Tuple[Proc, Optional[Proc], Optional[UdpTap]]:
    """Start the rig (and its fake target); in lock-step, rig_driver talks to the target
    through a :class:`UdpTap` that injects the malformed datagrams (and counts them)."""
    domain = DOMAIN[(rig, timing)]
    target = tap = None
    port = None
    if rig == 'rig_driver' and EXTERNAL_TARGET:
        port = int(EXTERNAL_TARGET.rpartition(':')[2])
    elif rig == 'rig_driver' and timing == 'lockstep':
        target, target_port = start_target(tmp, domain, inject_every=0)
        tap = UdpTap(target_port, TAP_INJECT_EVERY, TAP_INJECT_BEFORE)
        port = tap.port
    elif rig == 'rig_driver':
        target, port = start_target(tmp, domain)
    params = write_params(tmp / 'rig.yaml', rig_params(rig, timing, port, extra))
    proc = Proc(rig, [str(BIN / rig), '--ros-args', '--params-file', str(params)],
                ros_env(domain), tmp)
    return proc, target, tap


def start_host_probe(tmp: Path) -> HostProbe:
    """Start the host probe of a session and wait until it runs."""
    probe = HostProbe(tmp, PROBE_PRIORITY)
    if not probe.wait_ready():
        probe.stop()
        raise AssertionError(f'the host probe did not start: {probe.policies()}')
    return probe


def _check_alive(proc: Proc, target: Optional[Proc]) -> None:
    if not proc.alive():
        raise AssertionError(f'{proc.name} exited early ({proc.p.returncode}):\n{proc.text()}')
    if target is not None and not target.alive():
        raise AssertionError(f'target exited early:\n{target.text()}')


# ----------------------------------------------------------------------- lock-step session
def run_lockstep(rig: str, tmp: Path) -> Run:
    """The lock-step script (see the module docstring); returns what was seen."""
    domain = DOMAIN[(rig, 'lockstep')]
    probe = start_host_probe(tmp)
    cmd = Commander(domain)
    cmd.host_probe = probe
    ev: Dict[str, Any] = {}
    proc, target, tap = _start_rig(rig, 'lockstep', tmp,
                                   {'command_timeout_s': LOCKSTEP_WATCHDOG_S})
    try:
        def policy(k: int) -> List[Tuple[float, float]]:
            if CLAMP_FROM <= k < CLAMP_TO:
                return [CLAMP_V]
            if NAN_FROM <= k < NAN_TO:
                return [(math.nan, 0.0), (math.inf, -math.inf), normal_v(k)]
            if k == WATCHDOG_AT and not ev.get('after_watchdog'):
                return []
            return [normal_v(k)]

        cmd.policy = policy
        cmd.bad_at = lambda k: BAD_FROM <= k < BAD_TO
        procs = [p for p in (proc, target) if p is not None]
        cmd.wait_for(lambda: cmd.last_k() >= 5, 60.0, 'sample 5', procs, 0)
        ev['graph'] = _graph_snapshot(cmd)
        # -- watchdog: the commander stays silent at WATCHDOG_AT
        cmd.wait_for(lambda: [a for a in cmd.safe_applied() if a[1] == WATCHDOG_AT], 30.0,
                     'the watchdog safe state', procs, 0)
        ev['watchdog_safe'] = [a for a in cmd.safe_applied() if a[1] == WATCHDOG_AT][0]
        ev['watchdog_last_sent'] = [s for s in cmd.seen.sent if s[1] < WATCHDOG_AT][-1]
        # a late command while latched must not restart the rig
        late_k = cmd.last_k()
        from hoist_msgs_py.records import to_msg
        cmd.pub.publish(to_msg(VALVE_COMMAND, contract.stamp_to_ns(late_k), normal_v(late_k)))
        time.sleep(0.3)
        ev['latched_last_k'] = (late_k, cmd.last_k(), len(cmd.seen.y))
        ev['latched_status'] = rig_statuses(cmd.seen)[-1][1]
        # -- reset: the rig publishes y[k] again and carries on
        ev['after_watchdog'] = True
        n_before = len(cmd.seen.y)
        # Taken before the call: the rig resumes as it answers, and the commander's executor
        # thread may take samples after it before this thread sees the answer (loaded machine).
        ev['reset_1_t'] = time.monotonic()
        ev['reset_1'] = cmd.call('reset')
        cmd.wait_for(lambda: cmd.last_k() >= ESTOP_AFTER, 60.0, f'sample {ESTOP_AFTER}',
                     procs, 1)
        ev['resumed_first_k'] = cmd.seen.y[n_before][1]
        # -- e-stop while commands flow
        ev['estop_t'] = time.monotonic()
        ev['estop'] = cmd.call('estop')
        cmd.wait_for(lambda: cmd.safe_since(ev['estop_t']), 5.0,
                     'the e-stop safe state', procs, 1)
        k_stop = cmd.last_k()
        time.sleep(0.3)
        ev['estop_hold'] = (k_stop, cmd.last_k())
        ev['estop_status'] = rig_statuses(cmd.seen)[-1][1]
        ev['reset_2'] = cmd.call('reset')
        ev['reset_twice'] = cmd.call('reset')            # nothing latched: still success
        cmd.wait_for(lambda: cmd.last_k() >= END_AT, 60.0, f'sample {END_AT}', procs, 2)
        time.sleep(0.25)                                  # one more diagnostics period
        _check_alive(proc, target)
        ev['final_status_t'], ev['final_status'] = rig_statuses(cmd.seen)[-1]
        ev['final_statistics_t'], ev['final_statistics'] = cmd.seen.statistics[-1]
        ev['final_backend'] = cmd.seen.backend[-1][1] if cmd.seen.backend else {}
    finally:
        cmd.policy = lambda k: []
        rc = proc.stop()
        trc = target.stop() if target is not None else None
        if tap is not None:
            tap.close()
            ev['injected'] = dict(tap.injected)
        cmd.close()
        probe.stop()
    ev['target_rc'] = trc
    ev['load'] = ', '.join(f'{x:.2f}' for x in os.getloadavg())
    return Run(rig, 'lockstep', cmd.seen, ev, rc, proc.text(),
               target.text() if target is not None else '',
               host_gaps=stolen_gaps(probe.records()), host_records=probe.records(),
               host_policies=probe.policies())


# ------------------------------------------------------------------------ realtime session
def run_realtime(rig: str, tmp: Path) -> Run:
    """The realtime script with the recorder (see the module docstring)."""
    domain = DOMAIN[(rig, 'realtime')]
    probe = start_host_probe(tmp)
    cmd = Commander(domain)
    cmd.host_probe = probe
    ev: Dict[str, Any] = {}
    bag = tmp / 'bag'
    rec = Proc('recorder', [str(BIN / 'recorder'), '--ros-args', '-p', f'output:={bag}',
                            '-p', f'label:=conformance_{rig}'], ros_env(domain), tmp)
    proc, target, _ = _start_rig(rig, 'realtime', tmp, {
        'limits.tension_difference_max_n': RT_TENSION_DIFF_LIMIT_N,
        # the first samples lock-step (the rig node's start-up aid), then the 1 kHz tick
        'realtime_warmup_samples': RT_WARMUP_SAMPLES,
        # the recorder and the commander both subscribe to the measurement
        'start.measurement_subscribers': 2,
        # and sample 0 waits for rig/start: called once the recorder matched every topic the
        # checks read from the bag (before, it once matched the commands after sample 0)
        'start.hold': True})
    try:
        mode = {'m': 'normal'}

        def policy(k: int) -> List[Tuple[float, float]]:
            if mode['m'] == 'silent':
                return []
            if mode['m'] == 'drive':
                return [RT_DRIVE_V]
            return [normal_v(k)]

        cmd.policy = policy
        bad = {'sent': False}

        def bad_at(k: int) -> bool:
            # once, at the first sample from RT_BAD_AT on
            if bad['sent'] or k < RT_BAD_AT:
                return False
            bad['sent'] = True
            return True

        cmd.bad_at = bad_at
        procs = [p for p in (proc, target, rec) if p is not None]
        topics = [t if t.startswith('/') else f'{NS}/{t}' for t in
                  (c.name for c in (RIG_MEASUREMENT, RIG_APPLIED, VALVE_COMMAND, contract.CLOCK))]
        cmd.wait_for(lambda: not cmd.recorder_unmatched(topics), 60.0,
                     'the recorder matching ' + ', '.join(topics), procs, 0)
        ev['scheduling'] = '; '.join((
            realtime_scheduling([p.p.pid for p in (proc, target) if p is not None],
                                priority=RT_PRIORITY_RIG),
            realtime_scheduling([os.getpid()])))
        ev['start'] = cmd.call('start')
        cmd.wait_for(lambda: cmd.last_k() >= RT_SILENT_AT, 60.0, f'sample {RT_SILENT_AT}',
                     procs, 0)
        # the burst went out and 100 samples since, before the silence: what follows the burst
        # is normal commands only
        cmd.wait_for(lambda: bool(cmd.seen.bad_sent)
                     and cmd.last_k() >= cmd.seen.bad_sent[0][1] + 100, 30.0,
                     '100 samples after the bad-input burst', procs, 0)
        ev['graph'] = _graph_snapshot(cmd)
        ev['k_silent'] = cmd.last_k()
        mode['m'] = 'silent'
        ev['silent_t'] = time.monotonic()
        cmd.wait_for(lambda: cmd.safe_since(ev['silent_t']), 5.0,
                     'the realtime watchdog safe state', procs, 0)
        time.sleep(0.2)                                   # the rig keeps ticking at 0 V
        ev['watchdog_status'] = rig_statuses(cmd.seen)[-1][1]
        mode['m'] = 'normal'
        ev['reset'] = cmd.call('reset')
        ev['reset_t'] = time.monotonic()
        time.sleep(0.2)
        mode['m'] = 'drive'
        ev['drive_t'] = time.monotonic()

        def limit_status() -> List[Any]:
            return [st for t, st in rig_statuses(cmd.seen) if t > ev['drive_t']
                    and status_values(st).get('fault_kind') == 'limit']

        cmd.wait_for(lambda: limit_status(), 10.0,
                     'a limit fault under the differential drive', procs, 1)
        time.sleep(0.3)
        ev['limit_status'] = limit_status()[-1]
        mode['m'] = 'normal'
        _check_alive(proc, target)
        # The recorder runs at the default policy: on a loaded machine it can lag the rig by
        # more than the drive lasted, and what it has not taken when it is stopped is lost.
        n_y, y_topic = len(cmd.seen.y), f'{NS}/{RIG_MEASUREMENT.name}'
        t_end = time.monotonic() + RECORDER_CATCH_UP_S
        while cmd.recorder_received(y_topic) < n_y and time.monotonic() < t_end:
            time.sleep(0.05)
    finally:
        cmd.policy = lambda k: []
        rc = proc.stop()
        trc = target.stop() if target is not None else None
        ev['recorder_rc'] = rec.stop()
        cmd.close()
        realtime_scheduling([os.getpid()], on=False)
        probe.stop()
    ev['target_rc'] = trc
    ev['load'] = ', '.join(f'{x:.2f}' for x in os.getloadavg())
    return Run(rig, 'realtime', cmd.seen, ev, rc, proc.text(),
               target.text() if target is not None else '', bag=bag,
               host_gaps=stolen_gaps(probe.records()), host_records=probe.records(),
               host_policies=probe.policies())


def read_bag(bag: Path) -> Dict[str, List[Tuple[int, Any]]]:
    """Return ``{topic: [(log_time_ns, msg), ...]}`` of a bag, read with rosbags' AnyReader."""
    from rosbags.highlevel import AnyReader

    out: Dict[str, List[Tuple[int, Any]]] = {}
    with AnyReader([bag]) as reader:
        for conn, t_ns, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t_ns, reader.deserialize(raw, conn.msgtype)))
        out['__types__'] = [(c.topic, c.msgtype) for c in reader.connections]  # type: ignore
    return out
