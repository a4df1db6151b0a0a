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
from collections import deque
from typing import Dict, List, Optional, Sequence

from hoist_bags.bag_reader import BagError, BagSource
from hoist_bags.bag_writer import encode_clock
from hoist_msgs_py.cdr import CdrError, decode_joint_state
from hoist_msgs_py.contract import (ALL_TOPICS, CLOCK, DEFAULT_NAMESPACE, FUTURE_LIMIT_S,
                                    RECORD_TOPICS, Topic)
from hoist_msgs_py.node_runtime import FUTURE_RESYNC_SAMPLES
from hoist_msgs_py.records import RecordCodec, RecordError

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


class ReplayPacer:
    """Which recorded messages are due: the pacing of a replay, without ROS and without waits.

    Messages of ``topics`` are due at their log time (the sample stamp) scaled by ``rate``,
    counted from the first message after ``start_offset_s`` (the timeline starts with it); a
    ``/clock`` of the stamp goes out before the first message of each new stamp. With ``loop``
    the bag starts again at the end (``/clock`` jumps back).

    Parameters
    ----------
    source : BagSource
        The bag.
    topics : sequence of Topic
        Topics to republish (``/clock`` is synthesized, not replayed).
    rate : float
        Speed factor (> 0).
    start_offset_s : float
        Seconds of the bag to skip.
    loop : bool
        Start again at the end.
    """

    def __init__(self, source: BagSource, topics: Sequence[Topic], rate: float,
                 start_offset_s: float, loop: bool) -> None:
        self._source = source
        self._wanted = set(topics)
        self._rate = rate
        self._offset_ns = int(round(start_offset_s * 1e9))
        self._loop = loop
        self.counts = {t.name: 0 for t in topics}
        self.counts[CLOCK.name] = 0
        #: Messages left out, by reason (see :meth:`_advance`); the last one's text.
        self.dropped = {'unreadable': 0, 'bad log time': 0}
        self.last_drop = ''
        self.done = False
        self._it = None
        self._msg = None
        self._first: Optional[int] = None
        self._last_clock: Optional[int] = None
        self._prev_ns: Optional[int] = None
        self._ahead: deque = deque()
        self._jump_ns = int(round(FUTURE_LIMIT_S * 1e9))
        self._codecs = {t: RecordCodec(t) for t in topics if t in RECORD_TOPICS}
        self._wall0 = 0.0

    def _next(self, new_pass: bool = True):
        """Return the next wanted message of the bag; None at the end.

        At the end of a pass a looping replay starts the next one if ``new_pass``.
        """
        if self._ahead:
            return self._ahead.popleft()
        while True:
            if self._it is None:
                if not new_pass:
                    return None
                self._it = iter(self._source.messages())
                self._first = None
                self._last_clock = None
                self._prev_ns = None
            for topic, log_ns, data in self._it:
                if self._first is None:
                    self._first = log_ns + self._offset_ns
                if log_ns >= self._first and topic in self._wanted:
                    return topic, log_ns, data
            if not self._loop or self._last_clock is None or not new_pass:
                return None
            self._it = None                     # loop: the next pass

    def _advance(self):
        """Return the next message to replay; None at the end.

        Left out and counted (:attr:`dropped`): a channel record that is no JointState
        (``'unreadable'``: a corrupt bag), and a message logged more than
        :data:`hoist_msgs_py.contract.FUTURE_LIMIT_S` after the one before unless the
        next :data:`~hoist_msgs_py.node_runtime.FUTURE_RESYNC_SAMPLES` - 1 follow it there
        (``'bad log time'``: a corrupt time would stall the replay for as long).
        """
        while True:
            msg = self._next()
            if msg is None:
                return None
            topic, log_ns, data = msg
            codec = self._codecs.get(topic)
            if codec is not None and not _readable(codec, data):
                self._drop('unreadable', f'a {topic.name} message logged at {log_ns} ns '
                           'is not a JointState')
                continue
            prev = self._prev_ns
            if prev is not None and log_ns > prev + self._jump_ns:
                after = []
                while len(after) < FUTURE_RESYNC_SAMPLES - 1:
                    nxt = self._next(new_pass=False)
                    if nxt is None:
                        break
                    after.append(nxt)
                self._ahead.extendleft(reversed(after))
                if len(after) < FUTURE_RESYNC_SAMPLES - 1 or \
                        not all(log_ns <= a[1] <= log_ns + self._jump_ns for a in after):
                    self._drop('bad log time', f'a {topic.name} message logged at {log_ns} '
                               f'ns, {(log_ns - prev) * 1e-9:.3g} s after the one before')
                    continue
            self._prev_ns = log_ns
            return msg

    def _drop(self, reason: str, text: str) -> None:
        self.dropped[reason] += 1
        self.last_drop = text

    def step(self, pubs: Dict[Topic, object], clock_pub: object, ok=lambda: True,
             clock=time.monotonic) -> Optional[float]:
        """Publish every message due by ``clock()`` (read per message); return s to the next.

        None once the bag (or ``ok()``, checked after each message) has ended the replay.
        """
        while not self.done:
            if self._msg is None:
                self._msg = self._advance()
                if self._msg is None:
                    self.done = True
                    break
            topic, log_ns, data = self._msg
            now = clock()
            elapsed = (log_ns - self._first) * 1e-9 / self._rate
            if self._last_clock is None:
                self._wall0 = now - elapsed      # the timeline starts with the first message
            delay = self._wall0 + elapsed - now
            if delay > 2e-4:
                return delay
            if log_ns != self._last_clock:
                clock_pub.publish(encode_clock(log_ns))
                self.counts[CLOCK.name] += 1
                self._last_clock = log_ns
            pubs[topic].publish(bytes(data))
            self.counts[topic.name] += 1
            self._msg = None
            if not ok():
                self.done = True
        return None


