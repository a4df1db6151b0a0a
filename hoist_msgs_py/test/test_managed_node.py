"""The one place that leans on rclpy's lifecycle internals: fails if a new rclpy moves them.

``hoist_msgs_py.managed_node`` wraps ``LifecycleNodeMixin.__change_state`` (name-mangled),
through which rclpy's ``change_state`` service callback and every ``trigger_*`` pass, because
the 7.1.x wheels raise ``RCLError`` there for a transition the current state lacks
(ros2/rclpy#1209). These checks fail when that is no longer what this rclpy does: then the
wrapper must be re-checked (or dropped, once the wheel has ros2/rclpy#1319).
"""

import inspect

import pytest


@pytest.fixture
def context(domain_lease):
    import rclpy
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_lease.domain_id,
               signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    yield ctx
    rclpy.try_shutdown(context=ctx)


@pytest.fixture
def domain_lease():
    from hoist_msgs_py.domains import allocate_domain
    with allocate_domain() as lease:
        yield lease


def test_the_wrapped_internal_is_where_rclpy_routes_every_transition():
    from rclpy.lifecycle.node import LifecycleNodeMixin

    from hoist_msgs_py.managed_node import CHANGE_STATE_ATTR, GUARDED, ManagedNode

    assert GUARDED, f'rclpy.lifecycle.LifecycleNodeMixin has no {CHANGE_STATE_ATTR}'
    # the service callback and the triggers call it (by its source: the route the guard needs)
    for name in ('_LifecycleNodeMixin__on_change_state', 'trigger_configure', 'trigger_cleanup',
                 'trigger_activate', 'trigger_deactivate', 'trigger_shutdown'):
        src = inspect.getsource(getattr(LifecycleNodeMixin, name))
        assert 'self.__change_state(' in src, name
    wrapped = getattr(LifecycleNodeMixin, CHANGE_STATE_ATTR)
    assert getattr(ManagedNode, CHANGE_STATE_ATTR) is not wrapped


def test_rclpy_s_own_node_still_raises_on_a_transition_the_state_lacks(context):
    """The bug the guard is for; when this fails, rclpy fixed it (ros2/rclpy#1319)."""
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
    from rclpy.lifecycle import LifecycleNode

    node = LifecycleNode('plain', context=context)
    try:
        with pytest.raises(_rclpy.RCLError, match='Transition is not registered'):
            node.trigger_activate()                 # unconfigured has no activate
        assert node._state_machine.current_state[1] == 'unconfigured'
    finally:
        node.destroy_node()


def test_the_managed_node_refuses_it_and_stays(context):
    from rclpy.lifecycle import TransitionCallbackReturn

    from hoist_msgs_py.managed_node import ManagedNode

    node = ManagedNode('managed', context=context)
    try:
        assert node.trigger_activate() == TransitionCallbackReturn.FAILURE
        assert node.trigger_cleanup() == TransitionCallbackReturn.FAILURE
        assert node._state_machine.current_state[1] == 'unconfigured'
        assert node.refused_transitions == 2
        assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
        assert node.trigger_configure() == TransitionCallbackReturn.FAILURE   # inactive now
        assert node._state_machine.current_state[1] == 'inactive'
        assert node.available_transition_ids() == [(2, 'cleanup'), (3, 'activate'),
                                                   (6, 'shutdown')]
    finally:
        node.destroy_node()
