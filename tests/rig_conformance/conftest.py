"""Fixtures of the rig conformance suite: a rig process, an in-test commander, a recorder.

Every check runs against both rigs of :data:`RIGS`:

- ``rig_sim``: the simulated rig process;
- ``rig_driver``: the real-rig driver process talking UDP to a ``fake_rig_target`` process
  (which injects one malformed datagram every :data:`INJECT_EVERY` measurements, so that the
  driver's rejection counters are exercised during every check).

Each rig is run through two scripted sessions, each one set of processes started once:

- :func:`lockstep_run` (``timing: lockstep``): normal commands, clamping (+-20 V), NaN and
  infinite commands, bad input (:func:`bad_commands`: a negative stamp, stamps 10 s, 28 h and
  2^31-1 s ahead, wrong names, wrong counts, empty messages, each before the normal command),
  a watchdog trip, a late command while latched, reset, e-stop, reset.
- :func:`realtime_run` (``timing: realtime``, with the ``recorder`` process writing a bag):
  1 kHz operation, one burst of the same bad input (the recorder must record or skip it and
  close a readable bag), a watchdog trip measured from the bag, reset, then a differential
  drive into the tension-difference limit.

The commander is a small rclpy node in the test process, not the project's controller, so the
suite tests the rig alone. Nothing here spells a topic name: everything comes from the contract.

The lock-step sessions run the rig's watchdog at :data:`LOCKSTEP_WATCHDOG_S` (250 ms), the
realtime ones at the 20 ms default, their processes under ``SCHED_RR`` once up where permitted
(:func:`realtime_scheduling`). A safe state the script did not cause fails the session at the
step that met it, with the rig's fault text (:class:`UnexpectedSafeState`), except one: a
realtime watchdog trip right after the loop stood still for a host hiccup's time
(:class:`HostStall`) runs the session once more, with a warning; every fault the
script causes it resets itself (the last, the limit fault, ends the session). Timing checks
take their figures from the outside: the bag's stamps name the samples, the commander's
receive times time them.
"""

from __future__ import annotations

import gc
import math
import os
import signal
import subprocess
import sys
import threading
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np
import pytest

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

from hoist_msgs_py import contract  # noqa: E402
from hoist_msgs_py.domains import DomainLeases  # noqa: E402
from hoist_msgs_py.contract import (DIAGNOSTICS, RIG_APPLIED, RIG_MEASUREMENT,  # noqa: E402
                                    VALVE_COMMAND)

RIGS = ('rig_sim', 'rig_driver')
#: ROS_DOMAIN_ID of each session, keyed (rig, timing): leased from the machine-wide allocator
#: at first use and held until the test process ends (hoist_msgs_py.domains).
DOMAIN = DomainLeases()
#: The fake target sends a malformed datagram before every INJECT_EVERY-th measurement.
INJECT_EVERY = 50
#: Scenario of every session: the packaged short scenario if it ships, else the paper rig
#: (the sessions are bounded by max_steps anyway).
SCENARIO_OVERRIDES = ''
BIN = Path(sys.executable).parent
#: ``HOIST_RIG_TARGET=host:port`` runs the rig_driver sessions against that target (a real-time
#: target in HIL or dry mode, see docs/real-rig.md) instead of starting fake_rig_target.
EXTERNAL_TARGET = os.environ.get('HOIST_RIG_TARGET', '').strip()
NS = contract.DEFAULT_NAMESPACE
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
#: Niceness of the processes under test and of the commander's thread (best effort).
PRIORITY_NICE = -5
#: SCHED_RR priorities of the realtime sessions' processes (best effort, see
#: realtime_scheduling): the rig (and its target) above the commander, so that on the one CPU
#: they share the rig's tick never waits for the commander's thread.
RT_PRIORITY_RIG = 20
RT_PRIORITY = 10
#: Keep the real-time threads on the last CPU (the others to the rest of the machine); off:
#: see realtime_scheduling.
ONE_RT_CPU = False
RT_DRIVE_V = (10.0, -10.0)
#: Tension-difference limit of the realtime session (N); the differential drive crosses it.
RT_TENSION_DIFF_LIMIT_N = 1200.0
#: A realtime watchdog trip that follows a standstill of the loop of this range, s (no
#: measurement received by the commander, which takes each at once, for at least the first
#: and at most the second) is the host's (:class:`HostStall`): this VM takes the CPU from a
#: SCHED_RR thread for 8-36 ms under load (bench/hiccup.py, docs/timing.md). Longer is no host
#: hiccup but a blocked loop (a DDS call that waits 1 s): that fails at once.
HOST_STALL_S = (0.010, 0.100)