def _readable(codec: RecordCodec, data: bytes) -> bool:
    """Return whether ``data`` is a JointState (the contract's layout, or any other)."""
    try:
        codec.decode(data)
        return True
    except RecordError:
        pass
    try:
        decode_joint_state(bytes(data))     # recorded off the contract: replayed as it is
        return True
    except CdrError:
        return False


def make_replay_node(args: argparse.Namespace, probe: BagSource, topics: Sequence[Topic]):
    """Return the ``replay`` node for the parsed flags (rclpy is imported here, not above).

    It waits (``--wait-for-subscribers``, up to 30 s, then exit 1) and ``--delay`` seconds,
    republishes the bag on a 1 ms steady timer and, 0.3 s after the last message (so reliable
    subscribers take the last samples), sets ``exit_code`` 0; a bag that turns out unreadable
    gives ``hoist-replay: <why>`` on stderr and exit 2. A bag cut short or corrupt is replayed
    up to where it stops, said in a warning; a message that is no JointState or whose log time
    jumps far ahead is left out and counted (a warning at most once a second); a bag of which
    nothing could be replayed exits 2.
    """
    from rclpy.clock import Clock, ClockType
    from rclpy.node import Node

    from hoist_msgs_py.node_runtime import quiet_at_shutdown
    from hoist_bags.recorder_node import message_class
    from hoist_msgs_py.ros_qos import qos_profile

    class ReplayNode(Node):
        """Publishers of the chosen topics and ``/clock``, paced by a :class:`ReplayPacer`."""

        def __init__(self) -> None:
            super().__init__('replay', namespace=DEFAULT_NAMESPACE)
            self.exit_code: Optional[int] = None
            self._args = args
            self._replayed = list(topics)
            self.pubs = {t: self.create_publisher(message_class(t.msg_type), t.name,
                                                  qos_profile(t.qos, _depth(t)))
                         for t in self._replayed}
            self.clock_pub = self.create_publisher(message_class(CLOCK.msg_type), CLOCK.name,
                                                   qos_profile(CLOCK.qos))
            self.pacer = ReplayPacer(probe, self._replayed, args.rate, args.start_offset,
                                     args.loop)
            self._t0 = time.monotonic()
            self._t_start: Optional[float] = None
            self._t_end: Optional[float] = None
            self._probe = probe
            self._dropped_said = 0
            self.create_timer(0.001, quiet_at_shutdown(self, self._tick),
                              clock=Clock(clock_type=ClockType.STEADY_TIME))

        def _drop_text(self) -> str:
            return ', '.join(f'{n} messages ({why})' for why, n in self.pacer.dropped.items()
                             if n)

        def _tick(self) -> None:
            now = time.monotonic()
            log = self.get_logger()
            if self._t_end is not None:
                if now >= self._t_end:
                    self.exit_code = 0
                    if not any(self.pacer.counts.values()) and any(self.pacer.dropped.values()):
                        print(f'hoist-replay: {self._args.bag}: no readable message to replay '
                              f'(left out {self._drop_text()})', file=sys.stderr)
                        self.exit_code = EXIT_BAD_INPUT
                return
            if self._t_start is None:
                n = self._args.wait_for_subscribers
                lead = self.pubs[self._replayed[0]]
                if n > 0 and lead.get_subscription_count() < n:
                    if now - self._t0 > 30.0:
                        log.error(f'--wait-for-subscribers {n}: {self._replayed[0].name} has '
                                  f'{lead.get_subscription_count()} subscribers after 30 s')
                        self.exit_code = 1
                    return
                self._t_start = now + self._args.delay
                return
            if now < self._t_start:
                return
            if self.pacer.counts[CLOCK.name] == 0 and not self.pacer.done:
                log.info(f'replaying {", ".join(t.name for t in self._replayed)} of '
                         f'{self._args.bag} (recorded under {self._probe.info.namespace}) at '
                         f'rate {self._args.rate:g}')
            try:
                self.pacer.step(self.pubs, self.clock_pub)
            except BagError as err:
                print(f'hoist-replay: {err}', file=sys.stderr)
                self.exit_code = EXIT_BAD_INPUT
                return
            dropped = sum(self.pacer.dropped.values())
            if dropped > self._dropped_said:
                self._dropped_said = dropped
                log.warning(f'left out {self._drop_text()} so far; the last: '
                            f'{self.pacer.last_drop}', throttle_duration_sec=1.0)
            if self.pacer.done:
                text = 'replayed ' + ', '.join(f'{k} {v}' for k, v in self.pacer.counts.items())
                if dropped:
                    text += f'; left out {self._drop_text()} of the bag'
                if self._probe.info.note:
                    text += (f'; the bag is cut short or corrupt: {self._probe.info.note} '
                             '(what came before was replayed)')
                (log.warning if dropped or self._probe.info.note else log.info)(text)
                self._t_end = now + 0.3    # let reliable subscribers take the last samples

    return ReplayNode()


