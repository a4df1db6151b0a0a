"""The live view's core: contract topics as Foxglove WebSocket channels (no rclpy import).

The recorder (its ``live_view.*`` parameters, :mod:`hoist_bags.recorder_node`) and the
``live_view`` node (:mod:`hoist_bags.live_view_node`) hand every serialized message they
receive to :meth:`LiveViewServer.log`; this module owns everything else:

- **One channel per contract topic**, named by its resolved topic (``/hoist/rig/measurement``,
  ``/clock``, ``/diagnostics``), message encoding ``cdr`` (the bytes exactly as received),
  schema encoding ``ros2msg`` with the full message definition of the type in the concatenated
  rosbag2 format (dependencies after ``====...====`` / ``MSG: pkg/Type`` separators), the same
  text our bags carry (:func:`message_definition`, from the rosbags typestore the bag writer
  uses).
- **Log time** = the message's stamp (``header.stamp``, ``clock`` for ``/clock``), as in our
  bags (:class:`LogClock` applies the bag writer's rule to ``/diagnostics`` stamped off the
  sample clock), so Foxglove's time axis is the sample time.
- **Slow clients lose old messages, never the graph its pace.** The Foxglove SDK's server
  (Rust, its own threads) queues at most ``backlog`` outgoing data messages per client and
  drops the oldest when the queue is full; :meth:`LiveViewServer.log` only copies the bytes
  into those queues (a few microseconds per message, ``bench/live_view.py``) and never waits
  for a socket. A client
  that stops reading its control messages (advertisements, status) is disconnected by the SDK.
- **At a human's rate.** ``max_rate_hz`` (default :data:`DEFAULT_MAX_RATE_HZ`) serves at most
  that many messages a second of sample time per topic: the first message of each window of
  ``1 / max_rate_hz`` by its stamp, so every topic serves the same samples (``/diagnostics``
  always whole). A plot on a screen needs no more, and each message served costs the graph's
  process the copy, the SDK's threads the sending and the client its decoding, on the rig's
  computer when the client runs there (docs/live-view.md); the bag has every sample. 0 serves
  every message.
- **On demand.** :class:`Subscriptions` tracks which channels some client subscribed to (the
  SDK's listener calls it from its own thread); the node subscribes to a ROS topic only while a
  client watches its channel, so without a client the live view costs the graph nothing on the
  data path (the way foxglove_bridge works).

The WebSocket subprotocol of foxglove-sdk 0.30 is :data:`SUBPROTOCOL` (``foxglove.sdk.v1``, the
Foxglove WebSocket protocol v1 messages, the subprotocol of foxglove_bridge 3.x too); the SDK
refuses a handshake offering only the older ``foxglove.websocket.v1``, so clients that know only
that one cannot connect. See ``docs/live-view.md``.
"""

from __future__ import annotations

import ipaddress
import logging
import math
import re
import sys
import threading
import time
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, Dict, List, Optional, Sequence, Set, Tuple

from hoist_msgs_py.cdr import CdrError, cdr_stamp_ns
from hoist_msgs_py.contract import (ALL_TOPICS, DIAGNOSTICS, FUTURE_LIMIT_S, Topic,
                                    topics_by_name)
from hoist_msgs_py.node_runtime import ParameterRuleError

__all__ = ['LiveViewError', 'DEFAULT_PORT', 'DEFAULT_HOST', 'DEFAULT_BACKLOG', 'SUBPROTOCOL',
           'MESSAGE_ENCODING', 'SCHEMA_ENCODING', 'message_definition', 'LiveChannel',
           'DEFAULT_MAX_RATE_HZ', 'live_channels', 'port_rule', 'host_rule', 'backlog_rule',
           'rate_rule', 'declare_server_parameters', 'LogClock', 'SDK_LOGGER',
           'ClientErrorLog', 'client_error_log',
           'Subscriptions', 'LiveViewServer', 'foxglove_layout']

