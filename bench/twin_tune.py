"""Twin -> tune -> deploy on rigs drawn from the priors (issue 21).

For each of ``--rigs`` rigs drawn from the packaged priors (seed ``--seed``, rig i): record a
session with the fixed-gain PI (offline closed loop, the project's bag writer), calibrate the
twin from the bag (``hoist-calibrate``), tune the controller on the twin
(``hoist-tune --priors DIR/twin_priors.yaml``), tune it on the truth itself (a priors file whose
base is the drawn rig and whose one parameter has a negligible range: only the noise
realisation varies between its rigs), then run the fixed, the twin-tuned and the truth-tuned
gains on the *drawn* rig (``--eval-seeds`` noise realisations) and print the RMSE of F_z1 - F_z2
of each and the share of the truth-tuned improvement the twin-tuned gains get, with the mean
over the rigs and its 95 % normal interval.

    .venv/bin/python bench/twin_tune.py [--rigs 20] [--seed 2300] [--controller pi]
                                        [--trials 40] [--train-rigs 4] [--profile full]
                                        [--eval-seeds 4] [--restarts 2] [--workers 2]
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import yaml

SHORT = {'profile.idle_start_s': 0.5, 'profile.hoist_height_m': 1.5,
         'profile.accel_time_s': 0.75, 'profile.stop_s': 0.5, 'profile.idle_end_s': 0.5}


def _run(args):
    subprocess.run([str(Path(sys.executable).parent / args[0])] + [str(a) for a in args[1:]],
                   check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def _tuned_gains(out: Path, controller: str):
    from hoist_experiments.tune import settings_of

    rep = json.loads((out / 'tuning.json').read_text())
    return settings_of(controller, rep['best']['params'])


def main() -> None:
    from hoist_experiments.batch import run_rig_metrics
    from hoist_experiments.offline import run_offline
    from hoist_experiments.priors import load_priors
    from hoist_experiments.stats import mean_interval
    from hoist_bags.bag_writer import write_run

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--rigs', type=int, default=20)
    parser.add_argument('--seed', type=int, default=2300)
    parser.add_argument('--controller', default='pi')
    parser.add_argument('--trials', type=int, default=40)
    parser.add_argument('--train-rigs', type=int, default=4)
    parser.add_argument('--eval-seeds', type=int, default=4)
    parser.add_argument('--profile', choices=('full', 'short'), default='full')
    parser.add_argument('--workers', type=int, default=2)
    parser.add_argument('--restarts', type=int, default=2, help="hoist-calibrate's --restarts")
    parser.add_argument('--out', default=None)
    args = parser.parse_args()
    tmp = None if args.out else tempfile.TemporaryDirectory()
    root = Path(args.out or tmp.name)
    root.mkdir(parents=True, exist_ok=True)
    pri = load_priors()
    shares = []
    ctl = args.controller
    common = ['--controller', ctl, '--train-rigs', args.train_rigs, '--test-rigs', 1,
              '--trials', args.trials, '--workers', args.workers]
    for i in range(args.rigs):
        d = root / f'rig{i:03d}'
        d.mkdir(exist_ok=True)
        values, noise_seed = pri.sample(args.seed, i)
        truth = pri.scenario(values, pri.base())
        if args.profile == 'short':
            truth = truth.replace(SHORT)
        bag = d / 'bag'
        if not bag.exists():
            write_run(bag, run_offline(truth, 'pi', seed=noise_seed))
        # the user knows the design their controllers were given (the bag does not)
        _run(['hoist-calibrate', bag, '--out', d / 'twin', '--workers', args.workers,
              '--restarts', args.restarts, '--no-figures', '--design-ea',
              truth.ropes.nominal_ea_n])
        twin_priors = d / 'twin' / 'twin_priors.yaml'
        truth_yaml = d / 'truth.yaml'
        data = truth.to_dict()
        data['name'] = 'truth'
        truth_yaml.write_text(yaml.safe_dump(data, sort_keys=False))
        sig = truth.sensors.tension_noise_n
        (d / 'truth_priors.yaml').write_text(yaml.safe_dump({
            'base_scenario': 'truth.yaml',
            'parameters': {'tension_noise_n': {'dist': 'uniform', 'low': sig,
                                               'high': sig * (1.0 + 1e-9),
                                               'set': ['sensors.tension_noise_n']}}}))
        _run(['hoist-tune', '--priors', twin_priors, '--out', d / 'tune_twin'] + common)
        _run(['hoist-tune', '--priors', d / 'truth_priors.yaml', '--out', d / 'tune_truth']
             + common)
        gains = {'twin': _tuned_gains(d / 'tune_twin', ctl),
                 'truth': _tuned_gains(d / 'tune_truth', ctl)}
        rmse = {}
        for name in ('fixed', 'twin', 'truth'):
            vals = []
            for e in range(args.eval_seeds):
                st = gains.get(name, {})
                res = run_rig_metrics(truth, [ctl], noise_seed + 1 + e,
                                      gains={ctl: st['gains']} if st else None,
                                      tdo_params={ctl: st['tdo']} if st.get('tdo') else None,
                                      cdo_params={ctl: st['cdo']} if st.get('cdo') else None)
                vals.append(res[ctl]['rmse_n'])
            rmse[name] = float(np.mean(vals))
        gain_truth = rmse['fixed'] - rmse['truth']
        share = (rmse['fixed'] - rmse['twin']) / gain_truth if gain_truth > 0 else float('nan')
        shares.append(share)
        print(f'rig {i}: RMSE on the drawn rig, fixed {rmse["fixed"]:.2f} N, twin-tuned '
              f'{rmse["twin"]:.2f} N, truth-tuned {rmse["truth"]:.2f} N; share of the '
              f'truth-tuned improvement {share:.2f}', flush=True)
    s = np.array([x for x in shares if np.isfinite(x)])
    if s.size:
        m, lo, hi = mean_interval(s)
        print(f'\nmean share over {s.size} rigs: {m:.2f} [{lo:.2f}, {hi:.2f}] (95 %); '
              f'load average {os.getloadavg()[0]:.1f}')
    print(f'{args.rigs} rigs of seed {args.seed}, profile {args.profile}, {args.trials} trials, '
          f'{args.train_rigs} training rigs, {args.eval_seeds} evaluation seeds, '
          f'{args.restarts} calibration start(s); rigs without a truth-tuned improvement: '
          f'{len(shares) - s.size}')
    if tmp is not None:
        tmp.cleanup()


if __name__ == '__main__':
    main()
