"""A lifecycle node that refuses a transition its current state lacks, as rclcpp does.

rclpy's ``LifecycleNode`` (7.1.x wheels) raises ``RCLError: Transition is not registered``
from its ``change_state`` service callback, and from ``trigger_configure()`` and the other
triggers, when the transition does not start at the current state (ros2/rclpy#1209, fixed
upstream by ros2/rclpy#1319). Raised in a service or timer callback, that error ends the
executor and the process: one bad request from anyone on the domain killed the rig and the
whole composed graph. :class:`ManagedNode` answers it with ``success = false`` (triggers
return ``FAILURE``), logs the refusal (at most once a second) and stays in its state.

The one place that depends on rclpy's internals: its private ``__change_state`` (name-mangled
:data:`CHANGE_STATE_ATTR`), through which both the service callback and every trigger pass.
``hoist_msgs_py/test/test_managed_node.py`` fails if a new rclpy renames it.
"""

from __future__ import annotations

from typing import Any, List, Tuple

from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
from rclpy.lifecycle.node import LifecycleNodeMixin

__all__ = ['CHANGE_STATE_ATTR', 'GUARDED', 'ManagedNode']

#: rclpy's private transition method (``LifecycleNodeMixin.__change_state``, name-mangled).
CHANGE_STATE_ATTR = '_LifecycleNodeMixin__change_state'


class ManagedNode(LifecycleNode):
    """``rclpy.lifecycle.LifecycleNode`` whose invalid transitions are refused, not raised.

    Same constructor. :attr:`refused_transitions` counts the refusals.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.refused_transitions = 0
        super().__init__(*args, **kwargs)

    def available_transition_ids(self) -> List[Tuple[int, str]]:
        """Return ``(id, label)`` of every transition that starts at the current state."""
        return [(t[0], t[1]) for t in self._state_machine.available_transitions]

    def _guarded_change_state(self, transition_id: int) -> TransitionCallbackReturn:
        available = self.available_transition_ids()
        if any(tid == transition_id for tid, _ in available):
            return getattr(super(), CHANGE_STATE_ATTR)(transition_id)
        self.refused_transitions += 1
        state = self._state_machine.current_state[1]
        self.get_logger().warning(
            f'lifecycle transition {transition_id} refused: not available from {state!r} '
            f'(available: {", ".join(f"{i} {lb}" for i, lb in available) or "none"}); '
            f'{self.refused_transitions} refused so far', throttle_duration_sec=1.0)
        return TransitionCallbackReturn.FAILURE


#: False if this rclpy lacks the internal (the guard then does nothing; the test says so).
GUARDED = callable(getattr(LifecycleNodeMixin, CHANGE_STATE_ATTR, None))
setattr(ManagedNode, CHANGE_STATE_ATTR, ManagedNode._guarded_change_state)