#: Default port of the WebSocket server (Foxglove's and foxglove_bridge's default).
DEFAULT_PORT = 8765
#: Default interface: loopback only (see docs/live-view.md before exposing it).
DEFAULT_HOST = '127.0.0.1'
#: Outgoing data messages queued per client before the oldest is dropped (the SDK's default):
#: about 0.17 s of the six 1 kHz topics.
DEFAULT_BACKLOG = 1024
#: Default most messages a second of sample time served per sample topic (0: every message).
DEFAULT_MAX_RATE_HZ = 100.0
#: WebSocket subprotocol the foxglove-sdk server speaks.
SUBPROTOCOL = 'foxglove.sdk.v1'
#: Message encoding of every channel: the ROS 2 CDR bytes as received.
MESSAGE_ENCODING = 'cdr'
#: Schema encoding of every channel: ROS 2 ``.msg`` text with its dependencies.
SCHEMA_ENCODING = 'ros2msg'
#: A ``/diagnostics`` stamp more than this ahead of the newest sample stamp is off the sample
#: clock (a wall-clock stamp), ns; the bag writer's rule (bag_writer.BagWriter.write).
DIAGNOSTICS_AHEAD_NS = 1_000_000_000
#: A sample stream's stamp more than this ahead of the newest is a rogue stamp, ns (the bag
#: writer's rule: logged at the newest sample time).
FUTURE_AHEAD_NS = int(round(FUTURE_LIMIT_S * 1e9))


class LiveViewError(ParameterRuleError):
    """A live view parameter or the server cannot be used; the message names which and why."""


@lru_cache(maxsize=None)
def message_definition(msg_type: str) -> str:
    """Return the ``ros2msg`` schema text of ``msg_type`` with its dependencies.

    The concatenated format rosbag2 writes into MCAP schemas: the type's fields, then for each
    dependency a line of 80 ``=``, ``MSG: pkg/Type`` and its fields. The text is rosbags'
    (``Typestore.generate_msgdef`` of the ROS 2 Jazzy store), byte for byte what our bags hold.

    Parameters
    ----------
    msg_type : str
        ``pkg/msg/Type``, e.g. ``'sensor_msgs/msg/JointState'``.

    Raises
    ------
    LiveViewError
        If the type is unknown.
    """
    from rosbags.typesys import Stores, get_typestore

    try:
        text, _ = get_typestore(Stores.ROS2_JAZZY).generate_msgdef(msg_type, ros_version=2)
    except Exception as exc:  # noqa: BLE001 - rosbags raises several kinds for unknown types
        raise LiveViewError(f'no message definition of {msg_type!r}: {exc}') from None
    return text


@dataclass(frozen=True)
class LiveChannel:
    """One topic as the live view serves it.

    Parameters
    ----------
    topic : Topic
        The contract topic.
    resolved : str
        Its fully resolved name in the node's namespace: the ROS topic and the channel's topic.
    schema : str
        ``ros2msg`` text of its type (:func:`message_definition`).
    """

    topic: Topic
    resolved: str
    schema: str

    @property
    def schema_name(self) -> str:
        """Return the schema name: the ROS type, ``pkg/msg/Type``."""
        return self.topic.msg_type


def live_channels(namespace: str, names: Optional[Sequence[str]] = None) -> List[LiveChannel]:
    """Return the channels of the contract topics ``names`` in ``namespace``.

    Parameters
    ----------
    namespace : str
        The node's namespace, e.g. ``'/hoist'``.
    names : sequence of str, optional
        Contract topic names as ``contract.py`` spells them (``rig/measurement``, ``/clock``);
        None: every topic of :data:`hoist_msgs_py.contract.ALL_TOPICS`.

    Raises
    ------
    LiveViewError
        If ``names`` is empty or names a topic the contract does not have (the message lists
        the valid names).
    """
    known = {t.name: t for t in ALL_TOPICS}
    if names is None:
        chosen = list(ALL_TOPICS)
    else:
        bad = [n for n in names if n not in known]
        if bad or not names:
            raise LiveViewError(f'parameter topics: unknown {bad or "(empty list)"}; the '
                                f'contract topics are {", ".join(known)}')
        chosen = [known[n] for n in dict.fromkeys(names)]
    resolved = {t: n for n, t in topics_by_name(namespace).items()}
    return [LiveChannel(t, resolved[t], message_definition(t.msg_type)) for t in chosen]


def port_rule(value: Any) -> Optional[str]:
    """Rule of ``port``: an integer in 0..65535 (0: any free port, logged); None if valid."""
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 65535:
        return 'must be an integer in 0..65535 (0: any free port)'
    return None


def host_rule(value: Any) -> Optional[str]:
    """Rule of ``host``: an IPv4 or IPv6 address to bind, or ``localhost``; None if valid."""
    if value == 'localhost':
        return None
    try:
        ipaddress.ip_address(value)
    except ValueError:
        return ('must be an IP address of this machine to bind (127.0.0.1: this machine '
                'only; 0.0.0.0: every interface, see docs/live-view.md)')
    return None


