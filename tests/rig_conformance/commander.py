"""The rig conformance suite's commander: a small rclpy node in the test process.

:class:`Commander` answers the rig's newest measurement with ``policy(k)`` (and, where
``bad_at(k)``, with :func:`bad_commands` first), records what it received and sent in
:class:`Seen` (on ``time.monotonic``), and waits for the script's conditions
(:meth:`Commander.wait_for`), failing at once on a safe state the script did not cause
(:class:`UnexpectedSafeState`, or :class:`HostStall` when the host probe saw the hypervisor
take the silence before it). It is not the project's controller, so the suite tests the rig
alone; nothing here spells a topic name: everything comes from the contract. The sessions
that drive it are in sessions.py, the fixtures in conftest.py.
"""

from __future__ import annotations

import gc
import math
import os
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

from hoist_msgs_py import contract  # noqa: E402
from hoist_msgs_py.contract import (DIAGNOSTICS, RIG_APPLIED, RIG_MEASUREMENT,  # noqa: E402
                                    VALVE_COMMAND)
from hoist_msgs_py.host_probe import Gap, HostProbe, overlap_s, stolen_gaps  # noqa: E402
from bad_input import BAD_KINDS as BAD_CLASS  # noqa: E402
from toolkit import SpinThread  # noqa: E402
from bad_input import RIG_COUNTER, bad_messages, refused_kinds  # noqa: E402


NS = contract.DEFAULT_NAMESPACE
#: Niceness of the processes under test and of the commander's thread (best effort).
PRIORITY_NICE = -5
#: A realtime watchdog trip that follows a standstill of the loop of this range, s (no
#: measurement received by the commander, which takes each at once, for at least the first
#: and at most the second) may be the host's (:class:`HostStall`), if the host probe saw the
#: hypervisor take it: this VM takes the CPU from a SCHED_RR thread for 8-36 ms under load,
#: once 100 ms (bench/hiccup.py, docs/timing.md). A blocked loop (a DDS call that waits 1 s)
#: fails at once.
HOST_STALL_S = (0.010, 0.500)
#: How much of such a silence the host probe's gaps need not cover, s: the rig's catch-up
#: and the hop after the host gave the CPU back (at most half the silence).
HOST_COVER_SLACK_S = 0.005


def normal_v(k: int) -> Tuple[float, float]:
    """Return the normal command of sample k: +-0.2 V alternating, zero mean.

    In real time a command that misses its tick leaves the one before applied twice: the
    tension difference drifts (in 1300 samples of +-0.5 V it once crossed 600 N), so the
    amplitude is small and the realtime session's limit well above the drift.
    """
    return (0.2, -0.2) if k % 2 == 0 else (-0.2, 0.2)


#: The bad commands of :func:`bad_commands`: kind -> the counter of the rig's status it
#: must raise by one: the refused kinds of the project's one table of bad records
#: (``tests/bad_input.py``; ``rejected_malformed``: the contract refused it before the safety
#: layer).
BAD_KINDS = {kind: RIG_COUNTER[BAD_CLASS[kind]] for kind in refused_kinds()}
#: Valve voltages of every bad command (no normal command carries them).
BAD_V = (0.25, -0.25)


def bad_commands(stamp_ns: int) -> List[Tuple[str, Any]]:
    """Return (kind, JointState) of every :data:`BAD_KINDS` command, for the sample stamped
    ``stamp_ns``: what a faulty client may publish on the valve command topic."""
    return bad_messages(VALVE_COMMAND, stamp_ns, BAD_V, list(BAD_KINDS))


class UnexpectedSafeState(AssertionError):
    """The rig went to the safe state where the script did not make it (the cause named)."""


