"""Real-time graph: sample-to-command latency and the age of the applied commands.

Runs the graph (rig_sim, tdo, cdo, controller, recorder) in the layout ``--layout`` (composed:
tdo, cdo, controller and rig in one ``hoist_container``, the recorder where ``--recorder`` says;
processes: one process per node) with the rig on its 1 kHz wall-clock tick over a whole profile
and prints, from the recorded bag's
``rig/applied_voltage`` (``command_age_samples``, ``command_latency_s``) and the rig's final
diagnostics: p50 / p99 / max latency from publishing y[k] to receiving the command stamped k,
the share of ticks whose applied command is not the one of the current sample (age >= 1: the
command missed its 1 ms tick) and older than one sample (age >= 2), and tick overruns.
Targets: p99 <= 1 ms and a late share under 0.1 %.

Before each run the host check, ``bench/hiccup.py``'s probe for ``--host-check-s`` (10 s), runs
at the run's priority, and its gaps are printed beside the run's figures: a late tick in a run
whose host check saw gaps over 1 ms may be the host's, not the graph's. The line of
``../shared/tools/machine_speed.py`` (beside the repository; skipped if absent) comes first.

    .venv/bin/python bench/realtime.py [--scenario paper|short|FILE] [--controller mdobc]
        [--layout composed|processes] [--recorder process|container] [--gc freeze|off|default]
        [--rt-priority N] [--host-check-s 10] [--intra-process on,off] [--repeat 3]
        [--cpu-by-node]

``--intra-process on,off`` runs the composed graph with the container's intra-process
delivery and without, in turn, ``--repeat`` times each, and prints the medians and the on/off
ratio of the CPU per sample pair by pair. ``--cpu-by-node`` adds the CPU of each node's
callbacks (the container's ``--cpu-report``, which itself costs a few us per callback).
"""

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

import hiccup
from hoist_experiments.graph import GraphOptions, realtime_summary, run_one, start_fake_target
from hoist_experiments.graph_params import REALTIME_WARMUP_SAMPLES
from hoist_experiments.graph_processes import (graph_environment, pick_domain_id, stop_nodes,
                                               stop_on_signals)
from hoist_msgs_py.contract import RIG_APPLIED
from hoist_msgs_py.node_runtime import DEFAULT_RT_PRIORITY
from hoist_msgs_py.scenario import load_named_scenario

#: The project's machine-speed line (beside the repository), printed beside the figures.
MACHINE_SPEED = Path(__file__).resolve().parents[2] / 'shared' / 'tools' / 'machine_speed.py'


def machine_speed() -> str:
    """Return the line of ``../shared/tools/machine_speed.py``, or '' if it is absent."""
    if not MACHINE_SPEED.is_file():
        return ''
    run = subprocess.run([sys.executable, str(MACHINE_SPEED)], capture_output=True, text=True,
                         timeout=120)
    return run.stdout.strip()


