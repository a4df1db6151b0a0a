"""Live view: a Foxglove client's message rate, and the graph's pace with and without it.

First the cost of one ``LiveViewServer.log`` call (what the live view adds to a recorded
message), without a client and with one subscribed. Then runs the graph (rig_sim, tdo, cdo,
controller, recorder; composed) once per case and timing: without a live view; with the
recorder's live view (``hoist-experiment --live-view``) and no client; with it and one
WebSocket client subscribed to every topic (a ``websockets`` client in a thread of this
process, speaking the Foxglove protocol); and, for comparison, the ``live_view`` node as a
process of its own with one client (``--cases`` picks). Prints for each run the lock-step
steps/s
(``--timing lockstep``) or the rig's real-time figures from its /diagnostics (``--timing
realtime``: latency p50/p99/max, tick overruns), and for the client the messages/s it received
per topic while the rig ran, with the load average.

    .venv/bin/python bench/live_view.py [--scenario short|paper|FILE] [--timing both]
        [--repeat N] [--command-timeout-s S] [--rt-priority N] [--cases a,b,...]
"""

import argparse
import json
import os
import socket
import struct
import tempfile
import threading
import time
from pathlib import Path

from hoist_experiments.graph import GraphOptions, run_one, start_live_view
from hoist_experiments.graph_processes import (cpu_seconds, graph_environment, stop_nodes,
                                               stop_on_signals)
from hoist_bags.live_view import SUBPROTOCOL
from hoist_msgs_py.scenario import load_named_scenario


def free_port() -> int:
    """Return a TCP port free on 127.0.0.1 now (the live view binds it right after)."""
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


class CountingClient(threading.Thread):
    """Subscribe to every advertised channel; count the frames per topic and when they came."""

    def __init__(self, url: str) -> None:
        super().__init__(daemon=True)
        self.url = url
        self.stop_event = threading.Event()
        self.frames = {}          # topic -> [count, first wall s, last wall s]
        self.error = None

    def run(self) -> None:
        from websockets.sync.client import connect
        end = time.monotonic() + 60
        while True:                 # the recorder serves once the graph has started
            try:
                ws = connect(self.url, subprotocols=[SUBPROTOCOL], open_timeout=60)
                break
            except OSError as exc:
                if self.stop_event.is_set() or time.monotonic() > end:
                    self.error = repr(exc)
                    return
                time.sleep(0.1)
        try:
            with ws:
                topics = {}
                while not self.stop_event.is_set():
                    try:
                        msg = ws.recv(timeout=0.2)
                    except TimeoutError:
                        continue
                    if isinstance(msg, str):
                        op = json.loads(msg)
                        if op['op'] == 'advertise':
                            subs = []
                            for ch in op['channels']:
                                topics[ch['id']] = ch['topic']
                                subs.append({'id': ch['id'], 'channelId': ch['id']})
                            ws.send(json.dumps({'op': 'subscribe', 'subscriptions': subs}))
                        continue
                    (sub_id,) = struct.unpack_from('<I', msg, 1)
                    now = time.monotonic()
                    entry = self.frames.setdefault(topics[sub_id], [0, now, now])
                    entry[0] += 1
                    entry[2] = now
        except Exception as exc:  # noqa: BLE001 - reported in the figures
            self.error = repr(exc)


def wait_port(port: int, timeout_s: float = 60.0) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        with socket.socket() as s:
            if s.connect_ex(('127.0.0.1', port)) == 0:
                return
        time.sleep(0.2)
    raise RuntimeError(f'the live view did not listen on {port} within {timeout_s} s')


#: The cases of a run: (name, where the live view runs, whether a client connects).
CASES = {
    'none': ('no live view', None, False),
    'recorder': ('recorder, no client', 'recorder', False),
    'recorder+client': ('recorder + 1 client', 'recorder', True),
    'process+client': ('own process + 1 client', 'process', True),
}


def one_run(case: str, scenario, controller: str, timing: str, env: dict,
            rig_overrides: dict, rt_priority=None) -> dict:
    label, where, with_client = CASES[case]
    load0 = os.getloadavg()[0]
    port = free_port()
    with tempfile.TemporaryDirectory() as out:
        viewer = client = None
        try:
            if where == 'process':
                viewer = start_live_view(port, Path(out), env)
                wait_port(port)
            if with_client:
                # Connects once the recorder (or the viewer) serves; the rig's settle time
                # after the graph connected gives it the time to subscribe.
                client = CountingClient(f'ws://127.0.0.1:{port}')
                client.start()
                if where == 'process':
                    time.sleep(1.0)
            cpu0 = cpu_seconds(viewer.popen.pid) if viewer is not None else float('nan')
            overrides = dict(rig_overrides)
            if with_client:
                overrides['start.settle_s'] = 3.0
            _, wall, facts = run_one(controller, scenario, Path(out), GraphOptions(
                timing=timing, progress=False, env=env, rig_overrides=overrides,
                live_view_port=port if where == 'recorder' else None,
                rt_priority=rt_priority, cpu_by_node=True))
            viewer_cpu = (cpu_seconds(viewer.popen.pid) - cpu0 if viewer is not None
                          else float('nan'))
        finally:
            if client is not None:
                client.stop_event.set()
                client.join(5)
            if viewer is not None:
                stop_nodes([viewer])
    return {'case': label, 'wall': wall, 'facts': facts, 'client': client,
            'load': (load0, os.getloadavg()[0]), 'viewer_cpu_s': viewer_cpu}


