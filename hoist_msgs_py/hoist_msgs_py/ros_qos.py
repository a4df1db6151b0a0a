"""rclpy QoS profiles of the contract (the one place a :class:`QosSpec` becomes a QoSProfile)."""

from __future__ import annotations

from typing import Optional

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from hoist_msgs_py.contract import QosSpec


def qos_profile(spec: QosSpec, depth: Optional[int] = None) -> QoSProfile:
    """Return the rclpy QoS profile of a contract :class:`QosSpec`.

    Parameters
    ----------
    spec : QosSpec
        The contract's QoS of a topic.
    depth : int, optional
        History depth to use instead of the contract's (a subscriber may keep more).
    """
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth or spec.depth,
        reliability=(ReliabilityPolicy.RELIABLE if spec.reliability == 'reliable'
                     else ReliabilityPolicy.BEST_EFFORT),
        durability=(DurabilityPolicy.TRANSIENT_LOCAL if spec.durability == 'transient_local'
                    else DurabilityPolicy.VOLATILE))
