"""Intra-process delivery between the nodes of one process (``hoist_container``).

rclcpp's component container hands a message from a publisher to the subscriptions of the
same process without the middleware (its intra-process manager); rclpy has no such thing, so
every message between two composed nodes goes through Fast DDS and back through the executor.
:class:`IntraProcess` adds it from outside the nodes, which do not know about it:

- :meth:`IntraProcess.attach` pairs every publisher of the nodes with the subscriptions of the
  same nodes on the same topic and type whose QoS DDS would match (``qos_check_compatible``);
  publishers with ``transient_local`` durability, subscriptions whose callback takes the
  message info, and entities created after :meth:`attach` stay on DDS only.
- A paired publisher's ``publish`` (called on the executor thread) puts the message into a
  keep-last queue per local subscription (the subscription's history depth; keep-all:
  unbounded). Deliveries are queued, never run inside ``publish``, so no callback re-enters
  another: once the executor's callback that published has returned, its messages are
  delivered in rounds (a round delivers what was queued before it, in publish order), up to
  :data:`ROUNDS_PER_TASK`; what is left, and what was published outside the nodes'
  callbacks, goes to an executor task (``Executor.create_task``), so the executor's other
  work runs in between, as it does around rclcpp's waitables.
- DDS still carries what readers in other processes need: the publisher also publishes to
  DDS whenever its matched subscriptions (``get_subscription_count``, checked at every
  publish) are not exactly its local ones. The local subscriptions then receive that copy too;
  each drops the DDS copy of a message it was already handed (:class:`EchoFilter`), and still
  takes every message of a publisher in another process.
- A publish from a thread other than the executor's goes over DDS as before.

A subscription is handed what it would get from DDS: the serialized bytes for ``raw=True``,
else a message of its own (deserialized from the publisher's bytes, or from the message
serialized once per publish). :meth:`IntraProcess.detach` restores every publisher and
subscription. See docs/architecture.md (Intra-process delivery).
"""

from __future__ import annotations

import collections
import inspect
import threading
from dataclasses import dataclass, field
from typing import Any, Callable, Deque, Dict, List, Sequence, Tuple

__all__ = ['EchoFilter', 'LocalSubscription', 'Route', 'IntraProcess', 'local_pairs']

#: Rounds of deliveries one executor task runs before it hands the executor back (a sample is
#: three: measurement, estimates, command; in lock-step the command starts the next sample).
ROUNDS_PER_TASK = 32
#: DDS copies a local subscription looks for at least (messages published to both paths); its
#: history depth where that is more.
ECHO_WINDOW = 64


class EchoFilter:
    """The DDS copies a subscription must drop: the messages it was handed intra-process.

    :meth:`expect` notes a message delivered intra-process that also went to DDS;
    :meth:`is_echo` is true (once) for the DDS copy of a noted message. At most ``window`` are
    kept (a DDS copy lost on the way ages out).
    """

    __slots__ = ('_expected',)

    def __init__(self, window: int = ECHO_WINDOW) -> None:
        self._expected: Deque[Any] = collections.deque(maxlen=window)

    def expect(self, msg: Any) -> None:
        """Note ``msg`` (bytes or a message): its DDS copy is to be dropped."""
        self._expected.append(msg)

    def is_echo(self, msg: Any) -> bool:
        """Return True, and forget it, if ``msg`` equals a noted message."""
        expected = self._expected
        if not expected:
            return False
        for i, m in enumerate(expected):
            if m == msg:
                del expected[i]
                return True
        return False

    def __len__(self) -> int:
        return len(self._expected)


@dataclass(eq=False)
class LocalSubscription:
    """One subscription fed intra-process: its queue, its callback and its DDS echo filter."""

    subscription: Any
    deliver: Callable[[Any], Any]
    raw: bool
    msg_type: type
    queue: Deque[Any]
    echoes: EchoFilter = field(default_factory=EchoFilter)
    #: Messages lost to the keep-last queue (published faster than the executor drained).
    dropped: int = 0
    delivered: int = 0


@dataclass(eq=False)
class Route:
    """One publisher and the local subscriptions it feeds."""

    publisher: Any
    original_publish: Callable[[Any], None]
    count_matched: Callable[[], int]
    subs: List[LocalSubscription]
    #: Messages this publisher also sent over DDS (readers in other processes).
    to_dds: int = 0
    published: int = 0


def _clock_from_cdr(msg_type: type, deserialize: Callable[[bytes, type], Any]
                    ) -> Callable[[bytes], Any]:
    """Return a reader of a little-endian CDR ``rosgraph_msgs/Clock``: a message of its own.

    A few times faster than ``deserialize_message`` (the rig publishes ``/clock`` at every
    sample); any other layout goes to ``deserialize``.
    """
    from hoist_msgs_py.cdr import ENCAPSULATION_LE, cdr_stamp_ns

    def read(data: bytes) -> Any:
        if len(data) != 12 or data[:4] != ENCAPSULATION_LE:
            return deserialize(data, msg_type)
        msg = msg_type()
        msg.clock.sec, msg.clock.nanosec = divmod(cdr_stamp_ns(data), 1_000_000_000)
        return msg
    return read


