"""A stand-in for the whole graph in the bag tests: publishes every contract topic at 1 kHz.

Per sample k (stamp k * 1 ms) it publishes rig/measurement (sample_index = k, a hoist/stop/lower
phase schedule, smooth synthetic tensions), rig/applied_voltage, tdo/estimate, cdo/estimate,
controller/valve_command and /clock, paced on the wall clock; one /diagnostics message per
second. Every 50 samples it prints ``published K WALL_NS`` (K samples out so far), so a test can
tell how many were out before it killed something.

Run: ``python fake_graph.py --samples 3000 [--rate-hz 1000] [--wait-subscribers 1]
[--ros-args -r __ns:=/hoist]``.
"""

import argparse
import math
import sys
import time

import rclpy
from rclpy.node import Node

from hoist_msgs_py import contract as c
from hoist_bags.bag_writer import encode_clock, encode_record
from hoist_bags.recorder_node import message_class
from hoist_msgs_py.ros_qos import qos_profile


def sample_values(k: int, n: int):
    """Return the five record vectors of sample k of an n-sample synthetic run."""
    t = k * c.SAMPLE_PERIOD_S
    third = max(n // 3, 1)
    phase = (c.HoistPhase.HOIST if k < third else
             c.HoistPhase.STOP if k < 2 * third else c.HoistPhase.LOWER)
    diff = 50.0 * math.sin(2 * math.pi * 0.5 * t) + 10.0 * math.sin(2 * math.pi * 37.0 * t)
    meas = [0.0] * len(c.RIG_MEASUREMENT.channels)
    meas[c.RIG_MEASUREMENT.index('tension_1')] = 1000.0 + diff / 2
    meas[c.RIG_MEASUREMENT.index('tension_2')] = 1000.0 - diff / 2
    meas[c.RIG_MEASUREMENT.index('cylinder_position_1')] = 1e-3 * math.sin(t)
    meas[c.RIG_MEASUREMENT.index('cylinder_position_2')] = -1e-3 * math.sin(t)
    meas[c.RIG_MEASUREMENT.index('hoist_phase')] = float(phase)
    meas[c.RIG_MEASUREMENT.index('sample_index')] = float(k)
    applied = [0.1 * math.sin(t), -0.1 * math.sin(t), 0.0, 2e-4, 0.0]
    tdo = [diff, -diff]
    cdo = [0.01 * math.cos(t), -0.01 * math.cos(t)]
    cmd = applied[:2]
    return meas, applied, tdo, cdo, cmd


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--samples', type=int, default=2000)
    parser.add_argument('--rate-hz', type=float, default=1000.0)
    parser.add_argument('--wait-subscribers', type=int, default=0,
                        help='wait until rig/measurement has this many subscribers')
    args = parser.parse_args(rclpy.utilities.remove_ros_args(sys.argv)[1:])
    rclpy.init()
    node = Node('fake_graph', namespace=c.DEFAULT_NAMESPACE)
    pubs = {t: node.create_publisher(message_class(t.msg_type), t.name, qos_profile(t.qos))
            for t in c.ALL_TOPICS}
    deadline = time.monotonic() + 20.0
    while pubs[c.RIG_MEASUREMENT].get_subscription_count() < args.wait_subscribers:
        if time.monotonic() > deadline:
            print('no subscriber', flush=True)
            return 1
        time.sleep(0.05)
    if args.wait_subscribers:
        time.sleep(0.3)   # let the other subscriptions of the recorder match too
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    period = 1.0 / args.rate_hz
    t0 = time.monotonic()
    try:
        for k in range(args.samples):
            target = t0 + k * period
            now = time.monotonic()
            if target > now:
                time.sleep(target - now)
            stamp = c.stamp_to_ns(k)
            meas, applied, tdo, cdo, cmd = sample_values(k, args.samples)
            pubs[c.CLOCK].publish(encode_clock(stamp))
            pubs[c.RIG_MEASUREMENT].publish(
                encode_record(stamp, c.RIG_MEASUREMENT.channel_names, meas))
            pubs[c.TDO_ESTIMATE].publish(encode_record(stamp, c.TDO_ESTIMATE.channel_names, tdo))
            pubs[c.CDO_ESTIMATE].publish(encode_record(stamp, c.CDO_ESTIMATE.channel_names, cdo))
            pubs[c.VALVE_COMMAND].publish(
                encode_record(stamp, c.VALVE_COMMAND.channel_names, cmd))
            pubs[c.RIG_APPLIED].publish(
                encode_record(stamp, c.RIG_APPLIED.channel_names, applied))
            if k % 1000 == 0:
                msg = DiagnosticArray()
                msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
                msg.status = [DiagnosticStatus(name='fake_graph', message=f'k={k}')]
                pubs[c.DIAGNOSTICS].publish(msg)
            if (k + 1) % 50 == 0:
                print(f'published {k + 1} {time.time_ns()}', flush=True)
        print(f'done {args.samples} {time.time_ns()}', flush=True)
        time.sleep(0.5)   # let reliable subscribers take the last samples
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
