"""Real-time factor of the offline closed loop, one full-profile run per controller.

Prints, per controller, the simulated seconds over the wall seconds of the compiled loop
(rig + TDO + CDO + controller, numba) and of the whole ``run_offline`` call (setup, noise
draws and the RunRecord included). numba compilation is excluded: a short warm-up run on
the ``short`` scenario compiles every kernel first (numba caches to disk, so later processes
start warm anyway). Target: >= 50x real time.

    .venv/bin/python bench/offline.py [--scenario FILE] [--seed N]
"""

import argparse
import time

from hoist_control.registry import CONTROLLERS
from hoist_experiments.offline import run_offline
from hoist_msgs_py.scenario import load_scenario, packaged_scenario_path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--scenario', default=None)
    parser.add_argument('--seed', type=int, default=None)
    args = parser.parse_args()
    short = packaged_scenario_path('short.yaml')
    t0 = time.perf_counter()
    run_offline(load_scenario(short), 'mdobc')          # warm-up: compile
    print(f'warm-up (compile or load the numba cache): {time.perf_counter() - t0:.2f} s')
    scen = load_scenario(args.scenario)
    print(f'scenario {scen.name}, seed {scen.seed if args.seed is None else args.seed}')
    print(f'{"controller":10s} {"sim_s":>7s} {"loop_s":>7s} {"loop RTF":>9s} '
          f'{"call_s":>7s} {"call RTF":>9s}')
    worst = float('inf')
    for name in CONTROLLERS:
        t0 = time.perf_counter()
        rec = run_offline(scen, name, seed=args.seed)
        call_s = time.perf_counter() - t0
        sim_s = rec.meta['n_steps'] * rec.dt_s
        loop_s = rec.meta['loop_wall_s']
        worst = min(worst, sim_s / call_s)
        print(f'{name:10s} {sim_s:7.1f} {loop_s:7.3f} {sim_s / loop_s:8.1f}x '
              f'{call_s:7.3f} {sim_s / call_s:8.1f}x')
    print(f'slowest whole run: {worst:.1f}x real time (target >= 50x)')


if __name__ == '__main__':
    main()
