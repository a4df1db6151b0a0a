"""The ``recorder`` node: every contract topic into a rosbag2 MCAP bag (script ``recorder``).

Subscribes to each topic of :data:`hoist_msgs_py.contract.ALL_TOPICS` (relative names in the
node's namespace, ``/clock`` and ``/diagnostics`` absolute) with ``raw=True`` and hands the
serialized bytes to :class:`hoist_bags.bag_writer.BagWriter`, which writes them unchanged.
They are handed over a sample at a time: a callback only keeps the message, and the batch goes
to the writer once the sample's valve command has come (the command is out by then), every
``FLUSH_PERIOD_S`` (50 ms) of wall time and at the end, so the bag's writes never stand
between a measurement and its command. A ``kill -9`` loses that batch as well as the writer's
open chunk.
SIGINT and SIGTERM close the bag cleanly (summary, index, ``metadata.yaml``); the message counts
per topic are logged then and published on ``/diagnostics`` while recording, with the number of
publishers each recording subscription has matched (``publishers <topic>``) and the topics
with none (``unmatched``). The match counts go typed to programs on ``recorder/matched``
(:data:`hoist_msgs_py.contract.RECORDER_MATCHED`, latched): the graph runner starts the rig
once nothing it must record is unmatched (:func:`hoist_experiments.graph.run_one`). Both are
published at once whenever a match count changes, the status also every
``diagnostics_period_s``.

Live view (``live_view.port`` >= 0; off by default): the recorder also serves the topics it
records on a Foxglove WebSocket server (:class:`hoist_bags.live_view.LiveViewServer`, the
channels, schemas and log times of the ``live_view`` node), handing each message's bytes to the
server right after the bag writer. This is the live view of ``hoist-experiment --live-view``:
the recorder already receives every message, so a client costs the graph no extra delivery
(a separate viewer process is one more reader of every topic, paid by each publisher on the
rig's thread: docs/live-view.md). A message is copied to the server only while some client is
subscribed to its channel, and at most ``live_view.max_rate_hz`` (100) a second per topic;
the server drops the oldest messages of a slow client and never
waits for a socket, and a failure of the server is logged once and ends the live view, never
the recording.

Example::

    recorder --ros-args -r __ns:=/hoist -p output:=bags/run1 -p label:=mdobc
"""

from __future__ import annotations

import importlib
import sys
import time
from datetime import datetime
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from hoist_bags.bag_writer import BagWriteError, BagWriter, WriterParams
from hoist_msgs_py import contract
from hoist_msgs_py.contract import (ALL_TOPICS, DEFAULT_NAMESPACE, DIAGNOSTICS, FUTURE_LIMIT_S,
                                    RECORDER_MATCHED, RECORDER_RECEIVED, Topic)
from hoist_msgs_py.cdr import cdr_stamp_ns
from hoist_msgs_py.node_runtime import (ParameterRuleError, StatusSlot, declare,
                                        diagnostic_array, finite_rule, run_node, status)
from hoist_msgs_py.contract import ns_to_sample, status_name
from hoist_bags.live_view import (LiveViewServer, declare_server_parameters, live_channels,
                                  port_rule)
from hoist_msgs_py.ros_qos import qos_profile

#: Subscriber-side history depth of every topic: slack if the recorder is briefly late.
RECORDER_DEPTH = 1000
#: Longest a received message waits in the recorder's batch, s of wall time (the batch is
#: written once the sample's command has been received, or at this period).
FLUSH_PERIOD_S = 0.05
#: Messages after which the batch is written whatever else (a graph without a controller).
BATCH_MAX = 64
#: How often the recorder looks at its subscriptions' match counts, s (a change is published).
MATCH_POLL_S = 0.1


def live_port_rule(value: Any) -> Optional[str]:
    """Rule of ``live_view.port``: -1 (no live view) or a port in 0..65535; None if valid."""
    if value == -1 and not isinstance(value, bool):
        return None
    broken = port_rule(value)
    return None if broken is None else f'must be -1 (no live view) or {broken[len("must be "):]}'


def message_class(msg_type: str) -> type:
    """Return the rclpy message class of ``pkg/msg/Type``."""
    pkg, _, name = msg_type.split('/')
    return getattr(importlib.import_module(f'{pkg}.msg'), name)