def normal_v(k: int) -> Tuple[float, float]:
    """Return the normal command of sample k: +-0.2 V alternating, zero mean.

    In real time a command that misses its tick leaves the one before applied twice: the
    tension difference drifts (in 1300 samples of +-0.5 V it once crossed 600 N), so the
    amplitude is small and the realtime session's limit well above the drift.
    """
    return (0.2, -0.2) if k % 2 == 0 else (-0.2, 0.2)


#: The bad commands of :func:`bad_commands`: kind -> the counter of the rig's status it
#: must raise by one (``rejected_malformed``: the contract refused it before the safety layer).
BAD_KINDS = {
    'negative stamp (sec = -1)': 'stale',
    'stamped 10 s ahead': 'future',
    'stamped 28 h ahead': 'future',
    'stamped 2^31-1 s': 'future',
    'wrong channel names': 'rejected_malformed',
    'one value for two channels': 'rejected_malformed',
    'three channels': 'rejected_malformed',
    'empty message': 'rejected_malformed',
}


def bad_commands(stamp_ns: int) -> List[Tuple[str, Any]]:
    """Return (kind, JointState) of every :data:`BAD_KINDS` command, for the sample stamped
    ``stamp_ns``: what a faulty client may publish on the valve command topic."""
    from sensor_msgs.msg import JointState

    from hoist_msgs_py.records import to_msg

    def stamped(msg: Any, sec: int, nanosec: int = 0) -> Any:
        msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
        return msg

    u = (0.25, -0.25)
    out: List[Tuple[str, Any]] = [
        ('negative stamp (sec = -1)', stamped(to_msg(VALVE_COMMAND, 0, u), -1)),
        ('stamped 10 s ahead', to_msg(VALVE_COMMAND, stamp_ns + 10 * 10**9, u)),
        ('stamped 28 h ahead', to_msg(VALVE_COMMAND, stamp_ns + 28 * 3600 * 10**9, u)),
        ('stamped 2^31-1 s', stamped(to_msg(VALVE_COMMAND, 0, u), 2**31 - 1)),
    ]
    wrong = to_msg(VALVE_COMMAND, stamp_ns, u)
    wrong.name = ['valve_a', 'valve_b']
    one = to_msg(VALVE_COMMAND, stamp_ns, u)
    one.position = [0.25]
    three = to_msg(VALVE_COMMAND, stamp_ns, u)
    three.name = list(three.name) + ['valve_voltage_3']
    three.position = [0.25, -0.25, 0.25]
    empty = JointState()
    empty.header.stamp.sec, empty.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    out += [('wrong channel names', wrong), ('one value for two channels', one),
            ('three channels', three), ('empty message', empty)]
    assert [k for k, _ in out] == list(BAD_KINDS)
    return out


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


class UnexpectedSafeState(AssertionError):
    """The rig went to the safe state where the script did not make it (the cause named)."""


class HostStall(UnexpectedSafeState):
    """An unexpected watchdog trip after the loop stood still for a host hiccup's time.

    The commander takes each measurement at once, so a gap in the measurements it received
    (:func:`loop_standstill_s`) of :data:`HOST_STALL_S` before the trip means the rig, or the
    commander, did not run: the watchdog was right to trip, and the trip says nothing of the
    rig's code. A realtime session that ends so is run once more (:func:`_session`); the second
    must pass, and the first one's cause is reported as a warning.
    """


