"""Micro-benchmarks behind figures in docs/: the rig model's step, the bag writer, rclpy.

Prints, with the load average (the machine is often shared):

- ``rig step``: :meth:`hoist_plant.rig.RigModel.step` from Python over the paper profile, us
  per step of CPU time (docs/rig-model.md);
- ``bag writer``: :meth:`hoist_msgs_py.bag_writer.BagWriter.write` of pre-encoded JointState
  records, six topics a sample, us of CPU per message (docs/bags.md);
- ``rclpy in-process``: one JointState (19 channels) published and taken by a subscription of
  the same process on an EventsExecutor, us of CPU per message (docs/timing.md).

    .venv/bin/python bench/micro.py [--steps 30000]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import numpy as np


def cpu_s() -> float:
    return time.process_time()


def bench_rig(steps: int) -> float:
    from hoist_plant.rig import RigModel
    from hoist_plant.scenario import load_scenario

    rig = RigModel(load_scenario(), seed=0)
    rig.reset()
    u = np.zeros(2)
    for _ in range(100):                       # compile/cache load outside the timing
        rig.step(u)
    n = min(steps, rig.n_steps - rig.k)
    t0 = cpu_s()
    for _ in range(n):
        rig.step(u)
    return (cpu_s() - t0) / n * 1e6


def bench_writer(samples: int) -> float:
    from hoist_msgs_py import contract as c
    from hoist_msgs_py.bag_writer import BagWriter
    from hoist_msgs_py.cdr import encode_joint_state

    topics = list(c.RECORD_TOPICS)
    with tempfile.TemporaryDirectory() as tmp:
        w = BagWriter(os.path.join(tmp, 'bag'), topics=topics).open()
        msgs = [[(t, encode_joint_state(k * 1_000_000, t.channel_names,
                                        np.zeros(len(t.channels)))) for t in topics]
                for k in range(samples)]
        t0 = cpu_s()
        for row in msgs:
            for topic, data in row:
                w.write(topic, data)
        w.close()
        return (cpu_s() - t0) / (samples * len(topics)) * 1e6


def bench_rclpy(n: int) -> float:
    import rclpy
    from rclpy.experimental import EventsExecutor
    from sensor_msgs.msg import JointState

    from hoist_msgs_py import contract as c
    from hoist_msgs_py import dds_transport
    from hoist_msgs_py.ros_qos import qos_profile

    os.environ.setdefault('ROS_DOMAIN_ID', '47')
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    dds_transport.configure()
    rclpy.init()
    node = rclpy.create_node('micro_bench')
    got = [0]
    q = qos_profile(c.SAMPLE_QOS)
    pub = node.create_publisher(JointState, 'micro/y', q)
    node.create_subscription(JointState, 'micro/y', lambda m: got.__setitem__(0, got[0] + 1), q)
    ex = EventsExecutor()
    ex.add_node(node)
    msg = JointState()
    msg.name = list(c.RIG_MEASUREMENT.channel_names)
    msg.position = [0.0] * len(msg.name)
    while pub.get_subscription_count() < 1:
        ex.spin_once(timeout_sec=0.05)
    t0 = cpu_s()
    for k in range(n):
        msg.header.stamp.nanosec = k
        pub.publish(msg)
        while got[0] <= k:
            ex.spin_once(timeout_sec=0.1)
    took = (cpu_s() - t0) / n * 1e6
    node.destroy_node()
    rclpy.try_shutdown()
    return took


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--steps', type=int, default=30000)
    args = ap.parse_args()
    print(f'load average before: {os.getloadavg()[0]:.2f}, {os.cpu_count()} cpus')
    print(f'rig step (RigModel.step from Python): {bench_rig(args.steps):.1f} us CPU per step')
    print(f'bag writer (BagWriter.write, 6 topics a sample): '
          f'{bench_writer(min(args.steps, 10000)):.1f} us CPU per message')
    print(f'rclpy in-process (JointState pub + take, EventsExecutor): '
          f'{bench_rclpy(min(args.steps, 5000)):.1f} us CPU per message')
    print(f'load average after: {os.getloadavg()[0]:.2f}')


if __name__ == '__main__':
    main()