def default_output(label: str = '') -> Path:
    """Return ``bags/<label_>YYYYmmdd-HHMMSS`` (relative to the working directory)."""
    stamp = datetime.now().strftime('%Y%m%d-%H%M%S')
    return Path('bags') / (f'{label}_{stamp}' if label else stamp)


class Recorder(Node):
    """Record the contract topics of one graph namespace into a bag."""

    def __init__(self, **kwargs: Any) -> None:
        kwargs.setdefault('namespace', DEFAULT_NAMESPACE)
        super().__init__('recorder', **kwargs)
        p_out = declare(self, 'output', '', 'Bag directory to create; empty: '
                        'bags/<label_>YYYYmmdd-HHMMSS. An existing non-empty directory is '
                        'refused.', read_only=True)
        p_label = declare(self, 'label', '', 'Run label (e.g. the controller name) in metadata '
                          'custom_data; empty: the bag directory name.', read_only=True)
        p_topics = declare(self, 'topics', [t.name for t in ALL_TOPICS],
                           'Contract topics to record (names as in contract.py).',
                           read_only=True)
        # The rules of the chunk and buffer parameters are WriterParams' (one place).
        p_span = declare(self, 'chunk_span_s', 0.1, 'Close and flush an MCAP chunk every this '
                         'much sample time, s (> 0): bounds what kill -9 loses.',
                         constraints='> 0', read_only=True)
        p_bytes = declare(self, 'chunk_bytes', 512 * 1024, 'Close an MCAP chunk once it holds '
                          'this many bytes (>= 4096).', constraints='>= 4096', read_only=True)
        p_horizon = declare(self, 'reorder_horizon_s', 0.5, 'Until every sample topic has been '
                            'seen, release buffered messages this much sample time behind the '
                            'newest, s (>= 0).', constraints='>= 0', read_only=True)
        p_stall = declare(self, 'stall_timeout_s', 1.0, 'Wall seconds after which a silent '
                          'sample topic stops holding the reorder buffer back (> 0).',
                          constraints='> 0', read_only=True)
        p_diag = declare(self, 'diagnostics_period_s', 1.0, 'Publish the message counts on '
                         '/diagnostics every this many wall seconds (0: never). The recorder '
                         'does not record its own status.', rule=finite_rule('nonnegative'),
                         read_only=True)
        p_meta = declare(self, 'metadata', [''], 'Extra custom_data entries, "key=value" '
                         'strings.', read_only=True)
        p_live = declare(self, 'live_view.port', -1, 'Serve the recorded topics live to '
                         'Foxglove on ws://HOST:PORT (-1: no live view; 0: any free port, '
                         'logged)', rule=live_port_rule, constraints='-1 or 0..65535',
                         read_only=True)
        live_args = declare_server_parameters(self, 'live_view.')

        known = {t.name: t for t in ALL_TOPICS}
        bad = [n for n in p_topics if n not in known]
        if bad or not p_topics:
            raise ParameterRuleError(f'parameter topics: unknown {bad or "(empty list)"}; the '
                                     f'contract topics are {", ".join(known)}')
        custom: Dict[str, str] = {}
        for item in p_meta:
            if not item:
                continue
            key, sep, value = item.partition('=')
            if not sep or not key:
                raise ParameterRuleError(f'parameter metadata: {item!r} is not "key=value"')
            custom[key] = value
        try:
            params = WriterParams(chunk_span_s=float(p_span), chunk_bytes=int(p_bytes),
                                  reorder_horizon_s=float(p_horizon),
                                  stall_timeout_s=float(p_stall))
        except BagWriteError as err:
            raise ParameterRuleError(f'parameter {err}') from None
        output = Path(p_out) if p_out else default_output(p_label)
        self._topics: List[Topic] = [known[n] for n in p_topics]
        try:        # an output that exists or cannot be made: a refused parameter
            self.writer = BagWriter(output, namespace=self.get_namespace(),
                                    topics=self._topics, label=p_label or None,
                                    custom_data=custom, params=params)
        except BagWriteError as err:
            raise ParameterRuleError(str(err)) from None
        self.live: Optional[LiveViewServer] = None
        if p_live >= 0:
            self.live = LiveViewServer(live_channels(self.get_namespace(), list(p_topics)),
                                       port=int(p_live), name='hoist recorder live view',
                                       **live_args).start()
        try:
            self.writer.open()
        except BagWriteError as err:
            self._stop_live()
            raise ParameterRuleError(str(err)) from None
        except BaseException:
            self._stop_live()
            raise
        self._fqn = self.get_fully_qualified_name()
        self._fqn_bytes = self._fqn.encode()
        self._bad_stamps_said = 0
        self._t0 = time.monotonic()
        self._batch: List[Tuple[Topic, bytes]] = []
        self._status_slot: Optional[StatusSlot] = None
        self._subs = {topic.name: self.create_subscription(
            message_class(topic.msg_type), self.writer.resolved[topic],
            self._make_callback(topic), qos_profile(topic.qos, RECORDER_DEPTH), raw=True)
            for topic in self._topics}
        self._diag_pub = None
        self._matched: Dict[str, int] = {}
        from sensor_msgs.msg import JointState
        self._matched_msg = JointState
        self._matched_pub = self.create_publisher(JointState, RECORDER_MATCHED.name,
                                                  qos_profile(RECORDER_MATCHED.qos))
        self._received_pub = self.create_publisher(JointState, RECORDER_RECEIVED.name,
                                                   qos_profile(RECORDER_RECEIVED.qos))
        # Wall-clock timers: with use_sim_time the node's clock stands still until the rig
        # publishes /clock, and the graph runner waits for the status before it lets the rig
        # start.
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(FLUSH_PERIOD_S, self.flush, clock=steady)
        self.create_timer(MATCH_POLL_S, self._on_match_poll, clock=steady)
        if p_diag > 0:
            from diagnostic_msgs.msg import DiagnosticArray
            self._diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS.name,
                                                   qos_profile(DIAGNOSTICS.qos))
            # The periodic status goes out right after a sample's command has been recorded
            # (node_runtime.StatusSlot), not between a measurement and its command.
            self._status_slot = StatusSlot(self._publish_status)
            self.create_timer(float(p_diag), self._status_slot.due, clock=steady)
        self.get_logger().info(f'recording {len(self._topics)} topics of '
                               f'{self.get_namespace()} to {self.writer.path}'
                               + (f'; live view on {self.live.url}' if self.live else ''))

    def _make_callback(self, topic: Topic):
        # Messages wait in a batch until the sample's command has been recorded (the command
        # is out then) or a flush timer fires: the bag's writes stay out of the way between a
        # measurement and its command.
        append = self._batch.append
        if topic is contract.VALVE_COMMAND:
            def on_command(data: bytes) -> None:
                append((topic, data))
                self.flush()
                if self._status_slot is not None and len(data) >= 12:
                    self._status_slot.after_output(ns_to_sample(cdr_stamp_ns(data)))
            return on_command

        def on_message(data: bytes) -> None:
            append((topic, data))
            if len(self._batch) >= BATCH_MAX:
                self.flush()
        return on_message

    def flush(self) -> None:
        """Write the batch of received messages to the bag (and hand them to the live view)."""
        batch = self._batch[:]
        self._batch.clear()
        self.writer.write_many([(t, d) for t, d in batch
                                if t is not DIAGNOSTICS or not self._is_own_status(d)])
        if self.live is not None:
            for topic, data in batch:
                self._to_live(self.writer.resolved[topic], data)

    def _to_live(self, resolved: str, data: bytes) -> None:
        """Hand one message to the live view; a failure ends the live view, not the node."""
        try:
            self.live.log(resolved, data)
        except Exception as exc:  # noqa: BLE001 - the recording must go on whatever happens
            self.get_logger().error(f'live view stopped: {exc!r} (the recording goes on)')
            self._stop_live()

    def _stop_live(self) -> None:
        live, self.live = self.live, None
        if live is not None:
            try:
                live.stop()
            except Exception as exc:  # noqa: BLE001 - stopping must not end the recording
                rclpy.logging.get_logger(self.get_name()).warning(
                    f'live view did not stop cleanly: {exc!r}')

    def _is_own_status(self, data: bytes) -> bool:
        # Its own status carries the node's full name as hardware_id; the other nodes'
        # statuses are recorded without deserializing them.
        if self._fqn_bytes not in data:
            return False
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.serialization import deserialize_message
        try:
            msg = deserialize_message(data, DiagnosticArray)
        except Exception:  # noqa: BLE001 - a malformed message is recorded as received
            return False
        own = status_name(self.get_name(), contract.RECORDER_STATUS.task)
        return bool(msg.status) and all(s.name == own and s.hardware_id == self._fqn
                                        for s in msg.status)

    def matched_publishers(self) -> Dict[str, int]:
        """Return the publishers each recording subscription has matched, by resolved topic."""
        return {self.writer.resolved[t]: self._subs[t.name].get_publisher_count()
                for t in self._topics}

    def _on_match_poll(self) -> None:
        matched = self.matched_publishers()
        if matched != self._matched:
            self._matched = matched
            self._publish_matched(matched)
            if self._diag_pub is not None:
                self._publish_status()

    def _publish_matched(self, matched: Dict[str, int]) -> None:
        """Publish ``RECORDER_MATCHED``: each recorded topic and its matched publishers."""
        self._publish_counts(self._matched_pub, matched)

    def _publish_counts(self, pub: Any, counts: Dict[str, int]) -> None:
        msg = self._matched_msg()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.name = list(counts)
        msg.position = [float(n) for n in counts.values()]
        pub.publish(msg)

    def status_values(self) -> Dict[str, str]:
        """Return the counts (received, written, matched publishers per topic), writer state."""
        matched = self.matched_publishers()
        values = {f'publishers {name}': str(n) for name, n in matched.items()}
        values['unmatched'] = ','.join(name for name, n in matched.items() if n == 0)
        values.update({f'received {self.writer.resolved[t]}': str(self.writer.received[t.name])
                       for t in self._topics})
        values.update({f'written {self.writer.resolved[t]}': str(self.writer.written[t.name])
                       for t in self._topics})
        values.update({f'bad stamp {self.writer.resolved[t]}': str(self.writer.relogged[t.name])
                       for t in self._topics if self.writer.relogged[t.name]})
        values['buffered'] = str(self.writer.buffered)
        values['chunks'] = str(self.writer.chunks_closed)
        values['bag'] = str(self.writer.path)
        if self.live is not None:
            values.update({f'live view {k}': v for k, v in self.live.status_values().items()})
        return values

    def _publish_status(self) -> None:
        bad = sum(self.writer.relogged.values())
        if bad > self._bad_stamps_said:
            self._bad_stamps_said = bad
            self.get_logger().warning(
                f'{bad} messages with a bad stamp (negative, or more than {FUTURE_LIMIT_S:g} s '
                'ahead of the newest sample) so far: recorded unchanged, at the newest sample '
                'time', throttle_duration_sec=1.0)
        self._publish_counts(self._received_pub, {
            self.writer.resolved[t]: self.writer.received[t.name] for t in self._topics})
        st = status(self.get_name(), contract.RECORDER_STATUS.task, 'ok',
                    f'recording to {self.writer.path}', self.status_values(),
                    hardware_id=self._fqn)      # which recorder: the names carry no namespace
        self._diag_pub.publish(diagnostic_array(self.get_clock().now().nanoseconds, [st]))

    def destroy_node(self) -> None:
        """Stop the live view, close the bag (summary, index, metadata.yaml), log the counts."""
        if self.writer.is_open:
            self.flush()
        self._stop_live()
        if self.writer.is_open:
            self.writer.close()
            # The context may already be shut down (SIGINT/SIGTERM): log without rosout.
            rclpy.logging.get_logger(self.get_name()).info(
                f'closed {self.writer.path} after {time.monotonic() - self._t0:.1f} s:\n'
                f'{self.writer.summary()}')
        super().destroy_node()


def main(args: Optional[List[str]] = None) -> int:
    """Run the recorder until SIGINT or SIGTERM, then close the bag (the node runtime's idiom).

    A bad parameter or an output that exists already: ``recorder: <why>`` on stderr, exit 2.
    """
    return run_node('recorder', Recorder, args,
                    refuse=(ParameterRuleError,))


if __name__ == '__main__':
    sys.exit(main())
