"""``hoist-replay``: republish a recorded bag with its original timing, and ``/clock``.

The node ``replay`` (namespace ``/hoist`` unless remapped with ``--ros-args -r __ns:=/x``)
publishes the recorded contract topics of a bag, found under whatever namespace they were
recorded in, under its own namespace, paced by their log times (the sample stamps) scaled by
``--rate``. Before the messages of each new stamp it publishes ``/clock`` = that stamp, so nodes
with ``use_sim_time`` run on the recorded time: the ``tdo``, ``cdo`` and ``controller`` nodes
can be run again on a recorded run (for example the TDO with another lambda), recorded again
and compared with ``hoist-analyze``. Messages are republished as the recorded CDR bytes.

Example::

    hoist-replay bags/run1 --topics rig/measurement rig/applied_voltage --rate 0.5

``/diagnostics`` (the original nodes' status) is not replayed unless named in ``--topics``;
the recorded ``/clock`` is replaced by the one synthesized from the log times. With ``--loop``
the bag restarts from the beginning: ``/clock`` then jumps back to the first stamp.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from typing import Dict, List, Optional, Sequence

from hoist_msgs_py import dds_transport
from hoist_msgs_py.bag_reader import BagError, BagSource
from hoist_msgs_py.bag_writer import encode_clock
from hoist_msgs_py.contract import ALL_TOPICS, CLOCK, DEFAULT_NAMESPACE, RECORD_TOPICS, Topic

EXIT_BAD_INPUT = 2
#: History depth of the republished reliable topics.
PUBLISHER_DEPTH = 1000


class ReplayError(ValueError):
    """A flag or the bag cannot be replayed; the message says why."""


def _positive(value: str) -> float:
    try:
        x = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f'{value!r} is not a number') from None
    if not (math.isfinite(x) and x > 0):
        raise argparse.ArgumentTypeError(f'must be a finite number > 0, got {value}')
    return x


def _non_negative(value: str) -> float:
    try:
        x = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f'{value!r} is not a number') from None
    if not (math.isfinite(x) and x >= 0):
        raise argparse.ArgumentTypeError(f'must be a finite number >= 0, got {value}')
    return x


def build_parser() -> argparse.ArgumentParser:
    """Return the command-line parser of ``hoist-replay``."""
    parser = argparse.ArgumentParser(
        prog='hoist-replay', description='Republish a recorded bag with its original timing '
        '(scaled by --rate) and /clock. ROS arguments go after --ros-args.')
    parser.add_argument('bag', help='bag directory (or .mcap file), complete or cut short')
    parser.add_argument('--rate', type=_positive, default=1.0,
                        help='playback speed factor (2: twice as fast), > 0; default 1')
    parser.add_argument('--loop', action='store_true', help='start again at the end')
    parser.add_argument('--start-offset', type=_non_negative, default=0.0, metavar='S',
                        help='skip the first S seconds of the bag')
    parser.add_argument('--topics', nargs='+', metavar='TOPIC',
                        help='contract topics to republish (e.g. rig/measurement '
                        'rig/applied_voltage); default: every channel-record topic in the bag')
    parser.add_argument('--delay', type=_non_negative, default=0.5, metavar='S',
                        help='wait S wall seconds before the first message (discovery); '
                        'default 0.5')
    parser.add_argument('--wait-for-subscribers', type=int, default=0, metavar='N',
                        help='before starting, wait (up to 30 s) until the first '
                        'republished topic (rig/measurement if replayed) has N subscribers')
    parser.add_argument('--namespace', default=None,
                        help='namespace of the recorded topics if the bag holds several')
    return parser


def select_topics(names: Optional[Sequence[str]], available: Sequence[Topic]) -> List[Topic]:
    """Return the contract topics named in ``--topics`` (all record topics if None).

    Raises
    ------
    ReplayError
        For a name that is no contract topic or is not in the bag.
    """
    if not names:
        chosen = [t for t in RECORD_TOPICS if t in available]
        if not chosen:
            raise ReplayError('the bag holds no channel-record topic of the contract')
        return chosen
    known = {t.name: t for t in ALL_TOPICS}
    known.update({t.name.lstrip('/'): t for t in ALL_TOPICS})
    chosen = []
    for name in names:
        topic = known.get(name) or next(
            (t for t in ALL_TOPICS if not t.name.startswith('/') and name.endswith('/' + t.name)),
            None)
        if topic is None:
            raise ReplayError(f'--topics: {name!r} is not a contract topic; choose from '
                              f'{", ".join(t.name for t in ALL_TOPICS)}')
        if topic is not CLOCK and topic not in available:
            raise ReplayError(f'--topics: {topic.name} is not in the bag (it has '
                              f'{", ".join(t.name for t in available) or "no contract topic"})')
        if topic not in chosen:
            chosen.append(topic)
    return chosen


def main(argv: Optional[List[str]] = None) -> int:
    """Run ``hoist-replay``; return the exit code (0 done, 2 bad flag or bag)."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.node import Node
    from rclpy.utilities import remove_ros_args

    from hoist_msgs_py.recorder_node import message_class
    from hoist_msgs_py.ros_qos import qos_profile

    argv = list(sys.argv if argv is None else argv)
    args = build_parser().parse_args(remove_ros_args(argv)[1:])
    try:
        probe = BagSource(args.bag, namespace=args.namespace)
        topics = select_topics(args.topics, list(probe.info.topics))
    except (BagError, ReplayError) as err:
        print(f'hoist-replay: {err}', file=sys.stderr)
        return EXIT_BAD_INPUT
    replayed = [t for t in topics if t is not CLOCK]
    dds_transport.configure()
    rclpy.init(args=argv)
    node = None
    try:
        node = Node('replay', namespace=DEFAULT_NAMESPACE)
        log = node.get_logger()

        def depth(t: Topic):
            # Deeper history than the contract's on reliable topics: a subscriber that falls
            # briefly behind gets the samples late instead of never (same offered policies).
            return PUBLISHER_DEPTH if t.qos.reliability == 'reliable' else None

        pubs = {t: node.create_publisher(message_class(t.msg_type), t.name,
                                         qos_profile(t.qos, depth(t)))
                for t in replayed}
        clock_pub = node.create_publisher(message_class(CLOCK.msg_type), CLOCK.name,
                                          qos_profile(CLOCK.qos))
        if args.wait_for_subscribers > 0:
            deadline = time.monotonic() + 30.0
            lead = pubs[replayed[0]]
            while lead.get_subscription_count() < args.wait_for_subscribers:
                if time.monotonic() > deadline:
                    log.error(f'--wait-for-subscribers {args.wait_for_subscribers}: '
                              f'{replayed[0].name} has {lead.get_subscription_count()} '
                              'subscribers after 30 s')
                    return 1
                time.sleep(0.02)
        time.sleep(args.delay)
        log.info(f'replaying {", ".join(t.name for t in replayed)} of {args.bag} '
                 f'(recorded under {probe.info.namespace}) at rate {args.rate:g}')
        counts = replay(probe, replayed, pubs, clock_pub, args.rate, args.start_offset,
                        args.loop, rclpy.ok)
        log.info('replayed ' + ', '.join(f'{k} {v}' for k, v in counts.items()))
        time.sleep(0.3)   # let reliable subscribers take the last samples
    except BagError as err:
        print(f'hoist-replay: {err}', file=sys.stderr)
        return EXIT_BAD_INPUT
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