def _depth(t: Topic) -> Optional[int]:
    """Deeper history than the contract's on reliable topics (same offered policies).

    A subscriber that falls briefly behind gets the samples late instead of never.
    """
    return PUBLISHER_DEPTH if t.qos.reliability == 'reliable' else None


def main(argv: Optional[List[str]] = None) -> int:
    """Run ``hoist-replay``; return the exit code (0 done, 2 bad flag or bag)."""
    from rclpy.utilities import remove_ros_args

    from hoist_msgs_py.node_runtime import run_node

    argv = list(sys.argv if argv is None else argv)
    args = build_parser().parse_args(remove_ros_args(argv)[1:])
    try:
        probe = BagSource(args.bag, namespace=args.namespace)
        topics = select_topics(args.topics, list(probe.info.topics))
    except (BagError, ReplayError) as err:
        print(f'hoist-replay: {err}', file=sys.stderr)
        return EXIT_BAD_INPUT
    replayed = [t for t in topics if t is not CLOCK]
    return run_node('hoist-replay', lambda: make_replay_node(args, probe, replayed), argv,
                    refuse=(BagError, ReplayError), own_flags=True)


def replay(source: BagSource, topics: Sequence[Topic], pubs: Dict[Topic, object],
           clock_pub: object, rate: float, start_offset_s: float, loop: bool,
           ok=lambda: True) -> Dict[str, int]:
    """Publish the messages of ``source`` paced by their log times; return counts per topic.

    The blocking form of :class:`ReplayPacer` (same parameters; it sleeps until each message
    is due): ``pubs`` maps each topic to anything with ``publish(bytes)``, ``clock_pub``
    publishes ``/clock``, and ``ok()`` (rclpy.ok) returning False stops it.
    """
    pacer = ReplayPacer(source, topics, rate, start_offset_s, loop)
    while True:
        delay = pacer.step(pubs, clock_pub, ok)
        if delay is None:
            return pacer.counts
        time.sleep(delay)
