"""Coverage and wall time of hoist-calibrate on rigs drawn from the priors (issue 21).

For each of ``--rigs`` rigs drawn from the packaged priors (seed ``--seed``, rig i), records a
session with the fixed-gain PI (the offline closed loop, which the lock-step graph equals
sample for sample; the project's bag writer), calibrates the twin from the bag with
``hoist-calibrate`` and compares with the drawn values. Prints per parameter its coverage
(share of rigs whose drawn value lies in the reported 95 % interval, among the rigs where the
parameter came out identified, with the Wilson interval), the held-out RMSE of F_z1 - F_z2
against the noise floor, and the wall time of rig 0 with 1 and with 2 workers.

    .venv/bin/python bench/calibrate.py [--rigs 20] [--seed 2200] [--profile full]
                                        [--workers 2] [--restarts 2] [--timing] [--out DIR]
                                        [--reuse]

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


def calibrate(bag: Path, out: Path, workers: int, restarts: int = 2) -> float:
    """Run hoist-calibrate; return its wall time."""
    exe = Path(sys.executable).parent / 'hoist-calibrate'
    t0 = time.perf_counter()
    subprocess.run([str(exe), str(bag), '--out', str(out), '--workers', str(workers),
                    '--restarts', str(restarts), '--no-figures'], check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t0


METHODS = (('jackknife', 'jackknife_sd_z'), ('sandwich', 'sandwich_sd_z'),
           ('laplace', 'laplace_sd_z'))


def standardised(rep: dict, truth: dict) -> dict:
    """Per fitted, identified parameter: (z_fit - z_true) / sd under each method."""
    from hoist_experiments.calibrate import to_z
    from hoist_experiments.priors import load_priors

    pri = {p.name: p for p in load_priors().priors}
    out = {}
    for n, e in rep['parameters'].items():
        if e['kind'] != 'fit' or e['identifiability'] == 'not_informed':
            continue
        zt = to_z(pri[n], truth[n])
        out[n] = {m: (e['z'] - zt) / max(e[key], 1e-300) for m, key in METHODS}
    return out


def main() -> None:
    from hoist_experiments.stats import wilson_interval

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--rigs', type=int, default=20)
    parser.add_argument('--seed', type=int, default=2200)
    parser.add_argument('--profile', choices=('full', 'short'), default='full')
    parser.add_argument('--workers', type=int, default=2)
    parser.add_argument('--restarts', type=int, default=2,
                        help="hoist-calibrate's --restarts for the coverage rigs (the timing "
                             'runs use its default, 2)')
    parser.add_argument('--timing', action='store_true',
                        help='also calibrate rig 0 with 1 worker (and 2) and print both times')
    parser.add_argument('--out', default=None, help='keep the bags and outputs here')
    parser.add_argument('--only', default=None,
                        help='comma-separated rig numbers to run instead of 0..rigs-1 (several '
                             'processes on one --out; summarise all with --reuse)')
    parser.add_argument('--reuse', action='store_true',
                        help='summarise the rigs already calibrated in --out as they are '
                             "(their wall time is calibration.json's, the load average today's)")
    args = parser.parse_args()
    tmp = None if args.out else tempfile.TemporaryDirectory()
    root = Path(args.out or tmp.name)
    root.mkdir(parents=True, exist_ok=True)
    cover: dict = {}
    ratios = []
    walls = []
    loads = []
    tvals: dict = {}
    order = range(args.rigs) if args.only is None else [int(t) for t in args.only.split(',')]
    for i in order:
        bag = root / f'rig{i:03d}_bag'
        if not bag.exists():
            truth = record(args.seed, i, args.profile == 'short', bag)
            (root / f'rig{i:03d}_truth.json').write_text(json.dumps(truth))
        truth = json.loads((root / f'rig{i:03d}_truth.json').read_text())
        out = root / f'rig{i:03d}_out'
        done = out / 'calibration.json'
        if args.reuse and done.exists():
            walls.append(json.loads(done.read_text())['wall_s'])
        else:
            walls.append(calibrate(bag, out, args.workers, args.restarts))
        loads.append(os.getloadavg()[0])
        rep = json.loads(done.read_text())
        ratios.append(rep['heldout']['ratio_to_noise_floor'])
        q = rep['interval_quantile']
        for n, t in standardised(rep, truth).items():
            tvals.setdefault(n, []).append(t)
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
        print(f'rig {i}: {walls[-1]:.1f} s (load average {loads[-1]:.1f}), held-out RMSE / '
              f'noise floor {ratios[-1]:.3f}', flush=True)
    print(f'\n{args.rigs} rigs, seed {args.seed}, profile {args.profile}, '
          f'{args.workers} workers, {args.restarts} restart(s); load average '
          f'{os.getloadavg()[0]:.1f}')
    print('\nreported intervals (calibration.json ci95):')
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
    print(f'\nfitted parameters (identified or weak), (z_fit - z_true) / sd per method; '
          f'covered: |t| <= {q:.3f} (the t quantile of the last rig)')
    print('\n| parameter | n | mean t (jackknife) | ' +
          ' | '.join(f'{m} covered' for m, _ in METHODS) + ' |')
    print('|---|---|---|' + '---|' * len(METHODS))
    tot = {m: [0, 0] for m, _ in METHODS}
    for n, ts in tvals.items():
        cells = []
        for m, _ in METHODS:
            k = sum(abs(t[m]) <= q for t in ts)
            tot[m][0] += k
            tot[m][1] += len(ts)
            cells.append(f'{k}/{len(ts)}')
        mean_t = float(np.mean([t['jackknife'] for t in ts]))
        print(f'| {n} | {len(ts)} | {mean_t:+.2f} | ' + ' | '.join(cells) + ' |')
    print('| all | | | ' + ' | '.join(
        f'{k}/{m_} ({k / max(m_, 1):.0%})' for k, m_ in tot.values()) + ' |')
    r = np.array(ratios)
    print(f'\nheld-out RMSE of F1 - F2 / noise floor: median {np.median(r):.3f}, max '
          f'{r.max():.3f}; within 10 %: {np.mean(r <= 1.1):.0%} of rigs')
    print(f'wall per calibration ({args.workers} workers): median {np.median(walls):.1f} s, '
          f'max {max(walls):.1f} s; load average during the runs {min(loads):.1f}-'
          f'{max(loads):.1f}')
    if args.timing:
        for w in (1, 2):
            t = calibrate(root / 'rig000_bag', root / f'timing_w{w}', w)
            print(f'rig 0 with {w} worker(s): {t:.1f} s wall (load average '
                  f'{os.getloadavg()[0]:.1f})')
    if tmp is not None:
        tmp.cleanup()


if __name__ == '__main__':
    main()