def _converter(msg_type: type, deserialize: Callable[[bytes, type], Any]
               ) -> Callable[[bytes], Any]:
    """Return how the serialized message becomes a message of its own for a subscription."""
    from rosgraph_msgs.msg import Clock

    if msg_type is Clock:
        return _clock_from_cdr(msg_type, deserialize)
    return lambda data: deserialize(data, msg_type)


def _message_only(callback: Callable[..., Any]) -> bool:
    """Return True if ``callback`` takes the message alone (not the message info too)."""
    try:
        inspect.signature(callback).bind(object())
    except (TypeError, ValueError):
        return False
    return True


def _is_transient_local(qos: Any) -> bool:
    from rclpy.qos import DurabilityPolicy
    return qos.durability == DurabilityPolicy.TRANSIENT_LOCAL


def local_pairs(nodes: Sequence[Any]) -> List[Tuple[Any, List[Any]]]:
    """Return ``(publisher, [subscription, ...])`` of ``nodes`` that DDS would match.

    Same resolved topic and type, compatible QoS (``rclpy.qos.qos_check_compatible``), a
    volatile publisher and a subscription whose callback takes the message alone. A publisher
    without a local subscription is left out.
    """
    from rclpy.qos import QoSCompatibility, qos_check_compatible

    subs_by_topic: Dict[str, List[Any]] = collections.defaultdict(list)
    for node in nodes:
        for sub in node.subscriptions:
            if _message_only(sub.callback):
                subs_by_topic[sub.topic_name].append(sub)
    pairs = []
    for node in nodes:
        for pub in node.publishers:
            if _is_transient_local(pub.qos_profile):
                continue
            subs = [s for s in subs_by_topic.get(pub.topic_name, ())
                    if s.msg_type is pub.msg_type and qos_check_compatible(
                        pub.qos_profile, s.qos_profile)[0] != QoSCompatibility.ERROR]
            if subs:
                pairs.append((pub, subs))
    return pairs


