"""Lock-step graph speed: control steps per second with all five nodes and recording on.

Runs the graph (rig_sim, tdo, cdo, controller, recorder) in lock-step on the ``short``
scenario (3600 samples; ``--scenario paper`` for the whole paper profile), in each layout of
``--layouts`` (``composed``: tdo, cdo, controller and rig in one ``hoist_container``, the
recorder where ``--recorder`` says; ``processes``: one process per node), and prints, per
layout, controller and executor, the rig's steps
per second (from its first command to the end, start-up excluded) and where a step's time goes
as the rig sees it (publish y[k] + /clock, wait for the command, apply, backend step), plus the
sample-to-command latency, the CPU per step of each process and (composed, with
``--cpu-by-node``) of each node's callbacks. Targets: composed >= 3000 steps/s, processes
>= 1000 steps/s (real time at 1 kHz).

    .venv/bin/python bench/graph_lockstep.py [--controllers pi,mdobc] [--executors events]
        [--transports udp,middleware] [--layouts composed,processes] [--recorder process]
        [--intra-process on,off] [--repeat 3]

``--transports``: ``udp`` is the project's DDS transport (hoist_msgs_py.dds_transport),
``middleware`` rmw_fastrtps's own (shared memory and UDP, with the stall after a dead peer of
docs/real-rig.md): what UDP costs per step. ``--publication-modes``: ``sync`` is rmw_fastrtps's
default, ``async`` sets ``RMW_FASTRTPS_PUBLICATION_MODE=ASYNCHRONOUS`` for every process
(Fast DDS asynchronous publication, docs/timing.md). ``--intra-process on,off`` runs the
composed cases with the container's intra-process delivery and without (docs/architecture.md);
``--repeat N`` runs every case N times in turn and prints the medians and the on/off ratio of
each pair.
"""

import argparse
import os
import tempfile
import time

