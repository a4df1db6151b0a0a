"""Rig, tdo, cdo and controller as four nodes in one process on one executor.

No node spins (the node runtime's rule): the process owns the executor, so the whole lock-step
graph runs in one ``spin`` call and still computes what the offline runner computes, bit for
bit. This is what the composition of several nodes in one process builds on.
"""

import numpy as np

from hoist_msgs_py import contract
from hoist_msgs_py.contract import RIG_APPLIED, RIG_MEASUREMENT, VALVE_COMMAND


def test_four_nodes_share_one_executor_and_equal_offline(ros_env, tiny_scenario):
    import rclpy
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import JointState

    from hoist_control.controller_node import ControllerNode
    from hoist_experiments.offline import run_offline
    from hoist_msgs_py.node_runtime import make_executor, spin
    from hoist_msgs_py.records import from_msg, sample_of
    from hoist_msgs_py.ros_qos import qos_profile
    from hoist_observers.cdo_node import CdoNode
    from hoist_observers.tdo_node import TdoNode
    from hoist_plant.backend import SimBackend
    from hoist_plant.rig_node import RigNode

    scenario = tiny_scenario
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(ros_env['ROS_DOMAIN_ID']),
               signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    design = [Parameter(f'design.{k}', value=float(v)) for k, v in scenario.design.items()]
    nodes = []
    try:
        rig = RigNode(SimBackend(scenario), context=ctx, parameter_overrides=[
            Parameter('start.measurement_subscribers', value=4),
            Parameter('start.command_publishers', value=1),
            Parameter('start.settle_s', value=0.5), Parameter('start.timeout_s', value=30.0),
            Parameter('command_timeout_s', value=10.0), Parameter('exit_at_end', value=True),
            Parameter('exit_linger_s', value=0.2)])
        nodes = [rig, TdoNode(context=ctx, parameter_overrides=design),
                 CdoNode(context=ctx, parameter_overrides=design),
                 ControllerNode(context=ctx, parameter_overrides=design + [
                     Parameter('controller', value='mdobc'),
                     Parameter('estimate_timeout_s', value=2.0)])]
        listener = rclpy.create_node('listener', namespace=contract.DEFAULT_NAMESPACE,
                                     context=ctx)
        nodes.append(listener)
        seen = {RIG_MEASUREMENT.name: {}, VALVE_COMMAND.name: {}, RIG_APPLIED.name: {}}
        q = qos_profile(contract.SAMPLE_QOS)
        for topic in (RIG_MEASUREMENT, VALVE_COMMAND, RIG_APPLIED):
            listener.create_subscription(
                JointState, topic.name,
                lambda m, t=topic: seen[t.name].__setitem__(sample_of(m), from_msg(t, m)[1]), q)
        ex = make_executor('events', ctx)
        for node in nodes:
            ex.add_node(node)
        rc = spin(ex, [rig], 0.1)                    # one process, one executor, five nodes
        assert rc == 0
        # The linger was spent inside spin; take what is still in flight.
        for _ in range(20):
            ex.spin_once(timeout_sec=0.01)
        ex.shutdown()
    finally:
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    offline = run_offline(scenario, 'mdobc')
    n = offline.series[RIG_MEASUREMENT.name].values.shape[0]
    assert rig.k == n
    for topic in (RIG_MEASUREMENT, VALVE_COMMAND, RIG_APPLIED):
        got = seen[topic.name]
        assert sorted(got) == list(range(n)), topic.name
        values = np.array([got[k] for k in range(n)])
        ref = offline.series[topic.name].values
        cols = slice(0, 2) if topic is RIG_APPLIED else slice(None)
        assert np.array_equal(values[:, cols], ref[:, cols]), topic.name