def backlog_rule(value: Any) -> Optional[str]:
    """Rule of ``backlog``: an integer >= 1 (messages queued per client); None if valid."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        return 'must be an integer >= 1'
    return None


def rate_rule(value: Any) -> Optional[str]:
    """Rule of ``max_rate_hz``: a finite number >= 0 (0: every message); None if valid."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) \
            or not math.isfinite(value) or value < 0:
        return 'must be a finite number >= 0 (messages a second per topic; 0: every message)'
    return None


def declare_server_parameters(node: Any, prefix: str = '') -> Dict[str, Any]:
    """Declare the server's ``host``, ``backlog`` and ``max_rate_hz`` on ``node``.

    The parameters of every node that serves a live view (the ``live_view`` node with no
    ``prefix``, the recorder with ``'live_view.'``), described and checked in one place (read
    only; a bad value raises :class:`hoist_msgs_py.node_runtime.ParameterRuleError` naming
    it). Returns them as keyword arguments of :class:`LiveViewServer`.
    """
    from hoist_msgs_py.node_runtime import declare

    host = declare(node, f'{prefix}host', DEFAULT_HOST, 'Interface the live view binds: '
                   '127.0.0.1 this machine only; 0.0.0.0 every interface (anyone who can reach '
                   'the port sees the rig; see docs/live-view.md)', rule=host_rule,
                   constraints='an IP address of this machine', read_only=True)
    backlog = declare(node, f'{prefix}backlog', DEFAULT_BACKLOG, 'Live view: data messages '
                      'queued per client; when full the oldest is dropped', rule=backlog_rule,
                      constraints='>= 1', read_only=True)
    rate = declare(node, f'{prefix}max_rate_hz', DEFAULT_MAX_RATE_HZ, 'Live view: most '
                   'messages a second of sample time served per topic (the same samples on '
                   'every topic; /diagnostics always); 0: every message. A bag keeps every '
                   'message whatever this is.', rule=rate_rule, constraints='>= 0',
                   read_only=True)
    return {'host': host, 'backlog': int(backlog), 'max_rate_hz': float(rate)}


class LogClock:
    """The log time of each message: its stamp, as the bag writer logs it.

    Sample streams and ``/clock`` are logged at their stamp, unless it is negative or more than
    :data:`FUTURE_AHEAD_NS` ahead of the newest (a rogue stamp: logged at the newest, as the bag
    writer logs it; the message itself goes out unchanged). ``/diagnostics`` is logged at its
    header stamp when that lies on the sample clock (not negative, not more than 1 s ahead of
    the newest sample stamp), else at the newest sample stamp seen (a node stamped it with
    wall time). A message too short to hold a stamp is logged at the newest sample stamp.
    """

    def __init__(self) -> None:
        self.newest_ns = 0
        #: Sample-stream messages with a rogue stamp (logged at the newest).
        self.bad_stamps = 0

    def log_time(self, topic: Topic, data: bytes) -> int:
        """Return the log time of one serialized message of ``topic``, ns (>= 0)."""
        try:
            stamp = cdr_stamp_ns(data)
        except CdrError:
            return self.newest_ns
        if topic is DIAGNOSTICS:
            if not 0 <= stamp <= self.newest_ns + DIAGNOSTICS_AHEAD_NS:
                return self.newest_ns
            return stamp
        if stamp < 0 or (self.newest_ns > 0 and stamp > self.newest_ns + FUTURE_AHEAD_NS):
            self.bad_stamps += 1
            return self.newest_ns
        if stamp > self.newest_ns:
            self.newest_ns = stamp
        return stamp


#: The SDK's logger (its Rust log records, one per bad client message, come through it).
SDK_LOGGER = 'foxglove'


class ClientErrorLog(logging.Filter):
    """Let at most one SDK log line a second through; count every record (``count``).

    The SDK logs each bad message a client sends (bad JSON, unknown ops, binary garbage); a
    faulty client would fill the log at its send rate. The line let through says how many
    were held back since the one before.
    """

    def __init__(self, period_s: float = 1.0) -> None:
        super().__init__()
        self.period_s = period_s
        self.count = 0
        self._held = 0
        self._last = -math.inf
        self._lock = threading.Lock()

    def filter(self, record: logging.LogRecord) -> bool:
        """Return whether ``record`` is written (the first of each period)."""
        now = time.monotonic()
        with self._lock:
            self.count += 1
            if now - self._last < self.period_s:
                self._held += 1
                return False
            held, self._held, self._last = self._held, 0, now
        if held:
            record.msg = f'{record.getMessage()} ({held} more held back before it)'
            record.args = ()
        return True