def replay(source: BagSource, topics: Sequence[Topic], pubs: Dict[Topic, object],
           clock_pub: object, rate: float, start_offset_s: float, loop: bool,
           ok=lambda: True) -> Dict[str, int]:
    """Publish the messages of ``source`` paced by their log times; return counts per topic.

    Parameters
    ----------
    source : BagSource
        The bag.
    topics : sequence of Topic
        Topics to republish (``/clock`` is synthesized, not replayed).
    pubs : dict
        ``{topic: publisher}`` (anything with ``publish(bytes)``).
    clock_pub : publisher
        Publisher of ``/clock``.
    rate : float
        Speed factor (> 0).
    start_offset_s : float
        Seconds of the bag to skip.
    loop : bool
        Start again at the end, until ``ok()`` turns false.
    ok : callable
        Returns False to stop (rclpy.ok).
    """
    wanted = set(topics)
    counts = {t.name: 0 for t in topics}
    counts[CLOCK.name] = 0
    sleep, monotonic = time.sleep, time.monotonic
    while True:
        first: Optional[int] = None
        last_clock = None
        wall0 = 0.0
        for topic, log_ns, data in source.messages():
            if first is None:
                first = log_ns + int(round(start_offset_s * 1e9))
            if log_ns < first or topic not in wanted:
                continue
            elapsed = (log_ns - first) * 1e-9 / rate
            if last_clock is None:
                wall0 = monotonic() - elapsed    # the timeline starts with the first message
            delay = wall0 + elapsed - monotonic()
            if delay > 2e-4:
                sleep(delay)
            if log_ns != last_clock:
                clock_pub.publish(encode_clock(log_ns))
                counts[CLOCK.name] += 1
                last_clock = log_ns
            pubs[topic].publish(bytes(data))
            counts[topic.name] += 1
            if not ok():
                return counts
        if not loop or last_clock is None or not ok():
            return counts
