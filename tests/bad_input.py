"""The one table of bad channel records every subscriber of the project is tested with.

:data:`BAD_KINDS` names each kind of record a faulty client may publish on a sample topic
(``sensor_msgs/JointState`` of the contract) and the class of what a node must do with it:

- ``'stale'``: a stamp before time 0 (``sec = -1``); refused;
- ``'future'``: a stamp far ahead of the stream (10 s, 28 h, 2^31-1 s); refused;
- ``'malformed'``: names or number of values not the contract's; refused;
- ``'nonfinite'``: a NaN or infinite value; refused;
- ``'valid'``: an edge of the valid (subnormal values): used like any sample.

:func:`bad_messages` builds them for one topic and one good sample. The rig conformance suite
sends the refused ones to the rig's command topic (its counters: :data:`RIG_COUNTER`), the
bad-input tests (``tests/test_bad_input.py``) every kind to every subscribed topic of the
observers, the controller, the recorder and the live view.
"""

from __future__ import annotations

import math
from typing import Any, Dict, List, Sequence, Tuple

from hoist_msgs_py.contract import Topic

__all__ = ['BAD_KINDS', 'REFUSED', 'RIG_COUNTER', 'SUBNORMAL', 'bad_messages',
           'refused_kinds']

#: Kind -> class (see the module docstring), in the order :func:`bad_messages` builds them.
BAD_KINDS: Dict[str, str] = {
    'negative stamp (sec = -1)': 'stale',
    'stamped 10 s ahead': 'future',
    'stamped 28 h ahead': 'future',
    'stamped 2^31-1 s': 'future',
    'wrong channel names': 'malformed',
    'a channel name twice': 'malformed',
    'no values': 'malformed',
    'one value': 'malformed',
    'three values': 'malformed',
    'fifty values': 'malformed',
    'one channel more': 'malformed',
    'empty message': 'malformed',
    'a NaN value': 'nonfinite',
    'an infinite value': 'nonfinite',
    'a -inf value': 'nonfinite',
    'subnormal values': 'valid',
}
#: The classes a node refuses.
REFUSED = ('stale', 'future', 'malformed', 'nonfinite')
#: Class -> the counter of the rig's status it raises by one.
RIG_COUNTER = {'stale': 'stale', 'future': 'future', 'malformed': 'rejected_malformed',
               'nonfinite': 'rejected_nonfinite'}
#: The smallest positive subnormal double and one near the normal range.
SUBNORMAL = (5e-324, -2.225e-308)


def refused_kinds() -> List[str]:
    """Return the kinds of :data:`BAD_KINDS` a node must refuse."""
    return [k for k, cls in BAD_KINDS.items() if cls in REFUSED]


def bad_messages(topic: Topic, stamp_ns: int, values: Sequence[float],
                 kinds: Sequence[str] = tuple(BAD_KINDS)) -> List[Tuple[str, Any]]:
    """Return ``(kind, JointState)`` of ``kinds`` for the good sample (``stamp_ns``, ``values``).

    Every record but the stamped ones carries ``stamp_ns``; the valid kind
    (``'subnormal values'``) is a sample of its own: send it in place of a good one.
    """
    from sensor_msgs.msg import JointState

    from hoist_msgs_py.records import to_msg

    n = len(topic.channels)
    good = [float(v) for v in values]

    def record(vals: Sequence[float] = good, names: Sequence[str] = topic.channel_names,
               stamp: int = stamp_ns) -> Any:
        msg = to_msg(topic, max(stamp, 0), good)
        msg.name = list(names)
        msg.position = [float(v) for v in vals]
        return msg

    def stamped(sec: int) -> Any:
        msg = record()
        msg.header.stamp.sec, msg.header.stamp.nanosec = sec, 0
        return msg

    def counted(m: int) -> Any:
        assert m != n, (topic.name, m)
        return record([0.25] * m)

    def replaced(value: float) -> Any:
        return record([value] + good[1:])

    empty = JointState()
    empty.header.stamp.sec, empty.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    names = list(topic.channel_names)
    build = {
        'negative stamp (sec = -1)': lambda: stamped(-1),
        'stamped 10 s ahead': lambda: record(stamp=stamp_ns + 10 * 10**9),
        'stamped 28 h ahead': lambda: record(stamp=stamp_ns + 28 * 3600 * 10**9),
        'stamped 2^31-1 s': lambda: stamped(2**31 - 1),
        'wrong channel names': lambda: record(names=[f'channel_{i}' for i in range(n)]),
        'a channel name twice': lambda: record(names=[names[0]] + names[:-1]),
        'no values': lambda: record([]),
        'one value': lambda: counted(1),
        'three values': lambda: counted(3),
        'fifty values': lambda: counted(50),
        'one channel more': lambda: record(good + [0.25], names + [f'{names[-1]}_extra']),
        'empty message': lambda: empty,
        'a NaN value': lambda: replaced(math.nan),
        'an infinite value': lambda: replaced(math.inf),
        'a -inf value': lambda: replaced(-math.inf),
        'subnormal values': lambda: record([SUBNORMAL[i % 2] for i in range(n)]),
    }
    assert list(build) == list(BAD_KINDS)
    return [(kind, build[kind]()) for kind in kinds]
