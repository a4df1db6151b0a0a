"""The private rclpy attributes of hoist_msgs_py.rclpy_internals: fail here when rclpy changes."""

import pytest

from hoist_msgs_py.rclpy_internals import (RclpyInternalsError, parameter_overrides,
                                           time_source)


@pytest.fixture
def context():
    import rclpy
    from rclpy.context import Context

    from hoist_msgs_py.domains import allocate_domain
    with allocate_domain() as lease:
        ctx = Context()
        rclpy.init(context=ctx, domain_id=lease.domain_id,
                   args=['--ros-args', '-p', 'given:=2.5', '-p', 'use_sim_time:=true'])
        yield ctx
        rclpy.try_shutdown(context=ctx)


def test_the_overrides_a_node_started_with_are_read(context):
    from rclpy.node import Node
    node = Node('internals', context=context, start_parameter_services=False)
    try:
        given = parameter_overrides(node)
        assert given['given'].value == 2.5 and not node.has_parameter('given')
    finally:
        node.destroy_node()


def test_the_time_source_can_be_detached_and_clocks_attached(context):
    from rclpy.node import Node
    from rclpy.time_source import TimeSource
    node = Node('internals', context=context, start_parameter_services=False)
    try:
        source = time_source(node)
        assert isinstance(source, TimeSource)
        assert callable(source.detach_node) and callable(source.attach_clock)
    finally:
        node.destroy_node()


def test_a_missing_attribute_is_named():
    with pytest.raises(RclpyInternalsError, match='no Node._time_source'):
        time_source(object())