class HostStall(UnexpectedSafeState):
    """An unexpected watchdog trip after the loop stood still for a host hiccup's time.

    The commander takes each measurement at once, so a gap in the measurements it received
    (:func:`loop_standstill`) of :data:`HOST_STALL_S` before the trip means the rig, or the
    commander, did not run. That alone cannot tell the host from the rig's own code: the trip
    is put on the host only if the host probe (:class:`HostProbe`, outside every process of
    the session) was off its CPU for the same stretch, all of it but
    :data:`HOST_COVER_SLACK_S`. A realtime session that ends so is run once more
    (:func:`_session`), at most :data:`MAX_RERUNS` per suite run; the re-run must pass, and
    every re-run is listed in the terminal summary.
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


def loop_standstill(receipts: Sequence[float], t_end: float, window_s: float = 0.1
                    ) -> Tuple[float, float]:
    """Return (start, end) of the longest gap between the measurement receipts that end in
    the ``window_s`` up to ``t_end`` (the last one to ``t_end`` included); (-inf, t_end) if
    none came."""
    before = [t for t in receipts if t <= t_end - window_s]
    times = before[-1:] + [t for t in receipts if t_end - window_s < t <= t_end] + [t_end]
    if len(times) < 2:
        return -math.inf, t_end
    return max(zip(times, times[1:]), key=lambda ab: ab[1] - ab[0])


def loop_standstill_s(receipts: Sequence[float], t_end: float, window_s: float = 0.1) -> float:
    """Return the length, s, of :func:`loop_standstill`; inf if no receipt came."""
    a, b = loop_standstill(receipts, t_end, window_s)
    return b - a


def host_covered(gaps: Sequence[Gap], t0: float, t1: float) -> bool:
    """Return whether the host probe's ``gaps`` cover the silence [t0, t1] (all of it but
    :data:`HOST_COVER_SLACK_S`, or half of it if shorter)."""
    return overlap_s(gaps, t0, t1) >= (t1 - t0) - min(HOST_COVER_SLACK_S, 0.5 * (t1 - t0))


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
    #: (wall, {resolved topic: count}) of recorder/matched and recorder/received.
    matched: List[Tuple[float, Dict[str, float]]] = field(default_factory=list)
    received: List[Tuple[float, Dict[str, float]]] = field(default_factory=list)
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
        #: The host probe of a realtime session: the witness of a host stall (wait_for).
        self.host_probe: Optional[HostProbe] = None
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
                            (contract.RECORDER_MATCHED, self.seen.matched),
                            (contract.RECORDER_RECEIVED, self.seen.received)):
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
        self._spinner = SpinThread(self.executor, PRIORITY_NICE)

    def busiest_threads(self, n: int = 4) -> str:
        """Return the ``n`` threads of this process that used the most CPU since it began."""
        now = thread_cpu_s()
        cpu0 = getattr(self, '_cpu0', {})
        used = sorted(((cpu - cpu0.get(tid, (name, 0.0))[1], name, tid)
                       for tid, (name, cpu) in now.items()), reverse=True)[:n]
        py = {t.native_id: t.name for t in threading.enumerate()}
        return ', '.join(f'{py.get(tid, name)} ({tid}) {cpu:.2f} s' for cpu, name, tid in used)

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
                 procs: Sequence[Any] = (), expected: int = 0) -> None:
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
                g0, g1 = loop_standstill([r[0] for r in self.seen.y], t_start)
                gap = g1 - g0
                probe = getattr(self, 'host_probe', None)
                records = probe.records() if probe is not None else []
                gaps = stolen_gaps(records)
                off = overlap_s([r[:2] for r in records], g0, g1)
                seen = ('no host probe ran' if probe is None else
                        f'the host probe was off its CPU for {off * 1e3:.1f} ms of it, '
                        f"{overlap_s(gaps, g0, g1) * 1e3:.1f} ms by the hypervisor's steal "
                        f'time ({"; ".join(probe.policies())})')
                if 'watchdog' in cause and HOST_STALL_S[0] <= gap <= HOST_STALL_S[1] \
                        and host_covered(gaps, g0, g1):
                    raise HostStall(f'{text}; before it the commander received no measurement '
                                    f'for {gap * 1e3:.1f} ms (it takes each at once) and '
                                    f'{seen}: the host stood still (the busiest threads of '
                                    f"the commander's process: {self.busiest_threads()})")
                raise UnexpectedSafeState(f'{text}; the longest gap between the measurements '
                                          f'the commander received before it: '
                                          f'{gap * 1e3:.1f} ms, {seen}; the busiest threads '
                                          f"of the commander's process: "
                                          f'{self.busiest_threads()}')
            time.sleep(0.005)

    def fault_cause(self, after_t: float, procs: Sequence[Any] = ()) -> str:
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

    def recorder_received(self, topic: str) -> int:
        """Return how many ``topic`` messages the recorder has received (recorder/received;
        -1 before its first count)."""
        received = self.seen.received[-1][1] if self.seen.received else {}
        return int(received.get(topic, -1))

    def last_k(self) -> int:
        return self.seen.y[-1][1] if self.seen.y else -1

    def safe_applied(self, after: float = -math.inf) -> List[Tuple[float, int, np.ndarray]]:
        i = RIG_APPLIED.index('safe_state')
        return [a for a in self.seen.applied if a[2][i] == 1.0 and a[0] > after]

    def close(self) -> None:
        import rclpy
        self._spinner.stop()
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
