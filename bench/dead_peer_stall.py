"""How long a publisher blocks after a reader process dies (docs/real-rig.md).

A 1 kHz JointState publisher (19 channels, reliable, keep-last 1000, as the rig's samples) with
three live reader processes; a fourth reader is started and killed with SIGKILL every 2.5 s.
Printed per transport: the longest ``publish()`` within 2 s of each kill and how many kills
blocked it for 50 ms or more.

    python bench/dead_peer_stall.py [--kills 20] [--transports udp,middleware,async]

``udp`` is the project's transport (:mod:`hoist_msgs_py.dds_transport`), ``middleware`` the
rmw default under ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (shared memory and UDP), ``async``
the same with ``RMW_FASTRTPS_PUBLICATION_MODE=ASYNCHRONOUS``.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from typing import Dict, List

TOPIC = 'stall_probe/y'
PERIOD_S = 0.001
#: A publish() at least this long is recorded, s.
SLOW_S = 0.005
TRANSPORTS: Dict[str, Dict[str, str]] = {
    'udp': {},
    'middleware': {'HOIST_DDS_TRANSPORT': 'middleware'},
    'async': {'HOIST_DDS_TRANSPORT': 'middleware',
              'RMW_FASTRTPS_PUBLICATION_MODE': 'ASYNCHRONOUS'},
}


def _qos():
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                      reliability=ReliabilityPolicy.RELIABLE)


def _start_ros(name: str):
    import rclpy
    from rclpy.experimental import EventsExecutor

    from hoist_msgs_py import dds_transport
    dds_transport.configure()
    rclpy.init()
    node = rclpy.create_node(name)
    executor = EventsExecutor()
    executor.add_node(node)
    return node, executor


def publisher(out: str, seconds: float) -> None:
    from sensor_msgs.msg import JointState
    node, executor = _start_ros('stall_probe_pub')
    pub = node.create_publisher(JointState, TOPIC, _qos())
    msg = JointState()
    msg.name = [f'ch{i}' for i in range(19)]
    msg.position = [0.0] * 19
    slow: List[List[float]] = []
    k = 0
    t_next = time.monotonic()
    t_end = t_next + seconds
    while time.monotonic() < t_end:
        msg.header.stamp.sec, ms = divmod(k, 1000)
        msg.header.stamp.nanosec = ms * 1000000
        t0 = time.monotonic()
        pub.publish(msg)
        took = time.monotonic() - t0
        if took >= SLOW_S:
            slow.append([t0, took])
        k += 1
        t_next += PERIOD_S
        executor.spin_once(timeout_sec=max(0.0, t_next - time.monotonic()))
    with open(out, 'w') as f:
        json.dump({'slow': slow, 'published': k}, f)


def subscriber() -> None:
    from sensor_msgs.msg import JointState
    node, executor = _start_ros('stall_probe_sub')
    node.create_subscription(JointState, TOPIC, lambda msg: None, _qos())
    while True:
        executor.spin_once(timeout_sec=0.1)


def run(transport: str, kills: int, domain: int) -> Dict[str, object]:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               **TRANSPORTS[transport])
    from hoist_experiments.graph_processes import child_setup
    me = [sys.executable, os.path.abspath(__file__)]
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, 'pub.json')
        pub = subprocess.Popen(me + ['--publisher', out, str(4.0 + 2.5 * kills)], env=env,
                               preexec_fn=child_setup())   # they end with the bench
        live = [subprocess.Popen(me + ['--subscriber'], env=env, preexec_fn=child_setup())
                for _ in range(3)]
        time.sleep(3.0)
        t_kills = []
        for _ in range(kills):
            victim = subprocess.Popen(me + ['--subscriber'], env=env, preexec_fn=child_setup())
            time.sleep(1.5)
            victim.send_signal(signal.SIGKILL)
            victim.wait()
            t_kills.append(time.monotonic())
            time.sleep(1.0)
        pub.wait()
        for p in live:                  # the publisher is done: no one is left to block
            p.kill()
            p.wait()
        with open(out) as f:
            res = json.load(f)
    worst = []
    for t_kill in t_kills:
        near = [d for t, d in res['slow'] if t_kill - 0.5 <= t <= t_kill + 2.0]
        worst.append(round(max(near) * 1e3, 1) if near else 0.0)
    return {'transport': transport, 'kills': kills,
            'blocked_ge_50ms': sum(w >= 50.0 for w in worst),
            'longest_ms': max(worst) if worst else 0.0, 'worst_ms_per_kill': worst,
            'published': res['published'], 'load_avg_1min': round(os.getloadavg()[0], 2)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--kills', type=int, default=20)
    parser.add_argument('--transports', default='udp,middleware,async')
    parser.add_argument('--domain', type=int, default=None,
                        help='ROS_DOMAIN_ID of the first transport, +1 for each next '
                             '(default: each leases its own)')
    parser.add_argument('--publisher', nargs=2, metavar=('OUT', 'SECONDS'), help='(internal)')
    parser.add_argument('--subscriber', action='store_true', help='(internal)')
    args = parser.parse_args()
    if args.publisher:
        publisher(args.publisher[0], float(args.publisher[1]))
        return
    if args.subscriber:
        subscriber()
        return
    for i, name in enumerate(t.strip() for t in args.transports.split(',')):
        if name not in TRANSPORTS:
            parser.error(f'--transports: unknown {name!r} (choose from {", ".join(TRANSPORTS)})')
        if args.domain is not None:
            print(json.dumps(run(name, args.kills, args.domain + i)), flush=True)
            continue
        from hoist_msgs_py.domains import allocate_domain
        with allocate_domain() as lease:
            print(json.dumps(run(name, args.kills, lease.domain_id)), flush=True)


if __name__ == '__main__':
    main()
