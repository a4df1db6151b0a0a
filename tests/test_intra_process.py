"""Intra-process delivery (hoist_msgs_py.intra_process) with real rclpy nodes in this process.

A second rclpy context is a second DDS participant: the reader "in another process" of these
tests (the graph test in tests/test_graph_lockstep.py has a real one).
"""

from __future__ import annotations

import threading
import time

import pytest

from hoist_msgs_py.intra_process import EchoFilter, IntraProcess, local_pairs


def test_echo_filter_drops_each_noted_message_once_and_forgets_old_ones():
    f = EchoFilter(window=3)
    assert not f.is_echo(b'a')
    for m in (b'a', b'b', b'a'):
        f.expect(m)
    assert f.is_echo(b'a') and f.is_echo(b'a') and not f.is_echo(b'a')
    assert f.is_echo(b'b') and len(f) == 0
    for m in (b'1', b'2', b'3', b'4'):
        f.expect(m)
    assert not f.is_echo(b'1') and f.is_echo(b'4')


@pytest.fixture
def rcl(ros_env):
    """Two contexts on the test's domain: ``local`` (the container) and ``other``."""
    import rclpy

    made = {}
    for name in ('local', 'other'):
        ctx = rclpy.Context()
        rclpy.init(context=ctx, domain_id=int(ros_env['ROS_DOMAIN_ID']))
        made[name] = ctx
    nodes = []

    def node(name, ctx='local'):
        from rclpy.node import Node
        n = Node(name, context=made[ctx])
        nodes.append(n)
        return n
    yield made, node
    for n in nodes:
        n.destroy_node()
    for ctx in made.values():
        rclpy.try_shutdown(context=ctx)


def _qos(reliable=True, depth=10, transient=False):
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE if reliable
                      else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if transient
                      else DurabilityPolicy.VOLATILE)


def test_pairs_need_the_same_topic_and_type_a_qos_dds_matches_and_a_volatile_publisher(rcl):
    from std_msgs.msg import String

    _, node = rcl
    a, b = node('a'), node('b')
    pub = a.create_publisher(String, 'x', _qos())
    best_effort_pub = a.create_publisher(String, 'y', _qos(reliable=False))
    latched = a.create_publisher(String, 'z', _qos(transient=True))
    a.create_publisher(String, 'lonely', _qos())
    sub_x = b.create_subscription(String, 'x', lambda m: None, _qos(reliable=False))
    b.create_subscription(String, 'x', lambda m, info: None, _qos())         # message info
    b.create_subscription(String, 'y', lambda m: None, _qos())               # reliable
    b.create_subscription(String, 'z', lambda m: None, _qos(transient=True))
    pairs = local_pairs([a, b])
    assert [(p, s) for p, s in pairs] == [(pub, [sub_x])]
    assert best_effort_pub not in [p for p, _ in pairs] and latched not in [p for p, _ in pairs]


class _Graph:
    """A publisher node with a timer that publishes ``burst`` messages, a local and an
    outside subscriber, on one executor (the local context) and a second one (other)."""

    def __init__(self, rcl, depth=10, raw=False, outside=False):
        from rclpy.experimental import EventsExecutor
        from std_msgs.msg import String

        contexts, node = rcl
        self.String = String
        self.pub_node, self.sub_node = node('talker'), node('listener')
        self.pub = self.pub_node.create_publisher(String, 'chatter', _qos(depth=1000))
        self.got, self.outside_got = [], []
        self.inside_publish = False
        self.matched = []       # DDS's matched readers at each publish of burst()
        self.sub = self.sub_node.create_subscription(String, 'chatter', self._on_local,
                                                     _qos(depth=depth), raw=raw)
        self.executor = EventsExecutor(context=contexts['local'])
        for n in (self.pub_node, self.sub_node):
            self.executor.add_node(n)
        self.other_executor = None
        if outside:
            self.reader = node('outside', ctx='other')
            self.reader.create_subscription(String, 'chatter',
                                            lambda m: self.outside_got.append(m.data),
                                            _qos(depth=1000))
            self.other_executor = EventsExecutor(context=contexts['other'])
            self.other_executor.add_node(self.reader)
        self.intra = IntraProcess(self.executor, [self.pub_node, self.sub_node])

    def _on_local(self, msg):
        assert not self.inside_publish, 'a callback ran inside publish()'
        self.got.append(msg)

    def burst(self, n, start=0):
        """Publish n messages from one timer callback."""
        def fire():
            timer.cancel()
            self.inside_publish = True
            try:
                for i in range(start, start + n):
                    self.matched.append(self.pub.get_subscription_count())
                    self.pub.publish(self.String(data=str(i)))
            finally:
                self.inside_publish = False
        timer = self.pub_node.create_timer(0.001, fire)

    def spin(self, until, timeout_s=20.0):
        from rclpy.task import Future
        never = Future()
        end = time.monotonic() + timeout_s
        while time.monotonic() < end and not until():
            self.executor.spin_until_future_complete(never, timeout_sec=0.02)
            if self.other_executor is not None:
                self.other_executor.spin_until_future_complete(never, timeout_sec=0.02)
        return until()


