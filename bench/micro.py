"""Micro-benchmarks behind figures in docs/: the rig model's step, the bag writer, rclpy.

Prints, with the load average (the machine is often shared):

- ``rig step``: :meth:`hoist_plant.rig.RigModel.step` from Python over the paper profile, us
  per step of CPU time (docs/rig-model.md);
- ``bag writer``: :meth:`hoist_bags.bag_writer.BagWriter.write` of pre-encoded JointState
  records, six topics a sample, us of CPU per message, and the same bag read back by mcap's
  ``StreamReader`` (one object per record), us of CPU per message (docs/bags.md);
- ``rclpy in-process``: one JointState (19 channels) published and taken by a subscription of
  the same process on an EventsExecutor, us of CPU per message (docs/timing.md);
- ``node callbacks``: the tdo, cdo and controller nodes' sample callbacks called directly (no
  transport, nothing spinning) on the default scenario's measurements, after construction:
  the first call and the median / 90th percentile of the next ones, us of wall time; for the
  controller the two estimates' callbacks and the measurement's together, and the step itself
  (its ``step_mean_us``) (docs/nodes.md);
- ``rig first step``: the rig kernel's first step in this process (numba's cache load),
  ms (docs/timing.md).

    .venv/bin/python bench/micro.py [--steps 30000]
"""

from __future__ import annotations

import argparse
import math
import os
import tempfile
import time
from pathlib import Path
from typing import Dict, Tuple

import numpy as np


def cpu_s() -> float:
    return time.process_time()


def bench_rig(steps: int) -> Tuple[float, float]:
    """Return (us of CPU per step, ms of wall time of the first step in this process)."""
    from hoist_plant.rig import RigModel
    from hoist_msgs_py.scenario import load_scenario

    rig = RigModel(load_scenario(), seed=0)
    rig.reset()
    u = np.zeros(2)
    t0 = time.perf_counter()
    rig.step(u)
    first_ms = (time.perf_counter() - t0) * 1e3
    for _ in range(100):                       # compile/cache load outside the timing
        rig.step(u)
    n = min(steps, rig.n_steps - rig.k)
    t0 = cpu_s()
    for _ in range(n):
        rig.step(u)
    return (cpu_s() - t0) / n * 1e6, first_ms


def bench_writer(samples: int) -> Tuple[float, float]:
    """Return (us of CPU per message written, us per message read back by mcap's
    StreamReader)."""
    from hoist_msgs_py import contract as c
    from hoist_bags.bag_writer import BagWriter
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
        write_us = (cpu_s() - t0) / (samples * len(topics)) * 1e6
        from mcap.records import Message
        from mcap.stream_reader import StreamReader

        n = 0
        t0 = cpu_s()
        for path in Path(tmp, 'bag').glob('*.mcap'):
            with open(path, 'rb') as f:
                n += sum(isinstance(r, Message) for r in StreamReader(f).records)
        read_us = (cpu_s() - t0) / n * 1e6
        return write_us, read_us


def bench_rclpy(n: int) -> float:
    import rclpy
    from rclpy.experimental import EventsExecutor
    from sensor_msgs.msg import JointState

    from hoist_msgs_py import contract as c
    from hoist_msgs_py import dds_transport
    from hoist_msgs_py.ros_qos import qos_profile

    from hoist_experiments.graph_processes import pick_domain_id
    os.environ.setdefault('ROS_DOMAIN_ID', str(pick_domain_id()))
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


def bench_callbacks(n: int) -> Dict[str, Tuple[float, float, float]]:
    """Return {node: (first call, median, 90th percentile)} of its sample callbacks, us."""
    import rclpy
    from rclpy.parameter import Parameter

    from hoist_control.controller_node import ControllerNode
    from hoist_msgs_py import contract as c
    from hoist_msgs_py.records import to_msg
    from hoist_observers.cdo_node import CdoNode
    from hoist_observers.tdo_node import TdoNode
    from hoist_plant.rig import RigModel
    from hoist_msgs_py.scenario import load_scenario

    rig = RigModel(load_scenario(), seed=0)
    ys = [rig.reset()] + [rig.step(np.zeros(2)) for _ in range(n - 1)]
    y_msgs = [to_msg(c.RIG_MEASUREMENT, c.stamp_to_ns(k), y) for k, y in enumerate(ys)]
    rclpy.init()
    nodes = {'tdo': TdoNode(), 'cdo': CdoNode(),
             'controller': ControllerNode(parameter_overrides=[
                 Parameter('controller', value='mdobc'),
                 Parameter('estimate_timeout_s', value=2.0)])}
    zero = np.zeros(2)
    est = {name: [to_msg(topic, c.stamp_to_ns(k), zero) for k in range(n)]
           for name, topic in (('tdo', c.TDO_ESTIMATE), ('cdo', c.CDO_ESTIMATE))}
    out: Dict[str, Tuple[float, float, float]] = {}
    try:
        for name in ('tdo', 'cdo'):
            node = nodes[name]
            took = []
            for msg in y_msgs:
                t0 = time.perf_counter()
                node._on_measurement(msg)
                took.append(time.perf_counter() - t0)
            out[name] = _stats(took)
        ctrl = nodes['controller']
        took = []
        for k, msg in enumerate(y_msgs):
            t0 = time.perf_counter()
            if k:
                ctrl._on_estimate('tdo', est['tdo'][k - 1])
                ctrl._on_estimate('cdo', est['cdo'][k - 1])
            ctrl._on_measurement(msg)
            took.append(time.perf_counter() - t0)
        out['controller'] = _stats(took)
        step_us = float(ctrl.sync.diagnostic_values()['step_mean_us'])
        out['controller step'] = (math.nan, step_us, math.nan)
    finally:
        for node in nodes.values():
            node.destroy_node()
        rclpy.try_shutdown()
    return out


def _stats(took_s: list) -> Tuple[float, float, float]:
    rest = np.asarray(took_s[1:]) * 1e6
    return took_s[0] * 1e6, float(np.median(rest)), float(np.percentile(rest, 90))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--steps', type=int, default=30000)
    args = ap.parse_args()
    print(f'load average before: {os.getloadavg()[0]:.2f}, {os.cpu_count()} cpus')
    step_us, first_ms = bench_rig(args.steps)
    print(f'rig step (RigModel.step from Python): {step_us:.1f} us CPU per step; first step in '
          f'this process {first_ms:.1f} ms')
    write_us, read_us = bench_writer(min(args.steps, 10000))
    print(f'bag writer (BagWriter.write, 6 topics a sample): {write_us:.1f} us CPU per message; '
          f"read back by mcap's StreamReader: {read_us:.1f} us CPU per message")
    print(f'rclpy in-process (JointState pub + take, EventsExecutor): '
          f'{bench_rclpy(min(args.steps, 5000)):.1f} us CPU per message')
    for name, (first, p50, p90) in bench_callbacks(min(args.steps, 3000)).items():
        if name == 'controller step':
            print(f'node callbacks: controller step (StepSync step_mean_us: core + publish, '
                  f'mean) {p50:.1f} us')
            continue
        what = ' (two estimates + the measurement)' if name == 'controller' else ''
        print(f'node callbacks: {name:<10} first {first:.0f} us, then median {p50:.1f} us, '
              f'90th percentile {p90:.1f} us{what}')
    print(f'load average after: {os.getloadavg()[0]:.2f}')


if __name__ == '__main__':
    main()
