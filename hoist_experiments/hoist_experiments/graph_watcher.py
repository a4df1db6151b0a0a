"""The graph runner's own node: graph introspection and the nodes' typed facts.

:class:`Watcher` joins the graph's domain and reads the latched fact topics (rig/statistics,
rig/error, recorder/matched); :func:`wait_connected` waits until the graph shows every link
(:func:`expected_links`), :func:`wait_recorder_then_start` until the recorder matched every
topic it records (:func:`recorded_topics`), then releases the rig (rig/start). Neither reads
``/diagnostics``: that is for people and monitors.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional, Sequence, Tuple

from hoist_experiments.graph_params import CONNECT_TIMEOUT_S
from hoist_experiments.graph_processes import NodeProcess, failure
from hoist_msgs_py import contract

__all__ = ['Watcher', 'expected_links', 'recorded_topics', 'wait_for', 'wait_connected',
           'wait_recorder_then_start']


@dataclass
class Watcher:
    """The runner's own rclpy node: graph introspection and the nodes' typed facts.

    It reads ``RIG_STATISTICS`` (:attr:`rig_statistics`, channel name to number), ``RIG_ERROR``
    (:attr:`rig_error`) and ``RECORDER_MATCHED`` (:attr:`recorder_matched`, resolved topic to
    matched publishers); all three are latched, so it has their newest values whenever it
    joins. It does not read ``/diagnostics``: that is for people and monitors.
    """

    domain_id: int
    namespace: str
    context: Any = None
    node: Any = None
    executor: Any = None
    rig_statistics: Dict[str, float] = field(default_factory=dict)
    rig_error: str = ''
    recorder_matched: Optional[Dict[str, int]] = None

    def __enter__(self) -> 'Watcher':
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from sensor_msgs.msg import JointState
        from std_msgs.msg import String

        from hoist_msgs_py.ros_qos import qos_profile

        self.context = Context()
        rclpy.init(context=self.context, domain_id=self.domain_id,
                   signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        self.node = rclpy.create_node('graph_runner', namespace=self.namespace,
                                      context=self.context, start_parameter_services=False)
        for topic, msg_type, callback in (
                (contract.RIG_STATISTICS, JointState, self._on_statistics),
                (contract.RIG_ERROR, String, self._on_error),
                (contract.RECORDER_MATCHED, JointState, self._on_matched)):
            self.node.create_subscription(msg_type, topic.name, callback,
                                          qos_profile(topic.qos))
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        return self

    def __exit__(self, *exc: Any) -> None:
        import rclpy
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)

    def _on_statistics(self, msg: Any) -> None:
        from hoist_msgs_py.records import RecordError, by_name
        try:
            self.rig_statistics = by_name(contract.RIG_STATISTICS, msg)
        except RecordError as exc:          # another rig's contract: say so, keep the last
            self.node.get_logger().warning(f'ignored a rig/statistics record: {exc}')

    def _on_error(self, msg: Any) -> None:
        self.rig_error = str(msg.data)

    def _on_matched(self, msg: Any) -> None:
        self.recorder_matched = {str(n): int(c) for n, c in zip(msg.name, msg.position)
                                 if math.isfinite(c)}

    def rig_fact(self, name: str, default: float = math.nan) -> float:
        """Return the newest ``RIG_STATISTICS`` value ``name`` (``default`` if none or NaN)."""
        value = self.rig_statistics.get(name, math.nan)
        return value if math.isfinite(value) else default

    def spin(self, seconds: float) -> None:
        """Process callbacks for about ``seconds``."""
        end = time.monotonic() + seconds
        while True:
            left = end - time.monotonic()
            if left <= 0:
                break
            self.executor.spin_once(timeout_sec=left)

    def unmatched_by_recorder(self, topics: Sequence[str]) -> List[str]:
        """Return which of ``topics`` (resolved) the recorder reports no publisher on yet."""
        matched = self.recorder_matched or {}
        return [t for t in topics if matched.get(t, 0) < 1]

    def call_trigger(self, service: str, timeout_s: float) -> Tuple[bool, str]:
        """Call a std_srvs/Trigger service of the graph; (False, why) if it did not answer."""
        from std_srvs.srv import Trigger
        client = self.node.create_client(Trigger, service)
        try:
            t_end = time.monotonic() + timeout_s
            while not client.service_is_ready():
                if time.monotonic() > t_end:
                    return False, f'service {service} not available within {timeout_s:g} s'
                self.spin(0.05)
            future = client.call_async(Trigger.Request())
            while not future.done():
                if time.monotonic() > t_end:
                    return False, f'service {service} did not answer within {timeout_s:g} s'
                self.executor.spin_once(timeout_sec=0.05)
            res = future.result()
            return bool(res.success), str(res.message)
        finally:
            self.node.destroy_client(client)

    def missing_links(self, expected: Sequence[Tuple[str, str, str]]) -> List[str]:
        """Return what of ``expected`` (kind, topic, node) the graph does not show yet."""
        missing = []
        for kind, topic, node in expected:
            if kind == 'pub':
                infos = self.node.get_publishers_info_by_topic(topic)
            else:
                infos = self.node.get_subscriptions_info_by_topic(topic)
            if not any(i.node_name == node for i in infos):
                missing.append(f'{node} has no {"publisher" if kind == "pub" else "subscription"}'
                               f' on {topic}')
        return missing


def expected_links(namespace: str) -> List[Tuple[str, str, str]]:
    """Return the (kind, topic, node) pairs a connected graph shows, rig excluded."""
    names = {t: n for n, t in contract.topics_by_name(namespace).items()}
    r = {t: names[t] for t in contract.ALL_TOPICS}
    links = [('sub', r[t], 'recorder') for t in contract.ALL_TOPICS]
    links += [('sub', r[contract.RIG_MEASUREMENT], n) for n in ('tdo', 'cdo', 'controller')]
    links += [('pub', r[contract.TDO_ESTIMATE], 'tdo'), ('pub', r[contract.CDO_ESTIMATE], 'cdo'),
              ('pub', r[contract.VALVE_COMMAND], 'controller')]
    return links


def recorded_topics(namespace: str) -> List[str]:
    """Return the resolved topics the recorder must have matched a publisher on before sample 0.

    Every sample topic (``RECORD_TOPICS``: the graph always runs both observers, so their
    estimates are recorded whichever controller runs) and ``/clock``; ``/diagnostics`` is the
    status, not the run.
    """
    names = {t: n for n, t in contract.topics_by_name(namespace).items()}
    return [names[t] for t in contract.RECORD_TOPICS + (contract.CLOCK,)]


def wait_for(watch: Watcher, procs: Sequence[NodeProcess], missing_now: Any,
             t_end: float) -> List[str]:
    """Spin until ``missing_now()`` returns nothing or ``t_end``; return what is still missing.

    Raises
    ------
    GraphError
        If a started node dies meanwhile.
    """
    missing: List[str] = ['(not checked yet)']
    while time.monotonic() < t_end:
        for p in procs:
            if p.popen.poll() is not None:
                raise failure(f'node {p.name!r} exited with code {p.popen.returncode} while '
                              'the graph was starting', p)
        missing = missing_now()
        if not missing:
            return []
        watch.spin(0.1)
    return missing


def wait_connected(watch: Watcher, procs: Sequence[NodeProcess], ns: str) -> None:
    """Wait until the started nodes show every expected link; raise on a death or time-out."""
    links = expected_links(ns)
    missing = wait_for(watch, procs, lambda: watch.missing_links(links),
                       time.monotonic() + CONNECT_TIMEOUT_S)
    if missing:
        culprit = next((p for p in procs if any(m.startswith(p.name + ' ') for m in missing)),
                       None)
        raise failure(f'the graph did not connect within {CONNECT_TIMEOUT_S:g} s: '
                      + '; '.join(missing), culprit)


def wait_recorder_then_start(watch: Watcher, procs: Sequence[NodeProcess], ns: str) -> None:
    """Wait until the recorder matched every topic it records, then release the rig.

    Raises
    ------
    GraphError
        If a node dies meanwhile, or the recorder has not matched every topic within
        ``CONNECT_TIMEOUT_S`` (the message names the unmatched topics), or rig/start fails.
    """
    topics = recorded_topics(ns)
    t_end = time.monotonic() + CONNECT_TIMEOUT_S
    unmatched = wait_for(watch, procs, lambda: watch.unmatched_by_recorder(topics), t_end)
    if unmatched:
        seen = ('nothing seen on recorder/matched' if watch.recorder_matched is None
                else 'as recorder/matched reports')
        raise failure(f'the recorder did not match a publisher within {CONNECT_TIMEOUT_S:g} '
                      f's on: {", ".join(unmatched)} ({seen})',
                      next((p for p in procs if p.name == 'recorder'), None))
    ok, message = watch.call_trigger(f'{ns}/{contract.START_SERVICE}',
                                     max(1.0, t_end - time.monotonic()))
    if not ok:
        raise failure(f'rig/start failed: {message}', procs[-1])