def report(r: dict, timing: str) -> None:
    f, st = r['facts'], r['facts'].get('rig_statistics', {})
    ms = {q: st.get(f'latency_{q}_s', float('nan')) * 1e3 for q in ('p50', 'p99', 'max')}
    line = f'  {r["case"]:<24} load {r["load"][0]:.2f}->{r["load"][1]:.2f}  '
    if timing == 'lockstep':
        line += f'steps {f.get("steps")}  {f.get("steps_per_s", float("nan")):.0f} steps/s'
    else:
        line += (f'latency p50 {ms["p50"]:.3f} ms  p99 {ms["p99"]:.3f} ms  max '
                 f'{ms["max"]:.3f} ms  overruns {st.get("overruns", float("nan")):.0f}')
    steps = f.get('steps') or 0
    cpu = f.get('cpu_us_per_step', {})
    if cpu:
        line += '  CPU us/step ' + ', '.join(f'{n} {c:.0f}' for n, c in cpu.items())
    if r['viewer_cpu_s'] == r['viewer_cpu_s'] and steps:       # not NaN: a viewer ran
        line += (f'  live_view CPU {r["viewer_cpu_s"]:.2f} s '
                 f'({r["viewer_cpu_s"] / steps * 1e6:.0f} us/step)')
    if 'aborted' in f:
        line += f'  ABORTED: {f["aborted"]}'
    print(line)
    client = r['client']
    if client is not None:
        if client.error:
            print(f'    client error: {client.error}')
        for topic, (n, t0, t1) in sorted(client.frames.items()):
            rate = (n - 1) / (t1 - t0) if n > 1 and t1 > t0 else float('nan')
            print(f'    client {topic:<34} {n:>7} messages  {rate:8.0f} /s')


def log_cost(n: int = 20000) -> None:
    """Print the cost of LiveViewServer.log per message, without and with a reading client."""
    from hoist_msgs_py.cdr import encode_joint_state
    from hoist_msgs_py.contract import RIG_MEASUREMENT
    from hoist_bags.live_view import LiveViewServer, live_channels

    server = LiveViewServer(live_channels('/hoist', ['rig/measurement']), port=0).start()
    topic = '/hoist/rig/measurement'
    data = [encode_joint_state(k * 10**6, RIG_MEASUREMENT.channel_names,
                               [float(k)] * len(RIG_MEASUREMENT.channels)) for k in range(n)]
    try:
        t0 = time.perf_counter()
        for d in data:
            server.log(topic, d)
        idle = (time.perf_counter() - t0) / n * 1e6
        client = CountingClient(server.url)
        client.start()
        end = time.monotonic() + 30
        while not server.subscriptions.watched() and time.monotonic() < end:
            time.sleep(0.05)
        t0 = time.perf_counter()
        for d in data:
            server.log(topic, d)
        busy = (time.perf_counter() - t0) / n * 1e6
        time.sleep(1.0)
        client.stop_event.set()
        client.join(5)
        got = client.frames.get(topic, [0])[0]
    finally:
        server.stop()
    print(f'LiveViewServer.log of a {len(data[0])}-byte measurement: {idle:.2f} us without a '
          f'client, {busy:.2f} us with one subscribed (it received {got} of {n}; the rest '
          f'dropped as the oldest of its queue); load {os.getloadavg()[0]:.2f}')


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--scenario', default='short')
    ap.add_argument('--controller', default='mdobc')
    ap.add_argument('--timing', choices=('lockstep', 'realtime', 'both'), default='both')
    ap.add_argument('--repeat', type=int, default=1, help='cycle through the cases N times')
    ap.add_argument('--command-timeout-s', type=float, default=None,
                    help='real time: rig watchdog (default: the rig default, 20 ms)')
    ap.add_argument('--rt-priority', type=int, default=None,
                    help="the container's --rt-priority (default: its own, SCHED_FIFO 50 in "
                    'real time and none in lock-step; 0: normal scheduling)')
    ap.add_argument('--cases', default=','.join(CASES),
                    help=f'comma list of {", ".join(CASES)} (default all)')
    args = ap.parse_args()
    stop_on_signals()            # SIGTERM / SIGHUP stop the graph's nodes as Ctrl-C does
    cases = args.cases.split(',')
    for case in cases:
        if case not in CASES:
            ap.error(f'--cases: {case!r} is not one of {", ".join(CASES)}')
    scenario = load_named_scenario(args.scenario)
    base = dict(os.environ)
    base.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    env = graph_environment(base=base)
    timings = ('lockstep', 'realtime') if args.timing == 'both' else (args.timing,)
    log_cost()
    print(f'scenario {scenario.name}, controller {args.controller}, {os.cpu_count()} cpus, '
          f'domain {env["ROS_DOMAIN_ID"]}')
    for timing in timings:
        print(f'{timing}:')
        overrides = ({} if timing == 'lockstep' or args.command_timeout_s is None
                     else {'command_timeout_s': args.command_timeout_s})
        for _ in range(args.repeat):
            for case in cases:
                report(one_run(case, scenario, args.controller, timing, env, overrides,
                               args.rt_priority), timing)


if __name__ == '__main__':
    main()