def test_deliveries_are_queued_in_order_keep_the_depth_and_skip_dds_without_outside_readers(
        rcl):
    g = _Graph(rcl, depth=3)
    g.intra.attach()
    g.burst(5)
    assert g.spin(lambda: len(g.got) >= 3)
    g.spin(lambda: False, timeout_s=0.3)        # nothing more comes, not even over DDS
    assert [m.data for m in g.got] == ['2', '3', '4']
    (route,) = g.intra.routes
    # DDS gets a copy only while a reader besides the local one is matched (none is made here)
    to_dds = sum(n != 1 for n in g.matched)
    assert route.published == 5 and route.to_dds == to_dds, g.matched
    assert g.intra.stats()['/chatter'] == {'published': 5, 'to_dds': to_dds, 'delivered': 3,
                                           'dropped': 2}


def test_an_outside_reader_gets_every_message_and_the_local_one_each_message_once(rcl):
    g = _Graph(rcl, depth=1000, raw=True, outside=True)
    from rclpy.serialization import deserialize_message
    assert g.spin(lambda: g.pub.get_subscription_count() == 2)
    g.intra.attach()
    g.burst(200)
    assert g.spin(lambda: len(g.outside_got) >= 200 and len(g.got) >= 200)
    g.spin(lambda: False, timeout_s=0.3)        # the DDS copies have come and gone
    assert g.outside_got == [str(i) for i in range(200)]
    assert [deserialize_message(m, g.String).data for m in g.got] == [
        str(i) for i in range(200)]
    assert all(isinstance(m, bytes) for m in g.got)
    assert g.intra.routes[0].to_dds == 200


def test_a_publish_from_another_thread_goes_over_dds_and_arrives_once(rcl):
    g = _Graph(rcl)
    g.intra.attach()
    t = threading.Thread(target=lambda: g.pub.publish(g.String(data='t')))
    t.start()
    t.join()
    assert g.spin(lambda: len(g.got) >= 1)
    g.burst(1, start=1)
    assert g.spin(lambda: len(g.got) >= 2)
    g.spin(lambda: False, timeout_s=0.3)
    assert [m.data for m in g.got] == ['t', '1']
    assert g.intra.routes[0].published == 1


def test_an_exception_in_a_delivered_callback_is_raised_by_spin_and_detach_restores(rcl):
    from hoist_msgs_py.node_runtime import spin

    g = _Graph(rcl)
    original_callback = g.sub.callback
    g.intra.attach()
    assert g.sub.callback is not original_callback
    assert 'publish' in vars(g.pub)

    def boom(msg):
        raise ValueError(f'bad message {msg.data}')
    g.intra.subs[0].deliver = boom
    g.burst(1)
    with pytest.raises(ValueError, match='bad message 0'):
        spin(g.executor, [g.pub_node, g.sub_node], 0.05, until=g.intra.failed)
    g.intra.detach()
    assert g.sub.callback is original_callback and 'publish' not in vars(g.pub)


@pytest.mark.parametrize('stamp_ns', [0, 1, 999_999_999, 1_000_000_000, 123_456_789_012, -1,
                                      -1_500_000_000])
def test_the_clock_reader_gives_what_deserialize_message_gives(stamp_ns):
    from rclpy.serialization import deserialize_message
    from rosgraph_msgs.msg import Clock

    from hoist_msgs_py.cdr import encode_clock
    from hoist_msgs_py.intra_process import _converter

    read = _converter(Clock, deserialize_message)
    data = encode_clock(stamp_ns)
    assert read(data) == deserialize_message(data, Clock)
    big_endian = b'\x00\x00\x00\x00' + data[4:8][::-1] + data[8:12][::-1]
    assert read(big_endian) == deserialize_message(big_endian, Clock)


def test_what_a_callback_publishes_is_delivered_after_it_returns_without_a_task(rcl):
    """The nodes' own callbacks (here a timer made before attach) deliver what they published
    once they return; an exception of a delivered callback comes out of spin."""
    from hoist_msgs_py.node_runtime import spin

    g = _Graph(rcl)
    fired, matched = [], []

    def tick():
        if len(fired) < 3:
            fired.append(1)
            matched.append(g.pub.get_subscription_count())
            g.inside_publish = True
            g.pub.publish(g.String(data=str(len(fired))))
            g.inside_publish = False
    g.pub_node.create_timer(0.002, tick)
    tasks = []

    class Counting:
        def create_task(self, fn):
            tasks.append(fn)
            return g.executor.create_task(fn)
    g.intra.executor = Counting()
    g.intra.attach()
    assert g.spin(lambda: len(g.got) >= 3)
    assert [m.data for m in g.got] == ['1', '2', '3'] and tasks == []
    # DDS gets a copy exactly when a reader besides the local one was matched (none is made
    # here; a participant left on the domain by someone else would be one)
    assert g.intra.routes[0].to_dds == sum(n != 1 for n in matched), matched

    def boom(msg):
        raise ValueError('bad delivery')
    g.intra.subs[0].deliver = boom
    fired.clear()
    with pytest.raises(ValueError, match='bad delivery'):
        spin(g.executor, [g.pub_node, g.sub_node], 0.05, until=g.intra.failed)