def thread_cpu_s(pid: str = 'self') -> Dict[int, Tuple[str, float]]:
    """Return ``{tid: (name, user + system CPU s)}`` of every thread of ``pid`` (``/proc``)."""
    out: Dict[int, Tuple[str, float]] = {}
    tick = os.sysconf('SC_CLK_TCK')
    try:
        tids = os.listdir(f'/proc/{pid}/task')
    except OSError:
        return out
    for tid in tids:
        try:
            with open(f'/proc/{pid}/task/{tid}/stat', encoding='ascii') as fh:
                text = fh.read()
        except OSError:
            continue
        name = text[text.index('(') + 1:text.rindex(')')]
        fields = text[text.rindex(')') + 2:].split()
        out[int(tid)] = (name, (int(fields[11]) + int(fields[12])) / tick)
    return out


def loop_standstill_s(receipts: Sequence[float], t_end: float, window_s: float = 0.1) -> float:
    """Return the longest gap, s, between the measurement receipts that end in the
    ``window_s`` up to ``t_end`` (the last one to ``t_end`` included); inf if none came."""
    before = [t for t in receipts if t <= t_end - window_s]
    times = before[-1:] + [t for t in receipts if t_end - window_s < t <= t_end] + [t_end]
    return max(b - a for a, b in zip(times, times[1:])) if len(times) > 1 else math.inf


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


# ----------------------------------------------------------------------------- commander
@dataclass
class Seen:
    """What the commander saw; wall times are ``time.monotonic()`` in the test process."""

    y: List[Tuple[float, int, np.ndarray]] = field(default_factory=list)
    applied: List[Tuple[float, int, np.ndarray]] = field(default_factory=list)
    clock_ns: List[int] = field(default_factory=list)
    diag: List[Tuple[float, Any]] = field(default_factory=list)
    #: The rig's typed facts: (wall, {channel: value}) of rig/statistics and rig/backend.
    statistics: List[Tuple[float, Dict[str, float]]] = field(default_factory=list)
    backend: List[Tuple[float, Dict[str, float]]] = field(default_factory=list)
    #: (wall, {resolved topic: publishers}) of recorder/matched.
    matched: List[Tuple[float, Dict[str, float]]] = field(default_factory=list)
    sent: List[Tuple[float, int, Tuple[float, float]]] = field(default_factory=list)
    #: (wall, sample answered, kind) of every bad command published (:func:`bad_commands`).
    bad_sent: List[Tuple[float, int, str]] = field(default_factory=list)
    malformed: List[str] = field(default_factory=list)


