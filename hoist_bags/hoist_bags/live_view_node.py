"""The ``live_view`` node: the graph's contract topics live in Foxglove (script ``live_view``).

Serves every contract topic of its namespace (the sample streams, ``/clock``,
``/diagnostics``) on a Foxglove WebSocket server, ``ws://127.0.0.1:8765`` by default, as the
raw CDR bytes it receives (:mod:`hoist_bags.live_view` holds the channels, schemas, log
times and the server). It subscribes to a ROS topic (``raw=True``, the contract QoS) only
while a Foxglove client is subscribed to its channel, so an idle live view costs the graph
nothing; a dead or slow client loses only its own old messages. As a process of its own it is
one more reader of every topic it serves, which each publisher pays for on its own thread:
beside a running rig prefer the recorder's live view (``live_view.port`` of the recorder,
``hoist-experiment --live-view``; docs/live-view.md). This node is for a graph without a
recorder, or a viewer kept apart from the recording.

Example::

    live_view --ros-args -r __ns:=/hoist -p port:=8765

Parameters (read only): ``port`` (default 8765; 0 any free port), ``host`` (default
127.0.0.1; 0.0.0.0 serves every interface, see docs/live-view.md for the risk), ``topics``
(contract names, default all), ``backlog`` (data messages queued per client before the oldest
is dropped, default 1024), ``max_rate_hz`` (most messages a second per topic, default 100;
0 every message), ``on_demand`` (default true), ``diagnostics_period_s`` (default 1).
A bad value exits with status 2 and a message naming the parameter.
"""

from __future__ import annotations

import math
import sys
import time
from typing import Any, Dict, List, Optional, Sequence

from hoist_msgs_py import contract
from hoist_bags.live_view import (DEFAULT_PORT, LiveChannel, LiveViewServer,
                                  declare_server_parameters, live_channels, port_rule)
from hoist_msgs_py.contract import ALL_TOPICS, DEFAULT_NAMESPACE, DIAGNOSTICS, FUTURE_LIMIT_S
from hoist_msgs_py.node_runtime import (ParameterRuleError, declare, diagnostic_array,
                                        finite_rule, run_node, status, warn_unknown_overrides)

#: What ends the node at start with exit status 2 and a message naming the parameter.
REFUSED = (ParameterRuleError,)

#: Subscriber-side history depth of every topic (/clock's best-effort one too): slack for a
#: briefly late viewer, whose executor takes what DDS delivered in bursts.
LIVE_VIEW_DEPTH = 1000
#: How often the node applies the clients' subscribe/unsubscribe to its ROS subscriptions, s.
SYNC_PERIOD_S = 0.05


def make_node(**kwargs: Any) -> Any:
    """Build the :class:`LiveView` node (rclpy imported here: the module imports without it)."""
    from rclpy.node import Node

    from hoist_bags.recorder_node import message_class
    from hoist_msgs_py.ros_qos import qos_profile

    class LiveView(Node):
        """Serve the contract topics of the node's namespace to Foxglove clients."""

        def __init__(self) -> None:
            super().__init__('live_view', namespace=DEFAULT_NAMESPACE, **kwargs)
            port = declare(self, 'port', DEFAULT_PORT, 'TCP port of the WebSocket server '
                           '(0: any free port, logged)', rule=port_rule,
                           constraints='0..65535', read_only=True)
            names = declare(self, 'topics', [t.name for t in ALL_TOPICS],
                            'Contract topics to serve (names as in contract.py)',
                            read_only=True)
            server_args = declare_server_parameters(self)
            self.on_demand = declare(self, 'on_demand', True, 'Subscribe to a ROS topic only '
                                     'while a client is subscribed to its channel',
                                     read_only=True)
            period = declare(self, 'diagnostics_period_s', 1.0, 'Publish the status on '
                             '/diagnostics every this many wall seconds (0: never), s',
                             rule=finite_rule('nonnegative'), read_only=True)
            warn_unknown_overrides(self)
            channels = live_channels(self.get_namespace(), list(names))
            self.server = LiveViewServer(channels, port=int(port), **server_args).start()
            self._channels: Dict[str, LiveChannel] = {c.resolved: c for c in channels}
            self._subs: Dict[str, Any] = {}
            self._version = -1
            self._message_class = message_class
            self._qos = qos_profile
            if self.on_demand:
                self.create_timer(SYNC_PERIOD_S, self._sync)
            else:
                for resolved in self._channels:
                    self._subscribe(resolved)
            self._bad_stamps_said = 0
            self._bad_stamps_said_at = -math.inf
            # checked often, said at most once a second: the first line comes at once
            self.create_timer(0.1, self._say_bad_stamps)
            self._diag_pub = None
            if period > 0:
                from diagnostic_msgs.msg import DiagnosticArray
                self._diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS.name,
                                                       qos_profile(DIAGNOSTICS.qos))
                self.create_timer(float(period), self._publish_status)
            self.get_logger().info(f'serving {len(channels)} topics of {self.get_namespace()} '
                                   f'on {self.server.url}'
                                   f'{" (subscribed on demand)" if self.on_demand else ""}')

        def _subscribe(self, resolved: str) -> None:
            ch = self._channels[resolved]
            log = self.server.log

            def on_message(data: bytes) -> None:
                log(resolved, data)
            self._subs[resolved] = self.create_subscription(
                self._message_class(ch.topic.msg_type), resolved, on_message,
                self._qos(ch.topic.qos, LIVE_VIEW_DEPTH), raw=True)

        def _sync(self) -> None:
            """Follow the clients' subscriptions (runs in the executor, never in the SDK)."""
            subs = self.server.subscriptions
            if subs.version == self._version:
                return
            self._version = subs.version
            watched = subs.watched()
            for resolved in [r for r in self._subs if r not in watched]:
                self.destroy_subscription(self._subs.pop(resolved))
            for resolved in sorted(watched - set(self._subs)):
                if resolved in self._channels:
                    self._subscribe(resolved)

        def subscribed_topics(self) -> List[str]:
            """Return the ROS topics the node is subscribed to now."""
            return sorted(self._subs)

        def _say_bad_stamps(self) -> None:
            bad = self.server.clock.bad_stamps
            now = time.monotonic()
            if bad > self._bad_stamps_said and now - self._bad_stamps_said_at >= 1.0:
                self._bad_stamps_said, self._bad_stamps_said_at = bad, now
                self.get_logger().warning(
                    f'{bad} messages with a bad stamp (negative, or more than '
                    f'{FUTURE_LIMIT_S:g} s ahead of the newest sample) so far: served '
                    'unchanged, at the newest sample time')

        def _publish_status(self) -> None:
            values = self.server.status_values()
            values['subscribed'] = ' '.join(self.subscribed_topics())
            st = status(self.get_name(), contract.LIVE_VIEW_STATUS.task, 'ok',
                        f'serving on {self.server.url}', values, hardware_id=self.get_name())
            self._diag_pub.publish(diagnostic_array(self.get_clock().now().nanoseconds, [st]))

        def destroy_node(self) -> None:
            """Stop the WebSocket server, then destroy the node."""
            self.server.stop()
            super().destroy_node()

    return LiveView()


def main(args: Optional[Sequence[str]] = None) -> int:
    """Run ``live_view`` until SIGINT or SIGTERM (the node runtime's talker idiom)."""
    return run_node('live_view', make_node, args, refuse=REFUSED)


if __name__ == '__main__':
    sys.exit(main())