from hoist_experiments.graph import GraphOptions, run_one
from hoist_experiments.graph_processes import pick_domain_id, stop_on_signals
from hoist_msgs_py.scenario import load_named_scenario


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--controllers', default='pi,mdobc')
    ap.add_argument('--executors', default='events,single_threaded')
    ap.add_argument('--scenario', default='short', help="'short', 'paper' or a YAML path")
    ap.add_argument('--max-steps', type=int, default=0)
    ap.add_argument('--nice', default='', help='e.g. recorder=10,tdo=5: lower those priorities')
    ap.add_argument('--transports', default='udp', help="'udp', 'middleware' or both")
    ap.add_argument('--layouts', default='composed,processes',
                    help="'composed', 'processes' or both")
    ap.add_argument('--recorder', default='container', choices=('container', 'process'),
                    help='composed: the recorder in its own process or in the container')
    ap.add_argument('--gc', default='freeze', choices=('default', 'freeze', 'off'),
                    help="the container's garbage collection")
    ap.add_argument('--sim-time', default='shared',
                    help="the container's --sim-time: 'shared', 'per-node' or both")
    ap.add_argument('--publication-modes', default='sync', help="'sync', 'async' or both")
    ap.add_argument('--clock-period', type=int, default=1,
                    help='rig publishes /clock every n samples (1: the contract)')
    ap.add_argument('--intra-process', default='on',
                    help="the container's --intra-process: 'on', 'off' or both ('on,off')")
    ap.add_argument('--cpu-by-node', action='store_true',
                    help="composed: account every callback's CPU time by node (the "
                    "container's --cpu-report; it costs the step a few us per callback)")
    ap.add_argument('--repeat', type=int, default=1,
                    help='run the whole set of cases this many times, in turn (A B A B ...)')
    args = ap.parse_args()
    ipc_modes = args.intra_process.split(',')
    if not set(ipc_modes) <= {'on', 'off'}:
        ap.error(f'--intra-process: {args.intra_process!r} is not on, off or on,off')
    stop_on_signals()            # SIGTERM / SIGHUP stop the graph's nodes as Ctrl-C does
    scenario = load_named_scenario(args.scenario)
    nice = {k: int(v) for k, v in (kv.split('=') for kv in args.nice.split(',') if kv)}
    env = dict(os.environ)
    env.setdefault('ROS_DOMAIN_ID', str(pick_domain_id()))
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    env['PYTHONUNBUFFERED'] = '1'
    print(f'scenario {scenario.name}, load average before: {os.getloadavg()[0]:.2f}, '
          f'{os.cpu_count()} cpus')
    print(f'{"layout":<10} {"transport":<10} {"publish":<7} {"controller":<10} '
          f'{"executor":<16} {"steps":>6} {"steps/s":>8} {"publish":>8} '
          f'{"wait":>8} {"apply":>8} {"backend":>8} {"lat p50":>8} {"lat p99":>8}  (us, ms)')
    runs = [(lay, tr, pm, ex, ctrl, st, ipc) for lay in args.layouts.split(',')
            for tr in args.transports.split(',')
            for pm in args.publication_modes.split(',')
            for ex in args.executors.split(',') for ctrl in args.controllers.split(',')
            for st in args.sim_time.split(',')
            for ipc in (ipc_modes if lay == 'composed' else ['-'])] * max(1, args.repeat)
    figures = {}
    for layout, transport, mode, ex, ctrl, sim_time, ipc in runs:
        env['HOIST_DDS_TRANSPORT'] = transport
        env.pop('RMW_FASTRTPS_PUBLICATION_MODE', None)
        if mode == 'async':
            env['RMW_FASTRTPS_PUBLICATION_MODE'] = 'ASYNCHRONOUS'
        elif mode != 'sync':
            ap.error(f'--publication-modes: {mode!r} is not sync or async')
        with tempfile.TemporaryDirectory() as out:
            t0 = time.monotonic()
            _, wall, facts = run_one(ctrl, scenario, out, GraphOptions(
                progress=False, executor=ex, max_steps=args.max_steps, env=env,
                niceness=nice, rig_overrides={'clock_period_samples': args.clock_period},
                layout=layout, recorder=args.recorder, gc_mode=args.gc,
                cpu_by_node=args.cpu_by_node and layout == 'composed', sim_time=sim_time,
                intra_process=ipc != 'off'))
            st = facts['rig_statistics']
            f = {k: st.get(k, float('nan')) for k in ('steps_per_s', 'latency_p50_s',
                                                      'latency_p99_s')}
            f.update({k[:-2] + '_us': st.get(k, float('nan')) * 1e6 for k in (
                'step_publish_s', 'step_wait_command_s', 'step_apply_s', 'step_backend_s')})
            f.update({k[:-2] + '_ms': f[k] * 1e3 for k in ('latency_p50_s', 'latency_p99_s')})
            print(f'{layout:<10} {transport:<10} {mode:<7} {ctrl:<10} {ex:<16} '
                  f'{facts["steps"]:>6} '
                  f'{f["steps_per_s"]:>8.0f} '
                  f'{f["step_publish_us"]:>8.1f} {f["step_wait_command_us"]:>8.1f} '
                  f'{f["step_apply_us"]:>8.1f} {f["step_backend_us"]:>8.1f} '
                  f'{f["latency_p50_ms"]:>8.3f} {f["latency_p99_ms"]:>8.3f}  '
                  f'(total {time.monotonic() - t0:.1f} s incl. start-up'
                  f'{", sim time " + sim_time if layout == "composed" else ""}'
                  f'{", intra-process " + ipc if layout == "composed" else ""})')
            case = (layout, transport, mode, ctrl, ex, sim_time, ipc)
            cpu = facts.get('cpu_us_per_step', {})
            figures.setdefault(case, []).append((f['steps_per_s'], sum(cpu.values())))
            print('    CPU per step, us (while running): ' + ', '.join(
                f'{n} {c:.0f}' for n, c in facts.get('cpu_us_per_step', {}).items()))
            if 'cpu_us_per_step_by_node' in facts:
                print('    callbacks CPU per step, us (whole run, the longest call of each '
                      'node left out): ' + ', '.join(
                          f'{n} {c:.0f}' for n, c in facts['cpu_us_per_step_by_node'].items()))
            print(f'    load average now: {os.getloadavg()[0]:.2f}')
    print(f'load average after: {os.getloadavg()[0]:.2f}')
    print('median over the repeats: steps/s, CPU us per step (all processes)')
    for case, runs_ in figures.items():
        sps = sorted(r[0] for r in runs_)
        cpu = sorted(r[1] for r in runs_)
        print(f'    {" ".join(case)}: {sps[len(sps) // 2]:.0f} steps/s '
              f'({sps[0]:.0f}-{sps[-1]:.0f}), {cpu[len(cpu) // 2]:.0f} us CPU per step')
    for case in figures:
        if case[-1] == 'on' and case[:-1] + ('off',) in figures:
            pairs = zip(figures[case], figures[case[:-1] + ('off',)])
            ratios = sorted(a[0] / b[0] for a, b in pairs)
            each = ', '.join(f'{r:.2f}' for r in ratios)
            print(f'    intra-process on/off, steps/s, {" ".join(case[:-1])}: '
                  f'{ratios[len(ratios) // 2]:.2f} (pair by pair {each})')


if __name__ == '__main__':
    main()
