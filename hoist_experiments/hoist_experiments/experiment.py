"""``hoist-experiment``: run the controllers of Table 3 on one scenario and write the results.

.. code-block:: text

    hoist-experiment --mode offline|graph --controllers all|none,pi,... --out DIR
                     [--scenario FILE] [--seed N] [--timing lockstep|realtime]
                     [--layout composed|processes] [--live-view PORT] [--rt-priority N]

``--mode offline`` runs the closed loop in-process (:func:`hoist_experiments.offline.run_offline`);
``--mode graph`` starts the ROS node graph (:func:`hoist_experiments.graph.run_graph`): with
``--layout composed`` (the default) tdo, cdo, controller and rig in one ``hoist_container``
process on one executor and the recorder in its own process; with ``--layout processes`` one
process per node (docs/architecture.md). ``metrics.json`` names each run's layout and timing
and, in real time, the rig's own timing figures (``realtime``). With
``--live-view PORT`` also has the recorder serve every topic to Foxglove on
``ws://127.0.0.1:PORT`` (docs/live-view.md). In real time the process that holds the rig (the
container, or the rig's own process) runs its thread under ``SCHED_FIFO`` at ``--rt-priority``
(default 50; 0: normal scheduling) with its memory locked, where the machine permits it (a
warning in its log where not); ``metrics.json`` records the priority that was in force
(``realtime.rt_priority``). Lock-step runs keep normal scheduling (docs/timing.md). Both write
``DIR/metrics.json``, ``DIR/table3.md`` and ``DIR/figures/`` (:mod:`hoist_experiments.results`)
and print the table. Exit status: 0; 2 for bad arguments; 1 if the graph could not run; 3 if
a run was aborted (a node died or the rig went to its safe state; the results written cover
the samples before the abort and ``metrics.json`` names the reason).
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Dict, List, Optional, Sequence

from hoist_control.registry import CONTROLLERS
from hoist_experiments.cli_types import int_in

MODES = ('offline', 'graph')

#: Exit status when a run was aborted (its results are still written).
EXIT_ABORTED = 3


def parse_controllers(text: str) -> List[str]:
    """Return the controller names of ``--controllers`` (``all`` or a comma list).

    Raises
    ------
    argparse.ArgumentTypeError
        Naming the unknown names, or if the list is empty.
    """
    text = text.strip()
    if text == 'all':
        return list(CONTROLLERS)
    names: List[str] = []
    for part in text.split(','):
        name = part.strip()
        if name and name not in names:
            names.append(name)
    unknown = [n for n in names if n not in CONTROLLERS]
    if unknown:
        raise argparse.ArgumentTypeError(
            f'unknown controller(s) {", ".join(repr(n) for n in unknown)}; choose from '
            f'all or a comma list of {", ".join(CONTROLLERS)}')
    if not names:
        raise argparse.ArgumentTypeError('no controller given')
    return names


_seed = int_in('seed', 0)
_port = int_in('port', 1, 65535)
_rt_priority = int_in('priority', 0, 99)


def build_parser() -> argparse.ArgumentParser:
    """Return the argument parser of ``hoist-experiment``."""
    parser = argparse.ArgumentParser(
        prog='hoist-experiment',
        description="Run the tension controllers of the paper's Table 3 on one scenario and "
                    'write metrics.json, table3.md and figures.')
    parser.add_argument('--mode', choices=MODES, default='offline',
                        help='offline: in-process closed loop; graph: the ROS node graph')
    parser.add_argument('--controllers', type=parse_controllers, default=list(CONTROLLERS),
                        help=f'all, or a comma list of {", ".join(CONTROLLERS)} (default all)')
    parser.add_argument('--out', required=True, help='output directory')
    parser.add_argument('--scenario', default=None,
                        help="scenario YAML file (default: the paper's rig)")
    parser.add_argument('--seed', type=_seed, default=None,
                        help="seed of the rig's randomness (default: the scenario's)")
    parser.add_argument('--timing', choices=('lockstep', 'realtime'), default='lockstep',
                        help='graph mode only: lock-step (default) or real time')
    parser.add_argument('--layout', choices=('composed', 'processes'), default='composed',
                        help='graph mode only: the nodes in one process (composed, default) '
                        'or one process per node')
    parser.add_argument('--intra-process', choices=('on', 'off'), default=None,
                        help='graph mode, composed only: hand messages between the nodes of '
                        'the container without DDS (on, default) or send every one through '
                        'DDS (off); readers elsewhere get every message either way')
    parser.add_argument('--rt-priority', type=_rt_priority, default=None, metavar='N',
                        help='graph mode, real time only: SCHED_FIFO priority of the process '
                        'that holds the rig (default 50; 0: normal scheduling)')
    parser.add_argument('--no-figures', action='store_true',
                        help='write metrics.json and table3.md only (as hoist-sweep)')
    parser.add_argument('--live-view', type=_port, default=None, metavar='PORT',
                        help='graph mode only: serve every topic live to Foxglove on '
                        'ws://127.0.0.1:PORT (served by the recorder; docs/live-view.md)')
    return parser


def run_offline_all(scenario, names: Sequence[str], seed: Optional[int] = None,
                    show_progress: bool = True):
    """Run ``names`` offline one after the other; return ``(records, wall_s)``."""
    from tqdm import tqdm

    from hoist_experiments.offline import run_offline
    from hoist_plant.rig import RigModel

    n = RigModel(scenario, seed=seed).n_steps
    records: Dict[str, object] = {}
    wall: Dict[str, float] = {}
    with tqdm(total=n * len(names), unit='step', unit_scale=True, disable=not show_progress,
              desc='offline') as bar:
        for name in names:
            bar.set_postfix_str(name)
            done = [0]

            def progress(k: int, total: int, done=done) -> None:
                bar.update(k - done[0])
                done[0] = k

            t0 = time.perf_counter()
            records[name] = run_offline(scenario, name, seed=seed, progress=progress)
            # the run's wall time without the one-off numba compilation of the loop
            wall[name] = time.perf_counter() - t0 - records[name].meta['compile_s']
    return records, wall


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of ``hoist-experiment``."""
    parser = build_parser()
    args = parser.parse_args(argv)
    from hoist_experiments.graph_processes import interrupted_exit_code, stop_on_signals
    from hoist_msgs_py.scenario import ScenarioError, load_scenario

    stop_on_signals()           # SIGTERM / SIGHUP: the clean stop of Ctrl-C, nodes included

    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as exc:
        parser.error(f'--scenario: {exc}')
    if args.live_view is not None and args.mode != 'graph':
        parser.error('--live-view: only with --mode graph (the offline mode has no topics)')
    if args.rt_priority is not None and (args.mode, args.timing) != ('graph', 'realtime'):
        parser.error('--rt-priority: only with --mode graph --timing realtime (lock-step and '
                     'offline runs keep normal scheduling)')
    if args.intra_process is not None and (args.mode, args.layout) != ('graph', 'composed'):
        parser.error('--intra-process: only with --mode graph --layout composed (node '
                     'processes always talk through DDS)')
    if args.mode == 'offline':
        records, wall = run_offline_all(scenario, args.controllers, args.seed)
    else:
        from hoist_experiments.graph import GraphOptions, run_graph
        from hoist_experiments.graph_processes import GraphError

        try:
            options = GraphOptions(seed=args.seed, timing=args.timing, progress=True,
                                   layout=args.layout, rt_priority=args.rt_priority,
                                   live_view_port=args.live_view,
                                   intra_process=args.intra_process != 'off')
            records, wall = run_graph(scenario, list(args.controllers), args.out, options)
        except GraphError as exc:
            print(f'hoist-experiment: the graph failed: {exc}', file=sys.stderr)
            return 1
        except KeyboardInterrupt as exc:
            print(f'hoist-experiment: {str(exc) or "interrupted"}; the node processes it started '
                  'are stopped, no results written', file=sys.stderr)
            return interrupted_exit_code(exc)
    from hoist_experiments.results import aborted_runs, table3_markdown, write_results

    metrics = write_results(args.out, args.mode, scenario.to_dict(), records, wall,
                            figures=not args.no_figures)
    aborted = aborted_runs(records)
    print(table3_markdown(metrics, args.mode, scenario.name, aborted))
    print(f'results written to {args.out}')
    for name, reason in aborted.items():
        print(f'hoist-experiment: run {name!r} was aborted: {reason}', file=sys.stderr)
    return EXIT_ABORTED if aborted else 0


if __name__ == '__main__':
    sys.exit(main())
