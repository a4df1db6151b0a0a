"""Conversion between channel records (``sensor_msgs/JointState``) and numpy vectors.

:func:`to_msg` builds a message (it imports ``sensor_msgs``); :func:`from_msg` reads any object
with ``header.stamp``, ``name`` and ``position``, so it works on rclpy messages and on messages
deserialised from a bag by rosbags alike.
"""

from __future__ import annotations

import math
from typing import Any, Sequence, Tuple

import numpy as np

from hoist_msgs_py.contract import SAMPLE_PERIOD_S, Topic


class RecordError(ValueError):
    """A message does not match the contract of its topic."""


def to_msg(topic: Topic, stamp_ns: int, values: Sequence[float]) -> Any:
    """Build the ``JointState`` record of ``topic`` for one sample.

    Parameters
    ----------
    topic : Topic
        A channel-record topic of :mod:`hoist_msgs_py.contract`.
    stamp_ns : int
        Sample time in nanoseconds (``contract.stamp_to_ns(k)``).
    values : sequence of float
        One value per channel, in contract order.

    Returns
    -------
    sensor_msgs.msg.JointState
    """
    from sensor_msgs.msg import JointState

    if len(values) != len(topic.channels):
        raise RecordError(f'{topic.name}: {len(values)} values for {len(topic.channels)} '
                          f'channels ({", ".join(topic.channel_names)})')
    msg = JointState()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(stamp_ns), 1_000_000_000)
    msg.name = list(topic.channel_names)
    msg.position = [float(v) for v in values]
    return msg


def stamp_ns_of(msg: Any) -> int:
    """Return the header stamp of a message in integer nanoseconds."""
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def sample_of(msg: Any, dt_s: float = SAMPLE_PERIOD_S) -> int:
    """Return the sample index ``k`` a record is stamped with."""
    return int(round(stamp_ns_of(msg) / (dt_s * 1e9)))


def from_msg(topic: Topic, msg: Any, *, require_finite: bool = False) -> Tuple[int, np.ndarray]:
    """Read a channel record of ``topic``.

    Parameters
    ----------
    topic : Topic
        The contract topic the message came on.
    msg : JointState-like
        Any object with ``header.stamp``, ``name`` and ``position``.
    require_finite : bool
        Reject NaN and infinite values too.

    Returns
    -------
    stamp_ns : int
        The header stamp in nanoseconds.
    values : numpy.ndarray
        The channel values in contract order (float64).

    Raises
    ------
    RecordError
        If the names or the number of values differ from the contract, or (with
        ``require_finite``) a value is not finite.
    """
    names = tuple(msg.name)
    if names != topic.channel_names:
        raise RecordError(f'{topic.name}: channel names {list(names)} differ from the contract '
                          f'{list(topic.channel_names)}')
    values = np.asarray(msg.position, dtype=np.float64)
    if values.shape != (len(topic.channels),):
        raise RecordError(f'{topic.name}: {values.size} values in position[] for '
                          f'{len(topic.channels)} channels')
    if require_finite and not all(math.isfinite(v) for v in values):
        bad = [n for n, v in zip(names, values) if not math.isfinite(v)]
        raise RecordError(f'{topic.name}: non-finite value in {", ".join(bad)}')
    return stamp_ns_of(msg), values