class Commander:
    """An rclpy node in the test process: answers the newest measurement with ``policy(k)``.

    ``policy(k)`` returns a list of commands (each two floats) to publish, stamped k, in
    order; an empty list leaves the sample unanswered. Measurements that queued up behind the
    one taken are taken with it and recorded, and only the newest is answered, as a controller
    does: answers to the older ones would reach the rig stale. (Once, on a quiet machine, the
    commander answered every measurement 21 samples late and later 114: the rig refused them
    as stale, rightly, and its watchdog tripped.)
    """

    def __init__(self, domain: int) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.context import Context
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState
        from std_srvs.srv import Trigger

        from hoist_msgs_py.ros_qos import qos_profile

        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node('conformance_commander', namespace=NS, context=self.ctx)
        self.seen = Seen()
        self.policy: Callable[[int], List[Tuple[float, float]]] = lambda k: [normal_v(k)]
        #: Which samples are answered with :func:`bad_commands` first.
        self.bad_at: Callable[[int], bool] = lambda k: False
        q = qos_profile(contract.SAMPLE_QOS)
        self.pub = self.node.create_publisher(JointState, VALVE_COMMAND.name, q)
        self._y_sub = self.node.create_subscription(JointState, RIG_MEASUREMENT.name,
                                                    self._on_y, q)
        self.node.create_subscription(JointState, RIG_APPLIED.name, self._on_applied, q)
        # best effort as the contract says, with history to spare for a late commander
        self.node.create_subscription(Clock, contract.CLOCK.name, self._on_clock,
                                      qos_profile(contract.CLOCK.qos, 1000))
        self.node.create_subscription(DiagnosticArray, DIAGNOSTICS.name, self._on_diag,
                                      qos_profile(DIAGNOSTICS.qos))
        for topic, into in ((contract.RIG_BACKEND, self.seen.backend),
                            (contract.RECORDER_MATCHED, self.seen.matched)):
            self.node.create_subscription(
                JointState, topic.name,
                lambda m, into=into: into.append((time.monotonic(),
                                                  dict(zip(m.name, m.position)))),
                qos_profile(topic.qos))
        self.node.create_subscription(JointState, contract.RIG_STATISTICS.name,
                                      self._on_statistics,
                                      qos_profile(contract.RIG_STATISTICS.qos))
        self.reset_client = self.node.create_client(Trigger, contract.RESET_FAULT_SERVICE)
        self.estop_client = self.node.create_client(Trigger, contract.ESTOP_SERVICE)
        self.start_client = self.node.create_client(Trigger, contract.START_SERVICE)
        self._trigger = Trigger
        from rclpy.experimental import EventsExecutor
        self.executor = EventsExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self._stop = threading.Event()
        # No collection pauses while it answers the rig: the objects so far are frozen, the
        # collector is off until close(). (A gen-2 pass over the earlier sessions' records is
        # the suspect of one 20 ms silence of the commander under SCHED_RR; not proven.)
        gc.freeze()
        gc.disable()
        # The script's thread too: it takes the GIL every few ms, and the executor's thread
        # waits for it whenever the scheduler preempts it holding the GIL.
        self._main_tid = threading.get_native_id()
        self._main_nice = os.getpriority(os.PRIO_PROCESS, self._main_tid)
        try:
            os.setpriority(os.PRIO_PROCESS, self._main_tid, PRIORITY_NICE)
        except OSError:
            pass
        self._cpu0 = thread_cpu_s()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def busiest_threads(self, n: int = 4) -> str:
        """Return the ``n`` threads of this process that used the most CPU since it began."""
        now = thread_cpu_s()
        cpu0 = getattr(self, '_cpu0', {})
        used = sorted(((cpu - cpu0.get(tid, (name, 0.0))[1], name, tid)
                       for tid, (name, cpu) in now.items()), reverse=True)[:n]
        py = {t.native_id: t.name for t in threading.enumerate()}
        return ', '.join(f'{py.get(tid, name)} ({tid}) {cpu:.2f} s' for cpu, name, tid in used)

    def _spin(self) -> None:
        try:                                   # this thread only (Linux: a thread is a task)
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), PRIORITY_NICE)
        except OSError:
            pass
        while not self._stop.is_set():
            try:
                self.executor.spin_once(timeout_sec=0.01)
            except Exception:  # noqa: BLE001 - context shut down under us
                if self._stop.is_set():
                    return
                raise

    def _queued_measurements(self) -> List[Any]:
        """Take the measurements that arrived behind the one being handled (oldest first)."""
        out = []
        with self._y_sub.handle:
            while True:
                taken = self._y_sub.handle.take_message(self._y_sub.msg_type, False)
                if taken is None:
                    return out
                out.append(taken[0])

    def _on_y(self, msg: Any) -> None:
        from hoist_msgs_py.records import RecordError, from_msg, to_msg
        now = time.monotonic()
        newest = None
        for m in [msg] + self._queued_measurements():
            try:
                stamp_ns, y = from_msg(RIG_MEASUREMENT, m)
            except RecordError as exc:
                self.seen.malformed.append(str(exc))
                continue
            k = contract.ns_to_sample(stamp_ns)
            self.seen.y.append((now, k, y))
            newest = stamp_ns, k
        if newest is None:
            return
        stamp_ns, k = newest
        if self.bad_at(k):
            for kind, bad in bad_commands(stamp_ns):
                self.pub.publish(bad)
                self.seen.bad_sent.append((time.monotonic(), k, kind))
        for u in self.policy(k):
            self.pub.publish(to_msg(VALVE_COMMAND, stamp_ns, u))
            self.seen.sent.append((time.monotonic(), k, tuple(u)))

    def _on_applied(self, msg: Any) -> None:
        from hoist_msgs_py.records import RecordError, from_msg
        now = time.monotonic()
        try:
            stamp_ns, a = from_msg(RIG_APPLIED, msg)
        except RecordError as exc:
            self.seen.malformed.append(str(exc))
            return
        self.seen.applied.append((now, contract.ns_to_sample(stamp_ns), a))

    def _on_clock(self, msg: Any) -> None:
        self.seen.clock_ns.append(msg.clock.sec * 1_000_000_000 + msg.clock.nanosec)

    def _on_diag(self, msg: Any) -> None:
        self.seen.diag.append((time.monotonic(), msg))

    def _on_statistics(self, msg: Any) -> None:
        from hoist_msgs_py.records import RecordError, by_name
        try:
            self.seen.statistics.append((time.monotonic(),
                                         by_name(contract.RIG_STATISTICS, msg)))
        except RecordError as exc:
            self.seen.malformed.append(str(exc))

    # ---- helpers for the script
    def call(self, which: str, timeout_s: float = 5.0) -> Any:
        """Call the reset, e-stop or start Trigger service; return the response."""
        client = {'reset': self.reset_client, 'estop': self.estop_client,
                  'start': self.start_client}[which]
        if not client.wait_for_service(timeout_sec=timeout_s):
            raise AssertionError(f'service {which} not available')
        fut = client.call_async(self._trigger.Request())
        t_end = time.monotonic() + timeout_s
        while not fut.done():
            if time.monotonic() > t_end:
                raise AssertionError(f'service {which} did not answer in {timeout_s} s')
            time.sleep(0.005)
        return fut.result()

    def wait_for(self, cond: Callable[[], bool], timeout_s: float, what: str,
                 procs: Sequence['Proc'] = (), expected: int = 0) -> None:
        """Wait until ``cond()``; fail early if a process died or the rig went safe unbidden.

        ``expected`` is how many safe-state episodes the script caused before this wait (one
        that satisfies ``cond`` is the one waited for). A further episode is an unexpected
        safe state: the wait fails, naming its cause (the rig's fault text from /diagnostics,
        else the fault line of its log, ``procs[0]``). Nothing is forgiven or reset here: a
        rig that faults at random does not pass.
        """
        t_end = time.monotonic() + timeout_s
        while not cond():
            if time.monotonic() > t_end:
                raise AssertionError(f'timed out after {timeout_s} s waiting for {what}'
                                     + ''.join(f'\n--- {p.name}:\n{p.text()[-3000:]}'
                                               for p in procs))
            for p in procs:
                if not p.alive():
                    raise AssertionError(f'{p.name} exited ({p.p.returncode}) while waiting '
                                         f'for {what}:\n{p.text()[-3000:]}')
            if self.safe_episodes() > expected:
                t_grace = time.monotonic() + 0.3   # its status may still be on its way
                while time.monotonic() < t_grace:
                    if cond():                     # the episode the script waited for
                        return
                    time.sleep(0.005)
                t_start, k = self.safe_episode_starts()[expected]
                sent = [s for s in self.seen.sent if s[0] < t_start]
                last = (f'; the commander sent its last command before it (stamped '
                        f'{sent[-1][1]}) {(t_start - sent[-1][0]) * 1e3:.1f} ms before it '
                        'received the 0 V record' if sent else '')
                cause = self.fault_cause(t_start, procs[:1])
                text = (f'unexpected safe state at sample {k} while waiting for {what} (load '
                        f'{os.getloadavg()[0]:.2f}): {cause}{last}')
                gap = loop_standstill_s([r[0] for r in self.seen.y], t_start)
                if 'watchdog' in cause and HOST_STALL_S[0] <= gap <= HOST_STALL_S[1]:
                    raise HostStall(f'{text}; before it the commander received no measurement '
                                    f'for {gap * 1e3:.1f} ms (it takes each at once): the '
                                    'loop stood still on this host (the busiest threads of '
                                    f"the commander's process: {self.busiest_threads()})")
                raise UnexpectedSafeState(f'{text}; the longest gap between the measurements '
                                          f'the commander received before it: '
                                          f'{gap * 1e3:.1f} ms; the busiest threads of the '
                                          f"commander's process: {self.busiest_threads()}")
            time.sleep(0.005)

    def fault_cause(self, after_t: float, procs: Sequence['Proc'] = ()) -> str:
        """Return the rig's fault text of a safe state that began at ``after_t``.

        From the first ERROR status with a ``fault_kind`` on /diagnostics received since, else
        the newest ``rig fault at sample`` line of the rig's log, else says neither has it.
        """
        for t, st in rig_statuses(self.seen):
            if t >= after_t - 0.05 and status_values(st).get('fault_kind'):
                return f'/diagnostics: {st.message}'
        for p in procs:
            lines = [ln for ln in p.text().splitlines() if 'rig fault at sample' in ln]
            if lines:
                return f'{p.name} log: {lines[-1].strip()}'
        return 'the rig published no fault text on /diagnostics and logged none'

    def safe_episode_starts(self) -> List[Tuple[float, int]]:
        """Return (receive time, sample) of each RIG_APPLIED going from safe_state 0 to 1.

        Incremental (the records scanned so far are remembered): the script's waits call it
        every few ms, under SCHED_RR in the realtime sessions, where a scan of every record
        each time cost the other processes on the machine their CPU.
        """
        i = RIG_APPLIED.index('safe_state')
        n, prev, out = getattr(self, '_episode_scan', (0, 0.0, []))
        applied = self.seen.applied
        end = len(applied)
        for t, k, a in applied[n:end]:
            if a[i] == 1.0 and prev != 1.0:
                out.append((t, k))
            prev = a[i]
        self._episode_scan = (end, prev, out)
        return list(out)

    def safe_since(self, after: float) -> bool:
        """Return whether a safe-state episode began after wall time ``after``."""
        return any(t > after for t, _ in self.safe_episode_starts())

    def safe_episodes(self) -> int:
        """Return how many times RIG_APPLIED went from safe_state 0 to 1."""
        return len(self.safe_episode_starts())

    def recorder_unmatched(self, topics: Sequence[str]) -> List[str]:
        """Return which of ``topics`` the recorder reports no publisher on (recorder/matched)."""
        matched = self.seen.matched[-1][1] if self.seen.matched else {}
        return [t for t in topics if matched.get(t, 0) < 1]

    def last_k(self) -> int:
        return self.seen.y[-1][1] if self.seen.y else -1

    def safe_applied(self, after: float = -math.inf) -> List[Tuple[float, int, np.ndarray]]:
        i = RIG_APPLIED.index('safe_state')
        return [a for a in self.seen.applied if a[2][i] == 1.0 and a[0] > after]

    def close(self) -> None:
        import rclpy
        self._stop.set()
        self._thread.join(2.0)
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)
        try:
            os.setpriority(os.PRIO_PROCESS, self._main_tid, self._main_nice)
        except OSError:
            pass
        gc.enable()
        gc.unfreeze()