def host_check(seconds: float, rt_priority: int) -> list:
    """Run ``bench/hiccup.py``'s probe for ``seconds`` at ``rt_priority``; return its lines."""
    if seconds <= 0:
        return ['host check: skipped (--host-check-s 0)']
    lines = hiccup.report(hiccup.probe(seconds, rt_priority))
    lines.append(hiccup.wake_report(hiccup.wake_cost(rt_priority=rt_priority)))
    return [f'host check before the run: {line}' for line in lines]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--scenario', default='paper')
    ap.add_argument('--controller', default='mdobc')
    ap.add_argument('--executor', default='events')
    ap.add_argument('--command-timeout-s', type=float, default=None,
                    help='rig watchdog (default: the rig default, 20 ms)')
    ap.add_argument('--layout', default='composed', choices=('composed', 'processes'))
    ap.add_argument('--recorder', default='container', choices=('container', 'process'),
                    help='composed: the recorder in its own process or in the container')
    ap.add_argument('--gc', default='freeze', choices=('default', 'freeze', 'off'),
                    help="the container's garbage collection")
    ap.add_argument('--rt-priority', type=int, default=None,
                    help='SCHED_FIFO priority of the process holding the rig (default: '
                    f'theirs, {DEFAULT_RT_PRIORITY}; 0: normal)')
    ap.add_argument('--host-check-s', type=float, default=10.0,
                    help="bench/hiccup.py's probe before the run, s (0: skip)")
    ap.add_argument('--nice', default='', help='e.g. container=-10: niceness by process '
                    '(< 0 needs CAP_SYS_NICE)')
    ap.add_argument('--rig', default='rig_sim', choices=('rig_sim', 'rig_driver'),
                    help='rig_driver: against fake_rig_target (its own process, realtime mode, '
                    'its own watchdog --target-timeout-s)')
    ap.add_argument('--target-timeout-s', type=float, default=0.1)
    ap.add_argument('--intra-process', default='on',
                    help="composed: the container's --intra-process, 'on', 'off' or both "
                    "('on,off', run in turn)")
    ap.add_argument('--repeat', type=int, default=1,
                    help='run every case this many times, in turn (A B A B ...)')
    ap.add_argument('--cpu-by-node', action='store_true',
                    help="composed: account every callback's CPU time by node (the "
                    "container's --cpu-report; it costs the tick a few us per callback)")
    args = ap.parse_args()
    ipc_modes = args.intra_process.split(',')
    if not set(ipc_modes) <= {'on', 'off'}:
        ap.error(f'--intra-process: {args.intra_process!r} is not on, off or on,off')
    stop_on_signals()            # SIGTERM / SIGHUP stop the graph's nodes as Ctrl-C does
    nice = {k: int(v) for k, v in (kv.split('=') for kv in args.nice.split(',') if kv)}
    overrides = ({} if args.command_timeout_s is None
                 else {'command_timeout_s': args.command_timeout_s})
    scenario = load_named_scenario(args.scenario)
    env = dict(os.environ)
    env.setdefault('ROS_DOMAIN_ID', str(pick_domain_id()))
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    speed = machine_speed()
    if speed:
        print(speed)
    priority = DEFAULT_RT_PRIORITY if args.rt_priority is None else args.rt_priority
    results = []
    for _ in range(max(1, args.repeat)):
        for ipc in (ipc_modes if args.layout == 'composed' else ['on']):
            results.append((ipc, run_case(args, scenario, env, overrides, nice, priority, ipc)))
    if len(results) > 1:
        summary(results)