class IntraProcess:
    """Intra-process delivery for the nodes of one executor (see the module docstring).

    Parameters
    ----------
    executor : rclpy executor
        The executor the nodes spin on; deliveries run as its tasks.
    nodes : sequence of rclpy.node.Node
        The nodes, all on ``executor``; their entities are paired at :meth:`attach`.
    """

    def __init__(self, executor: Any, nodes: Sequence[Any]) -> None:
        self.executor = executor
        self.nodes = list(nodes)
        self.routes: List[Route] = []
        self.subs: List[LocalSubscription] = []
        self._pending: Deque[LocalSubscription] = collections.deque()
        self._scheduled = False
        #: Callbacks of the nodes (or rounds of deliveries) running now: a publish inside one
        #: is delivered when the outermost returns.
        self._running = 0
        self._thread = threading.get_ident()
        self._restore: List[Callable[[], None]] = []
        #: Completed with the first exception a delivered callback raised (a task of the
        #: events executor must not raise): :func:`hoist_msgs_py.node_runtime.spin` waits on
        #: it and raises it, as the executor raises a callback's exception.
        self.failed: Any = None

    # ------------------------------------------------------------------ set-up
    def attach(self, settle_s: float = 2.0) -> 'IntraProcess':
        """Pair the publishers and subscriptions and take over their paths; return self.

        Waits up to ``settle_s`` for DDS to match each paired publisher with its local
        subscriptions, so that a matched count above the local ones means a reader elsewhere.
        Call from the thread that spins the executor, before it spins.
        """
        import time

        from rclpy.serialization import deserialize_message, serialize_message
        from rclpy.task import Future

        self.failed = Future()
        self._serialize, self._deserialize = serialize_message, deserialize_message
        self._thread = threading.get_ident()
        local: Dict[int, LocalSubscription] = {}
        for pub, subs in local_pairs(self.nodes):
            entries = []
            for sub in subs:
                entry = local.get(id(sub))
                if entry is None:
                    depth = sub.qos_profile.depth if self._keep_last(sub.qos_profile) else None
                    entry = LocalSubscription(sub, sub.callback, bool(sub.raw), sub.msg_type,
                                              collections.deque(maxlen=depth or None),
                                              EchoFilter(max(ECHO_WINDOW, depth or 0)))
                    local[id(sub)] = entry
                entries.append(entry)
            route = Route(pub, pub.publish, pub.get_subscription_count, entries)
            self.routes.append(route)
        self.subs = list(local.values())
        deadline = time.monotonic() + settle_s
        while (any(r.count_matched() < len(r.subs) for r in self.routes)
               and time.monotonic() < deadline):
            time.sleep(0.01)
        for route in self.routes:
            self._take_publisher(route)
        for entry in self.subs:
            self._take_subscription(entry)
        self._wrap_callbacks()
        return self

    @staticmethod
    def _keep_last(qos: Any) -> bool:
        from rclpy.qos import HistoryPolicy
        return qos.history != HistoryPolicy.KEEP_ALL

    def _take_publisher(self, route: Route) -> None:
        pub = route.publisher
        original, count = route.original_publish, route.count_matched
        subs, n_local = route.subs, len(route.subs)
        thread, pending, serialize = self._thread, self._pending, self._serialize
        get_ident = threading.get_ident
        convert = {id(e): _converter(e.msg_type, self._deserialize) for e in subs if not e.raw}

        def publish(msg: Any) -> None:
            if get_ident() != thread:
                original(msg)
                return
            route.published += 1
            to_dds = count() != n_local
            if to_dds:
                original(msg)
                route.to_dds += 1
            data = msg if type(msg) is bytes else serialize(msg)
            for entry in subs:
                item = data if entry.raw else convert[id(entry)](data)
                if to_dds:
                    entry.echoes.expect(item)
                queue = entry.queue
                if len(queue) == queue.maxlen:
                    entry.dropped += 1
                queue.append(item)
                pending.append(entry)
            if not self._running and not self._scheduled:
                self._scheduled = True          # a publish outside the nodes' callbacks
                self.executor.create_task(self._drain)

        pub.publish = publish
        self._restore.append(lambda: vars(pub).pop('publish', None))

    def _take_subscription(self, entry: LocalSubscription) -> None:
        sub = entry.subscription
        deliver, echoes = entry.deliver, entry.echoes

        def from_dds(msg: Any) -> Any:
            if echoes.is_echo(msg):
                return None
            return deliver(msg)

        sub.callback = from_dds
        self._restore.append(lambda: setattr(sub, 'callback', deliver))

    def _wrap_callbacks(self) -> None:
        # Every callback the executor runs for the nodes delivers, once it has returned, what
        # it published (the rounds of _deliver): no task is needed for that.
        for node in self.nodes:
            for entity in (*node.subscriptions, *node.timers, *node.services):
                inner = entity.callback
                entity.callback = self._then_deliver(inner)
                self._restore.append(lambda e=entity, cb=inner: setattr(e, 'callback', cb))

    def _then_deliver(self, callback: Callable[..., Any]) -> Callable[..., Any]:
        pending = self._pending

        def then_deliver(*args: Any) -> Any:
            self._running += 1
            try:
                result = callback(*args)
            finally:
                self._running -= 1
            if pending and not self._running:
                self._deliver()
            return result
        then_deliver.__wrapped__ = callback     # type: ignore[attr-defined]
        return then_deliver

    def detach(self) -> int:
        """Restore every publisher and subscription; return the deliveries left undone."""
        for restore in reversed(self._restore):
            restore()
        self._restore.clear()
        left = sum(len(e.queue) for e in self.subs)
        for entry in self.subs:
            entry.queue.clear()
        self._pending.clear()
        return left

    # ------------------------------------------------------------------ delivery
    def _deliver(self) -> None:
        """Deliver the queued messages round by round, at most :data:`ROUNDS_PER_TASK` rounds.

        Runs after a callback of the executor has returned (never inside ``publish``). A round
        delivers what was queued before it; what its callbacks publish goes to the next round,
        and what is left after the last round to an executor task (the executor's other
        callbacks run in between). A delivered callback's exception propagates, as from the
        callback the executor ran.
        """
        pending = self._pending
        self._running += 1
        try:
            for _ in range(ROUNDS_PER_TASK):
                n = len(pending)
                if not n:
                    break
                for _ in range(n):
                    entry = pending.popleft()
                    queue = entry.queue
                    if not queue:
                        continue        # its message was pushed out of the keep-last queue
                    entry.delivered += 1
                    entry.deliver(queue.popleft())
        finally:
            self._running -= 1
        if pending and not self._scheduled:
            self._scheduled = True
            self.executor.create_task(self._drain)

    def _drain(self) -> None:
        """Deliver what is left over, as an executor task (which must not raise: ``failed``)."""
        self._scheduled = False
        try:
            self._deliver()
        except BaseException as exc:  # noqa: BLE001 - spin re-raises it
            if not self.failed.done():
                self.failed.set_exception(exc)

    def stats(self) -> Dict[str, Any]:
        """Return counts by topic: published, also sent to DDS, delivered and dropped."""
        out: Dict[str, Any] = {}
        for route in self.routes:
            st = out.setdefault(route.publisher.topic_name,
                                {'published': 0, 'to_dds': 0, 'delivered': 0, 'dropped': 0})
            st['published'] += route.published
            st['to_dds'] += route.to_dds
        for entry in self.subs:
            st = out.setdefault(entry.subscription.topic_name,
                                {'published': 0, 'to_dds': 0, 'delivered': 0, 'dropped': 0})
            st['delivered'] += entry.delivered
            st['dropped'] += entry.dropped
        return out