def status_values(status: Any) -> Dict[str, str]:
    """Return what a status shows: its key-values, as text (for people: compare, not parse)."""
    return {kv.key: kv.value for kv in status.values}


def rig_statuses(seen: Seen, name: str = contract.RIG_STATUS.name) -> List[Tuple[float, Any]]:
    """Return (wall, DiagnosticStatus) of the rig's own status, in arrival order."""
    out = []
    for t, arr in seen.diag:
        for st in arr.status:
            if st.name == name:
                out.append((t, st))
    return out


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
               ) -> Tuple[Proc, Optional[Proc]]:
    domain = DOMAIN[(rig, timing)]
    target = None
    port = None
    if rig == 'rig_driver' and EXTERNAL_TARGET:
        port = int(EXTERNAL_TARGET.rpartition(':')[2])
    elif rig == 'rig_driver':
        target, port = start_target(tmp, domain)
    params = write_params(tmp / 'rig.yaml', rig_params(rig, timing, port, extra))
    proc = Proc(rig, [str(BIN / rig), '--ros-args', '--params-file', str(params)],
                ros_env(domain), tmp)
    return proc, target


def _check_alive(proc: Proc, target: Optional[Proc]) -> None:
    if not proc.alive():
        raise AssertionError(f'{proc.name} exited early ({proc.p.returncode}):\n{proc.text()}')
    if target is not None and not target.alive():
        raise AssertionError(f'target exited early:\n{target.text()}')


