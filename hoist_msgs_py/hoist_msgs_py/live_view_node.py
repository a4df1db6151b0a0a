"""The ``live_view`` node: the graph's contract topics live in Foxglove (script ``live_view``).

Serves every contract topic of its namespace (the sample streams, ``/clock``,
``/diagnostics``) on a Foxglove WebSocket server, ``ws://127.0.0.1:8765`` by default, as the
raw CDR bytes it receives (:mod:`hoist_msgs_py.live_view` holds the channels, schemas, log
times and the server). It subscribes to a ROS topic (``raw=True``, the contract QoS) only
while a Foxglove client is subscribed to its channel, so an idle live view costs the graph
nothing, and it is a node of its own, never part of the recorder: a viewer cannot slow or kill
the recording, and a dead or slow client loses only its own old messages.

Example::

    live_view --ros-args -r __ns:=/hoist -p port:=8765

Parameters (read only): ``port`` (default 8765; 0 any free port), ``host`` (default
127.0.0.1; 0.0.0.0 serves every interface, see docs/live-view.md for the risk), ``topics``
(contract names, default all), ``backlog`` (data messages queued per client before the oldest
is dropped, default 1024), ``on_demand`` (default true), ``diagnostics_period_s`` (default 1).
A bad value exits with status 2 and a message naming the parameter.
"""

from __future__ import annotations

import sys
from typing import Any, Callable, Dict, List, Optional, Sequence

from hoist_msgs_py import dds_transport
from hoist_msgs_py.contract import ALL_TOPICS, DEFAULT_NAMESPACE, DIAGNOSTICS
from hoist_msgs_py.live_view import (DEFAULT_BACKLOG, DEFAULT_HOST, DEFAULT_PORT, LiveChannel,
                                     LiveViewError, LiveViewServer, backlog_rule, host_rule,
                                     live_channels, port_rule)

#: Exit status of a refused parameter.
EXIT_BAD_PARAMETER = 2
#: Subscriber-side history depth of every topic (/clock's best-effort one too): slack for a
#: briefly late viewer, whose executor takes what DDS delivered in bursts.
LIVE_VIEW_DEPTH = 1000
#: How often the node applies the clients' subscribe/unsubscribe to its ROS subscriptions, s.
SYNC_PERIOD_S = 0.05


def _declare(node: Any, name: str, default: Any, description: str,
             rule: Optional[Callable[[Any], Optional[str]]] = None,
             constraints: str = '') -> Any:
    """Declare a read-only described parameter and return its value checked by ``rule``."""
    from rcl_interfaces.msg import ParameterDescriptor
    from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
    from rclpy.parameter import Parameter

    ptype = Parameter.Type.from_parameter_value(default)
    desc = ParameterDescriptor(name=name, type=ptype.value, description=description,
                               additional_constraints=constraints, read_only=True)
    try:
        value = node.declare_parameter(name, default, desc).value
    except (InvalidParameterTypeException, InvalidParameterValueException) as exc:
        raise LiveViewError(f'parameter {name!r} must be of type {ptype.name.lower()} '
                            f'({exc})') from None
    broken = rule(value) if rule is not None else None
    if broken:
        raise LiveViewError(f'parameter {name!r} {broken} (got {value!r})')
    return value


def _period_rule(value: Any) -> Optional[str]:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not value >= 0:
        return 'must be a number >= 0 (0: never)'
    return None


def _make_node(**kwargs: Any) -> Any:
    """Build the :class:`LiveView` node (rclpy imported here: the module imports without it)."""
    from rclpy.node import Node

    from hoist_msgs_py.recorder_node import message_class
    from hoist_msgs_py.ros_qos import qos_profile

    class LiveView(Node):
        """Serve the contract topics of the node's namespace to Foxglove clients."""

        def __init__(self) -> None:
            super().__init__('live_view', namespace=DEFAULT_NAMESPACE, **kwargs)
            port = _declare(self, 'port', DEFAULT_PORT, 'TCP port of the WebSocket server '
                            '(0: any free port, logged)', port_rule, '0..65535')
            host = _declare(self, 'host', DEFAULT_HOST, 'Interface to bind: 127.0.0.1 this '
                            'machine only; 0.0.0.0 every interface (anyone who can reach the '
                            'port sees the rig; see docs/live-view.md)', host_rule,
                            'an IP address of this machine')
            names = _declare(self, 'topics', [t.name for t in ALL_TOPICS],
                             'Contract topics to serve (names as in contract.py)')
            backlog = _declare(self, 'backlog', DEFAULT_BACKLOG, 'Data messages queued per '
                               'client; when full the oldest is dropped', backlog_rule, '>= 1')
            self.on_demand = _declare(self, 'on_demand', True, 'Subscribe to a ROS topic only '
                                      'while a client is subscribed to its channel')
            period = _declare(self, 'diagnostics_period_s', 1.0, 'Publish the status on '
                              '/diagnostics every this many wall seconds (0: never)',
                              _period_rule, '>= 0')
            channels = live_channels(self.get_namespace(), list(names))
            self.server = LiveViewServer(channels, host=host, port=int(port),
                                         backlog=int(backlog)).start()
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

        def _publish_status(self) -> None:
            from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
            msg = DiagnosticArray()
            msg.header.stamp = self.get_clock().now().to_msg()
            status = DiagnosticStatus(level=DiagnosticStatus.OK,
                                      name=f'{self.get_fully_qualified_name()}: server',
                                      hardware_id='live_view',
                                      message=f'serving on {self.server.url}')
            values = self.server.status_values()
            values['subscribed'] = ' '.join(self.subscribed_topics())
            status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
            msg.status = [status]
            self._diag_pub.publish(msg)

        def destroy_node(self) -> None:
            """Stop the WebSocket server, then destroy the node."""
            self.server.stop()
            super().destroy_node()

    return LiveView()


def main(args: Optional[Sequence[str]] = None) -> int:
    """Run ``live_view`` until SIGINT or SIGTERM (the Jazzy talker idiom); the exit status."""
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from hoist_msgs_py.process import refuse_and_exit

    dds_transport.configure()
    rclpy.init(args=args)
    node = None
    try:
        try:
            node = _make_node()
        except LiveViewError as exc:
            refuse_and_exit('live_view', str(exc), EXIT_BAD_PARAMETER)
        from rclpy.experimental import EventsExecutor
        executor = EventsExecutor()
        executor.add_node(node)
        while rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
