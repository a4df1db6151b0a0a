"""Coverage and wall time of hoist-calibrate on rigs drawn from the priors (issue 21).

For each of ``--rigs`` rigs drawn from the packaged priors (seed ``--seed``, rig i), records a
session with the fixed-gain PI (the offline closed loop, which the lock-step graph equals
sample for sample; the project's bag writer), calibrates the twin from the bag with
``hoist-calibrate`` and compares with the drawn values. Prints per parameter its coverage
(share of rigs whose drawn value lies in the reported 95 % interval, among the rigs where the
parameter came out identified, with the Wilson interval), the held-out RMSE of F_z1 - F_z2
against the noise floor, and the wall time of rig 0 with 1 and with 2 workers.

    .venv/bin/python bench/calibrate.py [--rigs 20] [--seed 2200] [--profile full]
                                        [--workers 2] [--timing] [--out DIR]

``--profile short`` runs 6 s sessions instead of the drawn 27-39 s ones (a quick check).
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

SHORT = {'profile.idle_start_s': 0.5, 'profile.hoist_height_m': 1.5,
         'profile.accel_time_s': 0.75, 'profile.stop_s': 0.5, 'profile.idle_end_s': 0.5}


def record(seed: int, rig: int, short: bool, bag: Path) -> dict:
    """Draw rig ``rig`` of ``seed``, run the fixed-gain PI, write the bag; return the values."""
    from hoist_experiments.offline import run_offline
    from hoist_experiments.priors import load_priors
    from hoist_bags.bag_writer import write_run

    pri = load_priors()
    values, noise_seed = pri.sample(seed, rig)
    scen = pri.scenario(values, pri.base())
    if short:
        scen = scen.replace(SHORT)
    write_run(bag, run_offline(scen, 'pi', seed=noise_seed))
    return values


def calibrate(bag: Path, out: Path, workers: int) -> float:
    """Run hoist-calibrate; return its wall time."""
    exe = Path(sys.executable).parent / 'hoist-calibrate'
    t0 = time.perf_counter()
    subprocess.run([str(exe), str(bag), '--out', str(out), '--workers', str(workers),
                    '--no-figures'], check=True, stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL)
    return time.perf_counter() - t0


def main() -> None:
    from hoist_experiments.stats import wilson_interval

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--rigs', type=int, default=20)
    parser.add_argument('--seed', type=int, default=2200)
    parser.add_argument('--profile', choices=('full', 'short'), default='full')
    parser.add_argument('--workers', type=int, default=2)
    parser.add_argument('--timing', action='store_true',
                        help='also calibrate rig 0 with 1 worker (and 2) and print both times')
    parser.add_argument('--out', default=None, help='keep the bags and outputs here')
    args = parser.parse_args()
    tmp = None if args.out else tempfile.TemporaryDirectory()
    root = Path(args.out or tmp.name)
    root.mkdir(parents=True, exist_ok=True)
    cover: dict = {}
    ratios = []
    walls = []
    for i in range(args.rigs):
        bag = root / f'rig{i:03d}_bag'
        if not bag.exists():
            truth = record(args.seed, i, args.profile == 'short', bag)
            (root / f'rig{i:03d}_truth.json').write_text(json.dumps(truth))
        truth = json.loads((root / f'rig{i:03d}_truth.json').read_text())
        out = root / f'rig{i:03d}_out'
        walls.append(calibrate(bag, out, args.workers))
        rep = json.loads((out / 'calibration.json').read_text())
        ratios.append(rep['heldout']['ratio_to_noise_floor'])
        for n, e in rep['parameters'].items():
            c = cover.setdefault(n, {'identified': 0, 'inside': 0, 'weak': 0, 'not': 0})
            ident = e.get('identifiability')
            if ident == 'identified':
                c['identified'] += 1
                if e['kind'] == 'discrete':
                    c['inside'] += int(truth[n] in e['set95'])
                elif e.get('ci95') is not None:
                    lo, hi = e['ci95']
                    c['inside'] += int(lo <= truth[n] <= hi)
                else:
                    c['inside'] += int(np.isclose(e['value'], truth[n], rtol=1e-6))
            elif ident == 'weak':
                c['weak'] += 1
            else:
                c['not'] += 1
        print(f'rig {i}: {walls[-1]:.1f} s, held-out RMSE / noise floor '
              f'{ratios[-1]:.3f}', flush=True)
    print(f'\n{args.rigs} rigs, seed {args.seed}, profile {args.profile}, '
          f'{args.workers} workers; load average {os.getloadavg()[0]:.1f}')
    print('\n| parameter | identified | covered | coverage [95 %] | weak | not informed |')
    print('|---|---|---|---|---|---|')
    for n, c in cover.items():
        if c['identified']:
            lo, hi = wilson_interval(c['inside'], c['identified'])
            cov = f'{c["inside"] / c["identified"]:.0%} [{lo:.0%}, {hi:.0%}]'
        else:
            cov = '-'
        print(f'| {n} | {c["identified"]} | {c["inside"]} | {cov} | {c["weak"]} | '
              f'{c["not"]} |')
    r = np.array(ratios)
    print(f'\nheld-out RMSE of F1 - F2 / noise floor: median {np.median(r):.3f}, max '
          f'{r.max():.3f}; within 10 %: {np.mean(r <= 1.1):.0%} of rigs')
    print(f'wall per calibration ({args.workers} workers): median {np.median(walls):.1f} s, '
          f'max {max(walls):.1f} s')
    if args.timing:
        for w in (1, 2):
            t = calibrate(root / 'rig000_bag', root / f'timing_w{w}', w)
            print(f'rig 0 with {w} worker(s): {t:.1f} s wall (load average '
                  f'{os.getloadavg()[0]:.1f})')
    if tmp is not None:
        tmp.cleanup()


if __name__ == '__main__':
    main()