_client_errors: Optional[ClientErrorLog] = None


def client_error_log() -> ClientErrorLog:
    """Install (once) and return the rate limit of the SDK's log lines, on stderr."""
    global _client_errors
    if _client_errors is None:
        _client_errors = ClientErrorLog()
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter('[live view] %(levelname)s: %(message)s'))
        handler.addFilter(_client_errors)
        logger = logging.getLogger(SDK_LOGGER)
        logger.addHandler(handler)
        logger.propagate = False
    return _client_errors


class Subscriptions:
    """Which channels some client is subscribed to; safe to call from any thread.

    The SDK calls :meth:`subscribe` and :meth:`unsubscribe` from its own thread (its server
    listener); the node reads :meth:`watched` in its executor and subscribes to the ROS topics
    whose channels are watched. ``version`` grows on every change.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._pairs: Set[Tuple[int, str]] = set()
        self.version = 0

    def subscribe(self, client_id: int, topic: str) -> None:
        """Note that client ``client_id`` subscribed to the channel of ``topic``."""
        with self._lock:
            self._pairs.add((client_id, topic))
            self.version += 1

    def unsubscribe(self, client_id: int, topic: str) -> None:
        """Note that the client unsubscribed from (or left) the channel of ``topic``."""
        with self._lock:
            self._pairs.discard((client_id, topic))
            self.version += 1

    def watched(self) -> Set[str]:
        """Return the topics at least one client is subscribed to."""
        with self._lock:
            return {t for _, t in self._pairs}

    def clients(self) -> int:
        """Return how many clients are subscribed to something."""
        with self._lock:
            return len({c for c, _ in self._pairs})

    # The foxglove.websocket.ServerListener protocol (called by the SDK's thread).
    def on_subscribe(self, client: Any, channel: Any) -> None:
        """Foxglove listener: a client subscribed to ``channel``."""
        self.subscribe(int(client.id), str(channel.topic))

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        """Foxglove listener: a client unsubscribed from ``channel`` or disconnected."""
        self.unsubscribe(int(client.id), str(channel.topic))


class LiveViewServer:
    """A Foxglove WebSocket server with one ``cdr`` channel per :class:`LiveChannel`.

    Parameters
    ----------
    channels : sequence of LiveChannel
        What to serve (:func:`live_channels`).
    host : str
        Interface to bind (default 127.0.0.1: this machine only).
    port : int
        TCP port; 0 picks a free one (see :attr:`port` after :meth:`start`).
    backlog : int
        Outgoing data messages queued per client; when full the oldest is dropped.
    max_rate_hz : float
        Most messages a second of sample time served per topic (stamp windows, the same
        samples on every topic; ``/diagnostics`` always); 0: every message.
    name : str
        Server name shown to clients.

    Notes
    -----
    The server runs on a private ``foxglove.Context``, so two live views in one process (tests)
    never share channels.
    """

    def __init__(self, channels: Sequence[LiveChannel], host: str = DEFAULT_HOST,
                 port: int = DEFAULT_PORT, backlog: int = DEFAULT_BACKLOG,
                 max_rate_hz: float = DEFAULT_MAX_RATE_HZ,
                 name: str = 'hoist live_view') -> None:
        for label, value, rule in (('host', host, host_rule), ('port', port, port_rule),
                                   ('backlog', backlog, backlog_rule),
                                   ('max_rate_hz', max_rate_hz, rate_rule)):
            broken = rule(value)
            if broken:
                raise LiveViewError(f'parameter {label!r} {broken} (got {value!r})')
        self.channels = list(channels)
        self.host, self.backlog, self.name = host, int(backlog), name
        self.max_rate_hz = float(max_rate_hz)
        self._window_ns = round(1e9 / self.max_rate_hz) if self.max_rate_hz > 0 else 0
        self._last_window: Dict[str, int] = {}
        self._port = int(port)
        self.subscriptions = Subscriptions()
        self.clock = LogClock()
        self.forwarded: Dict[str, int] = {c.resolved: 0 for c in self.channels}
        self.client_errors: Optional[ClientErrorLog] = None
        self._by_topic: Dict[str, Tuple[Topic, Any]] = {}
        self._server: Any = None
        self._context: Any = None

    @property
    def port(self) -> int:
        """Return the port the server listens on (the one asked for before :meth:`start`)."""
        return int(self._server.port) if self._server is not None else self._port

    @property
    def url(self) -> str:
        """Return ``ws://host:port``."""
        host = f'[{self.host}]' if ':' in self.host else self.host
        return f'ws://{host}:{self.port}'

    def start(self) -> 'LiveViewServer':
        """Start the server and create the channels.

        Raises
        ------
        LiveViewError
            If the server cannot listen on ``host:port`` (in use, not an address of this
            machine).
        """
        try:
            import foxglove
        except ImportError:
            raise LiveViewError('the live view needs foxglove-sdk, which is not installed '
                                '(pip install foxglove-sdk; or leave the port at -1)') from None

        self.client_errors = client_error_log()
        # Held by the server object: the channels live as long as their context.
        context = self._context = foxglove.Context()
        try:
            self._server = foxglove.start_server(
                name=self.name, host=self.host, port=self._port, context=context,
                server_listener=self.subscriptions, message_backlog_size=self.backlog)
        except Exception as exc:  # noqa: BLE001 - the SDK raises RuntimeError or OSError
            raise LiveViewError(f'cannot serve on {self.host}:{self._port} (parameters host '
                                f'and port): {exc}') from None
        for ch in self.channels:
            schema = foxglove.Schema(name=ch.schema_name, encoding=SCHEMA_ENCODING,
                                     data=ch.schema.encode())
            channel = foxglove.Channel(ch.resolved, schema=schema,
                                       message_encoding=MESSAGE_ENCODING, context=context)
            self._by_topic[ch.resolved] = (ch.topic, channel)
        return self

    def log(self, resolved: str, data: bytes) -> None:
        """Queue one serialized message of topic ``resolved`` for the subscribed clients.

        Never blocks on a client: the bytes are copied into each subscribed client's bounded
        queue (the oldest message dropped when it is full).
        """
        entry = self._by_topic.get(resolved)
        if entry is None:                    # stopped, or a topic it does not serve
            return
        topic, channel = entry
        log_time = self.clock.log_time(topic, data)     # the newest stamp, client or not
        if not channel.has_sinks():                     # no client subscribed: nothing to do
            return
        if self._window_ns and topic is not DIAGNOSTICS:
            window = log_time // self._window_ns        # the first message of each window
            if window == self._last_window.get(resolved):
                return
            self._last_window[resolved] = window
        channel.log(bytes(data), log_time=log_time)
        self.forwarded[resolved] += 1

    def status_values(self) -> Dict[str, str]:
        """Return the server's state for ``/diagnostics`` (url, clients, counts per topic)."""
        values = {'url': self.url, 'clients': str(self.subscriptions.clients()),
                  'backlog': str(self.backlog), 'max_rate_hz': repr(self.max_rate_hz)}
        values.update({f'forwarded {t}': str(n) for t, n in self.forwarded.items()})
        values['bad stamps'] = str(self.clock.bad_stamps)
        if self.client_errors is not None:
            values['client errors'] = str(self.client_errors.count)
        return values

    def stop(self) -> None:
        """Stop the server (clients are disconnected); safe to call twice."""
        if self._server is not None:
            self._server.stop()
            self._server = None
            self._by_topic.clear()
            self._context = None