def summary(results) -> None:
    """Print the medians of every case and, with both, intra-process on against off."""
    print('median over the runs: CPU us per sample (container), late share %, p99 rig ms')
    by = {}
    for ipc, r in results:
        by.setdefault(ipc, []).append(r)
    for ipc, rs in by.items():
        def med(key):
            v = sorted(r[key] for r in rs)
            return v[len(v) // 2], v[0], v[-1]
        cpu, late, p99 = med('cpu_us'), med('late_pct'), med('p99_rig_ms')
        print(f'    intra-process {ipc}: {cpu[0]:.0f} us ({cpu[1]:.0f}-{cpu[2]:.0f}), late '
              f'{late[0]:.3f} % ({late[1]:.3f}-{late[2]:.3f}), p99 {p99[0]:.3f} ms, '
              f'{len(rs)} runs')
    if {'on', 'off'} <= set(by):
        ratios = sorted(a['cpu_us'] / b['cpu_us'] for a, b in zip(by['on'], by['off']))
        print(f'    CPU per sample on/off: {ratios[len(ratios) // 2]:.2f} (pair by pair '
              + ', '.join(f'{r:.2f}' for r in ratios) + ')')


def run_case(args, scenario, env, overrides, nice, priority, ipc) -> dict:
    """Run one real-time graph after the host check; print its figures and return them."""
    host = host_check(args.host_check_s, priority)
    print(f'scenario {scenario.name}, controller {args.controller}, executor {args.executor}, '
          f'layout {args.layout}, recorder {args.recorder}, gc {args.gc}, nice {nice}, '
          f'rig {args.rig}, rt priority asked {priority}, intra-process {ipc}, '
          f'load average before: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cpus')
    with tempfile.TemporaryDirectory() as out:
        target = None
        if args.rig == 'rig_driver':
            env = graph_environment(base=env)
            target, port = start_fake_target(Path(out), env, scenario, 'realtime',
                                             args.target_timeout_s)
            overrides.update(target_port=port, open_timeout_s=20.0)
        try:
            record, wall, facts = run_one(args.controller, scenario, out, GraphOptions(
                timing='realtime', progress=False, executor=args.executor, env=env,
                rig_overrides=overrides, layout=args.layout, recorder=args.recorder,
                gc_mode=args.gc, cpu_by_node=args.cpu_by_node and args.layout == 'composed',
                niceness=nice, rig=args.rig, rt_priority=args.rt_priority,
                intra_process=ipc == 'on'))
        finally:
            if target is not None:
                stop_nodes([target])
                text = target.log_path.read_text(errors='replace')
                safe = [ln for ln in text.splitlines() if 'watchdog:' in ln]
                print(f'fake_rig_target: {len(safe)} watchdog transitions; '
                      + (text.strip().splitlines()[-1] if text.strip() else '(no output)'))
    st = facts['rig_statistics']
    for line in host:
        print(line)
    rt = realtime_summary(st)
    print(f'rt priority in force (the rig\'s thread): {rt["rt_priority"]}, memory locked: '
          f'{rt["memory_locked"]}')
    if 'aborted' in facts:
        print(f'ABORTED: {facts["aborted"]}')
    w = REALTIME_WARMUP_SAMPLES                  # lock-step warm-up ticks are left out
    age = record.channel(RIG_APPLIED, 'command_age_samples')[w:]
    lat = record.channel(RIG_APPLIED, 'command_latency_s')[w:]
    safe = record.channel(RIG_APPLIED, 'safe_state')
    a = age[age >= 0]
    lat_ok = lat[np.isfinite(lat)] * 1e3
    print(f'real-time ticks {len(age)} (after {w} lock-step warm-up samples), wall '
          f'{wall:.2f} s, safe-state ticks {int(safe.sum())}')
    if lat_ok.size:
        print(f'latency from the bag (commands in time for their tick, n={lat_ok.size}): '
              f'p50 {np.percentile(lat_ok, 50):.3f} ms  p99 {np.percentile(lat_ok, 99):.3f} ms'
              f'  max {lat_ok.max():.3f} ms')
    ms = {q: st.get(f'latency_{q}_s', float('nan')) * 1e3 for q in ('p50', 'p99', 'max')}
    n_lat = st.get('latency_n', float('nan'))
    print(f'latency from the rig (every command received, n={n_lat:.0f}): p50 '
          f'{ms["p50"]:.3f} ms  p99 {ms["p99"]:.3f} ms  max {ms["max"]:.3f} ms')
    if a.size:
        print(f'applied command late (age >= 1 sample): {np.mean(a >= 1) * 100:.3f} % of '
              f'ticks; older than one sample (age >= 2): {np.mean(a >= 2) * 100:.3f} %; '
              f'max age {int(a.max())}')
    print(f'tick overruns (> 1 ms late): {rt["overruns"]}, faults {rt["faults"]}')
    print('CPU per sample, us (while running): ' + ', '.join(
        f'{n} {c:.0f}' for n, c in facts.get('cpu_us_per_step', {}).items()))
    if 'cpu_us_per_step_by_node' in facts:
        print('callbacks CPU per sample, us (the longest call of each node left out): '
              + ', '.join(f'{n} {c:.0f}' for n, c in facts['cpu_us_per_step_by_node'].items()))
        print('longest callback, ms: ' + ', '.join(
            f'{n} {c:.2f} ({facts["cpu_max_call_by_node"][n]})'
            for n, c in facts['cpu_max_call_ms_by_node'].items()))
    for n, top in facts.get('wall_top_by_node', {}).items():
        if top:
            print(f'longest {n} calls in wall time (> 2 ms): '
                  + '; '.join(f'{ms:.1f} ms {what}' for ms, what in top))
    if facts.get('executor_gap_top'):
        print('longest waits between two callbacks (> 2 ms): '
              + '; '.join(f'{ms:.1f} ms {what}' for ms, what in facts['executor_gap_top']))
    if 'gc_by_generation' in facts:
        print('garbage collections while spinning: ' + ('; '.join(
            f'generation {g}: {v["count"]} in {v["total_ms"]:.1f} ms, longest '
            f'{v["max_ms"]:.2f} ms' for g, v in facts['gc_by_generation'].items()) or 'none'))
    if facts.get('page_faults'):
        print('page faults while spinning: ' + ', '.join(
            f'{k} {v}' for k, v in facts['page_faults'].items()))
    print(f'load average after: {os.getloadavg()[0]:.2f}')
    return {'cpu_us': sum(facts.get('cpu_us_per_step', {}).values()) or float('nan'),
            'late_pct': float(np.mean(a >= 1) * 100) if a.size else float('nan'),
            'p99_rig_ms': ms['p99']}


if __name__ == '__main__':
    main()