# ----------------------------------------------------------------------- lock-step session
def run_lockstep(rig: str, tmp: Path) -> Run:
    """The lock-step script (see the module docstring); returns what was seen."""
    domain = DOMAIN[(rig, 'lockstep')]
    cmd = Commander(domain)
    ev: Dict[str, Any] = {}
    proc, target = _start_rig(rig, 'lockstep', tmp, {'command_timeout_s': LOCKSTEP_WATCHDOG_S})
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
        cmd.close()
    ev['target_rc'] = trc
    ev['load'] = ', '.join(f'{x:.2f}' for x in os.getloadavg())
    return Run(rig, 'lockstep', cmd.seen, ev, rc, proc.text(),
               target.text() if target is not None else '')


# ------------------------------------------------------------------------ realtime session
def run_realtime(rig: str, tmp: Path) -> Run:
    """The realtime script with the recorder (see the module docstring)."""
    domain = DOMAIN[(rig, 'realtime')]
    cmd = Commander(domain)
    ev: Dict[str, Any] = {}
    bag = tmp / 'bag'
    rec = Proc('recorder', [str(BIN / 'recorder'), '--ros-args', '-p', f'output:={bag}',
                            '-p', f'label:=conformance_{rig}'], ros_env(domain), tmp)
    proc, target = _start_rig(rig, 'realtime', tmp, {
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
    finally:
        cmd.policy = lambda k: []
        rc = proc.stop()
        trc = target.stop() if target is not None else None
        ev['recorder_rc'] = rec.stop()
        cmd.close()
        realtime_scheduling([os.getpid()], on=False)
    ev['target_rc'] = trc
    ev['load'] = ', '.join(f'{x:.2f}' for x in os.getloadavg())
    return Run(rig, 'realtime', cmd.seen, ev, rc, proc.text(),
               target.text() if target is not None else '', bag=bag)


@pytest.fixture(scope='module', params=RIGS)
def rig(request: Any) -> str:
    return request.param


#: Each session runs once: its Run, or the AssertionError that ended it (re-raised for every
#: check that needs the session, never retried), except that a realtime session a host stall
#: ended (:class:`HostStall`) is run once more.
_CACHE: Dict[Tuple[str, str], Any] = {}


def _session(rig: str, timing: str, tmp_path_factory: Any) -> Run:
    key = (rig, timing)
    if key not in _CACHE:
        script = run_lockstep if timing == 'lockstep' else run_realtime
        for attempt in (1, 2):
            try:
                _CACHE[key] = script(rig, tmp_path_factory.mktemp(f'{rig}_{timing}'))
            except HostStall as exc:
                _CACHE[key] = exc
                if attempt == 1 and timing == 'realtime':
                    warnings.warn(f'the {timing} session of {rig} is run again: {exc}')
                    continue
            except AssertionError as exc:
                _CACHE[key] = exc
            break
    if isinstance(_CACHE[key], AssertionError):
        pytest.fail(f'the {timing} session of {rig} failed: {_CACHE[key]}', pytrace=False)
    return _CACHE[key]


@pytest.fixture(scope='module')
def lockstep_run(rig: str, tmp_path_factory: Any) -> Run:
    return _session(rig, 'lockstep', tmp_path_factory)


@pytest.fixture(scope='module')
def realtime_run(rig: str, tmp_path_factory: Any) -> Run:
    return _session(rig, 'realtime', tmp_path_factory)


def read_bag(bag: Path) -> Dict[str, List[Tuple[int, Any]]]:
    """Return ``{topic: [(log_time_ns, msg), ...]}`` of a bag, read with rosbags' AnyReader."""
    from rosbags.highlevel import AnyReader

    out: Dict[str, List[Tuple[int, Any]]] = {}
    with AnyReader([bag]) as reader:
        for conn, t_ns, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t_ns, reader.deserialize(raw, conn.msgtype)))
        out['__types__'] = [(c.topic, c.msgtype) for c in reader.connections]  # type: ignore
    return out