#: Seconds of data a live Plot panel of the layout shows (it follows the newest sample).
LAYOUT_VIEW_WIDTH_S = 10.0


def _plot(title: str, series: Sequence[Tuple[str, str]], ylabel: str) -> Dict[str, Any]:
    return {
        'title': title, 'paths': [{'value': path, 'label': label, 'enabled': True,
                                   'timestampMethod': 'receiveTime'} for path, label in series],
        'showXAxisLabels': True, 'showYAxisLabels': True, 'showLegend': True,
        'legendDisplay': 'floating', 'showPlotValuesInLegend': True, 'isSynced': True,
        'xAxisVal': 'timestamp', 'followingViewWidth': LAYOUT_VIEW_WIDTH_S,
        'sidebarDimension': 240, 'yAxisLabel': ylabel,
    }


def _split(direction: str, items: Sequence[Any]) -> Any:
    """Return a Foxglove mosaic splitting ``items`` evenly in ``direction`` ('row'/'column')."""
    if len(items) == 1:
        return items[0]
    return {'first': items[0], 'second': _split(direction, items[1:]),
            'direction': direction, 'splitPercentage': round(100.0 / len(items), 1)}


def foxglove_layout(namespace: str = '/hoist') -> Dict[str, Any]:
    """Return the Foxglove layout of the paper's plots for the graph in ``namespace``.

    Plot panels: tensions F_z1, F_z2; their difference (a user script, F_z1 - F_z2); the TDO
    and CDO estimates; commanded and applied valve voltages; cylinder positions; and a
    diagnostics summary. The message paths index ``position[]`` by the channel table
    (:mod:`hoist_msgs_py.channels`), so the layout follows the contract. ``docs/
    foxglove-layout.json`` is this layout for ``/hoist`` (a test checks it).
    """
    from hoist_msgs_py import channels as ix
    from hoist_msgs_py.contract import (CDO_ESTIMATE, RIG_APPLIED, RIG_MEASUREMENT,
                                        TDO_ESTIMATE, VALVE_COMMAND)

    names = {t: n for n, t in topics_by_name(namespace).items()}

    def path(topic: Topic, i: int) -> Tuple[str, str]:
        ch = topic.channels[i]
        return (f'{names[topic]}.position[{i}]',
                f'{re.split(r",| [(]", ch.description)[0]} ({ch.name}, {ch.unit})')

    y, diff_topic = RIG_MEASUREMENT, '/studio_script/hoist/tension_difference'
    script = '\n'.join([
        '// F_z1 - F_z2 of every rig/measurement sample, N (generated by',
        '// hoist_bags.live_view.foxglove_layout from the channel table).',
        'import { Input } from "./types";',
        f'export const inputs = ["{names[y]}"];',
        f'export const output = "{diff_topic}";',
        'type Output = { stamp: { sec: number; nsec: number }; difference_n: number };',
        f'export default function script(event: Input<"{names[y]}">): Output {{',
        '  const p = event.message.position;',
        f'  return {{ stamp: event.message.header.stamp, difference_n: p[{ix.Y_F1}] - '
        f'p[{ix.Y_F2}] }};',
        '}', ''])
    panels = {
        'Plot!tensions': _plot('Rope tensions F_z1, F_z2', [path(y, ix.Y_F1), path(y, ix.Y_F2)],
                               'N'),
        'Plot!difference': _plot('Tension difference F_z1 - F_z2', [
            (f'{diff_topic}.difference_n', 'F_z1 - F_z2 (N)')], 'N'),
        'Plot!positions': _plot('Cylinder positions x_p1, x_p2',
                                [path(y, ix.Y_XP1), path(y, ix.Y_XP2)], 'm'),
        'Plot!tdo': _plot('TDO estimates', [path(TDO_ESTIMATE, 0), path(TDO_ESTIMATE, 1)],
                          'N/s'),
        'Plot!cdo': _plot('CDO estimates', [path(CDO_ESTIMATE, 0), path(CDO_ESTIMATE, 1)],
                          'm/s^2'),
        'Plot!voltages': _plot('Valve voltages: commanded and applied', [
            path(VALVE_COMMAND, 0), path(VALVE_COMMAND, 1),
            path(RIG_APPLIED, ix.A_U1), path(RIG_APPLIED, ix.A_U2)], 'V'),
        'DiagnosticSummary!diagnostics': {'topicToRender': '/diagnostics', 'pinnedIds': [],
                                          'hardwareIdFilter': '', 'sortByLevel': True},
    }
    left = _split('column', ['Plot!tensions', 'Plot!difference', 'Plot!positions'])
    right = _split('column', ['Plot!tdo', 'Plot!cdo', 'Plot!voltages'])
    return {
        'configById': panels,
        'globalVariables': {},
        'userNodes': {'tension-difference': {'name': 'tension difference',
                                             'sourceCode': script}},
        'playbackConfig': {'speed': 1.0},
        'layout': {'first': {'first': left, 'second': right, 'direction': 'row',
                             'splitPercentage': 50},
                   'second': 'DiagnosticSummary!diagnostics', 'direction': 'row',
                   'splitPercentage': 80},
    }


if __name__ == '__main__':
    import json

    sys.stdout.write(json.dumps(foxglove_layout(*sys.argv[1:2]), indent=2) + '\n')
