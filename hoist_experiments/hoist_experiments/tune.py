"""``hoist-tune``: tune one controller's gains over training rigs, judge them on held-out rigs.

.. code-block:: text

    hoist-tune --controller NAME --train-rigs N --test-rigs M --trials T --out DIR
               [--priors FILE] [--seed S] [--scheduler ADDRESS] [--workers N] [--batch B]

The rules (search space, constraints, held-out rigs) are docs/robustness.md, section 1,
written before the first run. In short: optuna's TPE sampler (seeded, trials one after the
other, the first trial the fixed gains) minimises the mean RMSE of F_z1 - F_z2 over training
rigs ``0 .. N-1`` of seed S, drawn from the priors as in ``hoist-sweep``; a trial is infeasible
(scored :data:`INFEASIBLE`) if it breaks a condition after (19), the project's margin
(:func:`margin_check`), or diverges on any training rig. The best feasible gains and the fixed
ones then run on the test rigs ``TEST_OFFSET + j`` (disjoint from the training rigs for any N).
``hoist-tune --compare DIR [DIR ...]`` prints the fixed-vs-tuned table of several runs and how
often each tuned controller beats each other one on the same test rigs. Writes
``DIR/tuning.json`` (trials, best, fixed-vs-tuned test metrics, per test rig) and
``DIR/gains.yaml``, a ROS 2 params file for the ``controller`` node (and the ``tdo`` / ``cdo``
nodes' observer parameters). Exit status 0; 2 for a bad flag or priors file; 1 if the cluster
cannot be reached or no trial was feasible.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from hoist_control.controllers import CONTROLLERS
from hoist_control.gains import Gains, GainError, check_stability_conditions
from hoist_experiments.priors import Priors, PriorsError, load_priors
from hoist_experiments.stats import mean_interval, wilson_interval
from hoist_control.tuning import is_stable

__all__ = ['SEARCH_SPACE', 'TEST_OFFSET', 'INFEASIBLE', 'MARGIN_FACTORS', 'settings_of',
           'margin_check', 'tune', 'gains_yaml', 'fair_comparison_markdown',
           'head_to_head_markdown', 'compare_main', 'main']

#: Test rig j is rig ``TEST_OFFSET + j`` of the seed (training rigs are 0 .. N-1).
TEST_OFFSET = 1_000_000
#: Objective of an infeasible trial (RMSE in N are well below it).
INFEASIBLE = 1.0e6
#: Grid ratio of the margin procedure (docs/controllers.md: 47 points from 1 to 0.005).
GRID_RATIO = 0.005 ** (1.0 / 46.0)
#: Multiples of the tuned gains that must be stable on the design model (docs/robustness.md).
MARGIN_FACTORS = (1.0, 2.0, 2.0 * GRID_RATIO, 2.0 * GRID_RATIO ** 2)

#: Search space per controller: parameter -> (low, high), all log-uniform (docs/robustness.md).
_BC = {'k1': (30.0, 900.0), 'k2': (10.0, 300.0), 'k3': (12.0, 360.0)}
SEARCH_SPACE: Dict[str, Dict[str, Tuple[float, float]]] = {
    'pi': {'kp_v_per_n': (0.002, 0.06), 'ki_v_per_n_s': (0.005, 1.0)},
    'bc': dict(_BC),
    'tdo_bc': {**_BC, 'lambda_s': (0.01, 1.0)},
    'cdo_bc': {**_BC, 'k_d': (2.0, 200.0)},
    'mdobc': {**_BC, 'lambda_s': (0.01, 1.0), 'k_d': (2.0, 200.0)},
}
#: The CDO's off-diagonal gains are kept at the paper's (NOTES).
K_D_OFF = 0.1


def settings_of(controller: str, params: Mapping[str, float]) -> Dict[str, Any]:
    """Return ``{'gains': Gains, 'tdo': TdoParams, 'cdo': CdoParams}`` of trial parameters.

    Parameters absent from ``params`` keep their fixed values. The gain set's ``lambda_s`` and
    ``cdo_gain_matrix`` (used only for (19)) are the observers' own.
    """
    from hoist_observers.cdo import CdoParams
    from hoist_observers.tdo import TdoParams

    g = Gains()
    kw: Dict[str, Any] = {}
    for k in ('k1', 'k2', 'k3'):
        if k in params:
            kw[k] = (float(params[k]),) * 2
    for k in ('kp_v_per_n', 'ki_v_per_n_s'):
        if k in params:
            kw[k] = float(params[k])
    tdo = TdoParams(lambda_s=(float(params['lambda_s']),) * 2 if 'lambda_s' in params
                    else g.lambda_s)
    kd = float(params['k_d']) if 'k_d' in params else None
    cdo = CdoParams(gain_matrix=((kd, K_D_OFF), (K_D_OFF, kd)) if kd is not None
                    else g.cdo_gain_matrix)
    kw.update(tdo=tdo, cdo=cdo)
    return {'gains': replace(g, **kw), 'tdo': tdo, 'cdo': cdo}


def margin_check(controller: str, gains: Gains, scenario: Any) -> Optional[str]:
    """Return None if ``gains`` meet the project's margin, else the reason (docs/robustness.md).

    BC family: BC with the backstepping gains times each of :data:`MARGIN_FACTORS` is stable
    on the design model at both rope lengths (sample 0 and wound in by the hoisting height);
    PI: the same with (K_p, K_I) times each factor. ``none`` has no gains.
    """
    from hoist_observers.design_model import DesignModel

    if controller == 'none':
        return None
    design = DesignModel.from_scenario_dict(scenario.design)
    v, se = scenario.valve, scenario.sensors
    test = 'pi' if controller == 'pi' else 'bc'
    for c in MARGIN_FACTORS:
        if test == 'pi':
            g = replace(gains, kp_v_per_n=c * gains.kp_v_per_n,
                        ki_v_per_n_s=c * gains.ki_v_per_n_s)
        else:
            g = replace(gains, k1=tuple(c * x for x in gains.k1),
                        k2=tuple(c * x for x in gains.k2), k3=tuple(c * x for x in gains.k3))
        for wound in (0.0, scenario.profile.hoist_height_m):
            if not is_stable(test, design, g, v.bandwidth_hz, v.damping_ratio,
                             se.velocity_filter_hz, scenario.dt_s, wound):
                return (f'margin: {test} with the gains times {c:.3f} is not stable on the '
                        f'design model with {wound:.1f} m of rope wound in')
    return None


def _constraints(controller: str, settings: Mapping[str, Any], scenario: Any,
                 margin: bool = True) -> Optional[str]:
    if controller != 'pi':
        try:
            check_stability_conditions(settings['gains'])
        except GainError as exc:
            return f'(19): {exc}'
    return margin_check(controller, settings['gains'], scenario) if margin else None


def _evaluate(client: Any, priors: Priors, seed: int, rigs: Sequence[int], controller: str,
              settings: Mapping[str, Any], batch: int) -> List[Dict[str, Any]]:
    """Run ``controller`` with ``settings`` on ``rigs`` over the cluster; rows in rig order."""
    from hoist_experiments.sweep import run_tasks

    rows: List[Dict[str, Any]] = []
    tasks = [((j,), (priors, seed, list(rigs[j:j + batch]), [controller],
                     {controller: settings}))
             for j in range(0, len(rigs), batch)]
    run_tasks(client, tasks, lambda key, r: rows.extend(r))
    return sorted(rows, key=lambda r: r['rig'])


def _metric_summary(rows: Sequence[Mapping[str, Any]]) -> Dict[str, Any]:
    rmse = np.array([r['rmse_n'] for r in rows])
    peak = np.array([r['peak_n'] for r in rows])
    div = int(sum(bool(r['diverged']) for r in rows))
    m, lo, hi = mean_interval(rmse)
    mp, lop, hip = mean_interval(peak)
    dl, dh = wilson_interval(div, len(rows))
    return {'rigs': len(rows), 'mean_rmse_n': m, 'mean_rmse_ci95': [lo, hi],
            'median_rmse_n': float(np.median(rmse)), 'mean_peak_n': mp,
            'mean_peak_ci95': [lop, hip], 'median_peak_n': float(np.median(peak)),
            'diverged': div, 'diverged_share_ci95': [dl, dh],
            'finite_rigs': int(np.isfinite(rmse).sum())}


def _paired(fixed: Sequence[Mapping[str, Any]], tuned: Sequence[Mapping[str, Any]]
            ) -> Dict[str, Any]:
    a = np.array([r['rmse_n'] for r in fixed])
    b = np.array([r['rmse_n'] for r in tuned])
    better = int(np.sum(np.where(np.isnan(b), np.inf, b) < np.where(np.isnan(a), np.inf, a)))
    lo, hi = wilson_interval(better, len(a))
    ok = np.isfinite(a) & np.isfinite(b)
    with np.errstate(divide='ignore', invalid='ignore'):
        ratio = b[ok] / a[ok]
    m, rlo, rhi = mean_interval(ratio)
    return {'tuned_better_rigs': better, 'tuned_better_share': better / len(a),
            'tuned_better_ci95': [lo, hi], 'mean_rmse_ratio_tuned_over_fixed': m,
            'mean_rmse_ratio_ci95': [rlo, rhi],
            'ratio_of_mean_rmse': float(np.mean(b[ok]) / np.mean(a[ok])) if ok.any()
            else float('nan')}


def tune(priors: Priors, controller: str, train_rigs: int, test_rigs: int, trials: int,
         seed: int, out: str, scheduler: Optional[str] = None, workers: Optional[int] = None,
         batch: int = 2, progress: bool = True, margin: bool = True) -> Dict[str, Any]:
    """Tune ``controller``; write ``out``/tuning.json and gains.yaml; return the report.

    ``margin=False`` drops the margin rule (a sensitivity run; docs/robustness.md keeps the
    rule as the default and labels such runs).

    Raises
    ------
    SweepError
        If the cluster cannot be reached.
    RuntimeError
        If no trial was feasible.
    """
    import optuna
    from tqdm import tqdm

    from hoist_experiments.sweep import cluster

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    space = SEARCH_SPACE[controller]
    base = priors.base()
    train = list(range(train_rigs))
    test = [TEST_OFFSET + j for j in range(test_rigs)]
    fixed = settings_of(controller, {})
    fixed_params = _fixed_params(controller)
    out_p = Path(out)
    out_p.mkdir(parents=True, exist_ok=True)
    log: List[Dict[str, Any]] = []
    t0 = time.perf_counter()
    sim = [0.0]
    with cluster(scheduler, workers) as client:
        def objective(trial: Any) -> float:
            params = {k: trial.suggest_float(k, lo, hi, log=True)
                      for k, (lo, hi) in space.items()}
            entry: Dict[str, Any] = {'number': trial.number, 'params': params}
            log.append(entry)
            try:
                st = settings_of(controller, params)
            except (GainError, ValueError) as exc:
                entry.update(feasible=False, reason=str(exc), value=INFEASIBLE)
                return INFEASIBLE
            reason = _constraints(controller, st, base, margin)
            if reason:
                entry.update(feasible=False, reason=reason, value=INFEASIBLE)
                return INFEASIBLE
            rows = _evaluate(client, priors, seed, train, controller, st, batch)
            sim[0] += sum(r['sim_s'] for r in rows)
            div = [r['rig'] for r in rows if r['diverged']]
            value = float(np.mean([r['rmse_n'] for r in rows]))
            if div:
                entry.update(feasible=False, reason=f'diverged on training rig(s) {div}',
                             value=INFEASIBLE, train_mean_rmse_n=value)
                return INFEASIBLE
            entry.update(feasible=True, value=value, train_mean_rmse_n=value)
            return value

        sampler = optuna.samplers.TPESampler(seed=seed)
        study = optuna.create_study(direction='minimize', sampler=sampler)
        study.enqueue_trial(fixed_params)
        with tqdm(total=trials, unit='trial', disable=not progress,
                  desc=f'hoist-tune {controller}') as bar:
            def cb(study: Any, trial: Any) -> None:
                bar.update(1)
                bar.set_postfix_str(f'best {study.best_value:.2f} N')

            study.optimize(objective, n_trials=trials, callbacks=[cb])
        feasible = [e for e in log if e.get('feasible')]
        if not feasible:
            raise RuntimeError(f'no feasible trial among {trials}; see the reasons in '
                               f'{out}/tuning.json')
        best = min(feasible, key=lambda e: (e['value'], e['number']))
        tuned = settings_of(controller, best['params'])
        rows_fixed = _evaluate(client, priors, seed, test, controller, fixed, batch)
        rows_tuned = _evaluate(client, priors, seed, test, controller, tuned, batch)
        sim[0] += sum(r['sim_s'] for r in rows_fixed + rows_tuned)
    wall = time.perf_counter() - t0
    fixed_train = next(e for e in log if e['number'] == 0)
    report = {
        'controller': controller, 'seed': seed, 'priors_file': priors.path,
        'train_rigs': train, 'test_rigs': [test[0], test[-1]] if test else [],
        'trials': trials, 'margin_rule': margin,
        'search_space': {k: list(v) for k, v in space.items()},
        'sampler': f'optuna.samplers.TPESampler(seed={seed}), optuna {optuna.__version__}',
        'fixed_params': fixed_params, 'fixed_train_mean_rmse_n': fixed_train.get('value'),
        'fixed_train_feasible': fixed_train.get('feasible'),
        'fixed_train_reason': fixed_train.get('reason'),
        'best': best,
        'test': {'fixed': _metric_summary(rows_fixed), 'tuned': _metric_summary(rows_tuned),
                 'paired': _paired(rows_fixed, rows_tuned)},
        'test_per_rig': {
            'rig': [r['rig'] for r in rows_fixed],
            'fixed_rmse_n': [r['rmse_n'] for r in rows_fixed],
            'fixed_peak_n': [r['peak_n'] for r in rows_fixed],
            'tuned_rmse_n': [r['rmse_n'] for r in rows_tuned],
            'tuned_peak_n': [r['peak_n'] for r in rows_tuned]},
        'log': log, 'wall_s': wall, 'sim_s': sim[0],
        'realtime_factor': sim[0] / wall if wall > 0 else None,
    }
    (out_p / 'tuning.json').write_text(json.dumps(report, indent=1, default=_json),
                                       encoding='utf-8')
    (out_p / 'gains.yaml').write_text(gains_yaml(controller, tuned, report),
                                      encoding='utf-8')
    return report


def _json(v: Any) -> Any:
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    raise TypeError(type(v).__name__)


def _fixed_params(controller: str) -> Dict[str, float]:
    g = Gains()
    fixed = {'kp_v_per_n': g.kp_v_per_n, 'ki_v_per_n_s': g.ki_v_per_n_s, 'k1': g.k1[0],
             'k2': g.k2[0], 'k3': g.k3[0], 'lambda_s': g.lambda_s[0],
             'k_d': g.cdo_gain_matrix[0][0]}
    return {k: fixed[k] for k in SEARCH_SPACE[controller]}


def gains_yaml(controller: str, settings: Mapping[str, Any], report: Mapping[str, Any]
               ) -> str:
    """Return a ROS 2 params file: the controller's gains and the observers' parameters."""
    g: Gains = settings['gains']

    def arr(v: Sequence[float]) -> str:
        return '[' + ', '.join(repr(float(x)) for x in v) + ']'

    a = [x for row in g.cdo_gain_matrix for x in row]
    test = report['test']
    lines = [
        f'# Gains tuned by hoist-tune for {controller} (docs/robustness.md); load with',
        '#   controller --ros-args -r __ns:=/hoist --params-file gains.yaml',
        '# (the same file also sets the observer parameters of the tdo and cdo nodes).',
        f'# Training rigs 0..{len(report["train_rigs"]) - 1} of seed {report["seed"]}, '
        f'{report["trials"]} trials; held-out test mean RMSE: fixed '
        f'{test["fixed"]["mean_rmse_n"]:.2f} N, tuned {test["tuned"]["mean_rmse_n"]:.2f} N.',
        '/**/controller:',
        '  ros__parameters:',
        f'    controller: {controller}',
        f'    gains.k1: {arr(g.k1)}',
        f'    gains.k2: {arr(g.k2)}',
        f'    gains.k3: {arr(g.k3)}',
        f'    gains.kp_v_per_n: {float(g.kp_v_per_n)!r}',
        f'    gains.ki_v_per_n_s: {float(g.ki_v_per_n_s)!r}',
        f'    gains.centring_rate_per_s: {float(g.centring_rate_per_s)!r}',
        f'    gains.accel_filter_s: {float(g.accel_filter_s)!r}',
        f'    gains.lambda_s: {arr(g.lambda_s)}',
        f'    gains.cdo_gain_matrix: {arr(a)}',
        '/**/tdo:',
        '  ros__parameters:',
        f'    lambda_s: {arr(settings["tdo"].lambda_s)}',
        '/**/cdo:',
        '  ros__parameters:',
        f'    gain_matrix: {arr([x for row in settings["cdo"].gain_matrix for x in row])}',
    ]
    return '\n'.join(lines) + '\n'


def fair_comparison_markdown(reports: Sequence[Mapping[str, Any]]) -> str:
    """Return the fixed-vs-tuned table of several tuning reports (same test rigs)."""
    def ci(m: float, c: Sequence[float]) -> str:
        return f'{m:.1f} [{c[0]:.1f}, {c[1]:.1f}]'

    lines = ['| controller | RMSE fixed: mean [95 %] / median | RMSE tuned: mean [95 %] / '
             'median | peak fixed / tuned: median | diverged fixed / tuned | '
             'tuned better on [95 %] | tuned / fixed RMSE, mean of ratios [95 %] |',
             '|---|---|---|---|---|---|---|']
    for r in reports:
        t = r['test']
        f, u, p = t['fixed'], t['tuned'], t['paired']
        lines.append(
            f'| {r["controller"]} | {ci(f["mean_rmse_n"], f["mean_rmse_ci95"])} / '
            f'{f["median_rmse_n"]:.1f} | {ci(u["mean_rmse_n"], u["mean_rmse_ci95"])} / '
            f'{u["median_rmse_n"]:.1f} | {f["median_peak_n"]:.0f} / {u["median_peak_n"]:.0f} | '
            f'{f["diverged"]} / {u["diverged"]} of {f["rigs"]} | '
            f'{p["tuned_better_share"]:.0%} [{p["tuned_better_ci95"][0]:.0%}, '
            f'{p["tuned_better_ci95"][1]:.0%}] | '
            f'{p["mean_rmse_ratio_tuned_over_fixed"]:.2f} [{p["mean_rmse_ratio_ci95"][0]:.2f}, '
            f'{p["mean_rmse_ratio_ci95"][1]:.2f}] |')
    return '\n'.join(lines) + '\n'


def head_to_head_markdown(reports: Sequence[Mapping[str, Any]], which: str = 'tuned') -> str:
    """Return, for every pair of reports on the same test rigs, how often A beats B (RMSE)."""
    lines = [f'| A ({which}) | B ({which}) | A < B on RMSE [95 %] | mean RMSE A / B | '
             'median RMSE A / B |', '|---|---|---|---|---|']
    for i, a in enumerate(reports):
        for b in reports[i + 1:]:
            ra, rb = a['test_per_rig'], b['test_per_rig']
            if ra['rig'] != rb['rig']:
                continue
            x = np.array(ra[f'{which}_rmse_n'])
            y = np.array(rb[f'{which}_rmse_n'])
            k = int(np.sum(np.nan_to_num(x, nan=np.inf) < np.nan_to_num(y, nan=np.inf)))
            lo, hi = wilson_interval(k, x.size)
            ok = np.isfinite(x) & np.isfinite(y)
            lines.append(f'| {a["controller"]} | {b["controller"]} | {k / x.size:.0%} '
                         f'[{lo:.0%}, {hi:.0%}] ({k}/{x.size}) | '
                         f'{np.mean(x[ok]):.1f} / {np.mean(y[ok]):.1f} | '
                         f'{np.median(x):.1f} / {np.median(y):.1f} |')
    return '\n'.join(lines) + '\n'


def compare_main(dirs: Sequence[str]) -> int:
    """Print the fair-comparison tables of the tuning reports in ``dirs``."""
    reports = []
    for d in dirs:
        p = Path(d) / 'tuning.json'
        try:
            reports.append(json.loads(p.read_text(encoding='utf-8')))
        except (OSError, ValueError) as exc:
            print(f'hoist-tune --compare: cannot read {p}: {exc}', file=sys.stderr)
            return 2
    print(fair_comparison_markdown(reports))
    print(head_to_head_markdown(reports, 'tuned'))
    print(head_to_head_markdown(reports, 'fixed'))
    return 0


def build_parser() -> argparse.ArgumentParser:
    """Return the argument parser of ``hoist-tune``."""
    from hoist_experiments.cli_types import int_in
    from hoist_experiments.sweep import add_common_arguments

    parser = argparse.ArgumentParser(
        prog='hoist-tune',
        description="Tune a controller's gains (optuna TPE) over training rigs drawn from "
                    'the priors; compare fixed and tuned gains on held-out rigs.')
    parser.add_argument('--controller', required=True, choices=sorted(SEARCH_SPACE),
                        help='controller to tune')
    parser.add_argument('--train-rigs', type=int_in('--train-rigs', 1), required=True)
    parser.add_argument('--test-rigs', type=int_in('--test-rigs', 1), required=True)
    parser.add_argument('--trials', type=int_in('--trials', 1), required=True)
    parser.add_argument('--out', required=True, help='output directory')
    add_common_arguments(parser)
    parser.add_argument('--batch', type=int_in('--batch', 1), default=2,
                        help='rigs per dask task (default 2)')
    parser.add_argument('--no-margin', action='store_true',
                        help="drop the project's margin rule (a labelled sensitivity run; "
                             '(19) and no divergence still apply)')
    return parser


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of ``hoist-tune``."""
    from hoist_experiments.sweep import SweepError

    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == '--compare':
        return compare_main(argv[1:])
    parser = build_parser()
    args = parser.parse_args(argv)
    from hoist_experiments.graph_processes import interrupted_exit_code, stop_on_signals
    stop_on_signals()           # SIGTERM / SIGHUP: the clean stop of Ctrl-C (workers closed)
    assert args.controller in CONTROLLERS
    try:
        priors = load_priors(args.priors)
    except PriorsError as exc:
        parser.error(f'--priors: {exc}')
    try:
        rep = tune(priors, args.controller, args.train_rigs, args.test_rigs, args.trials,
                   args.seed, args.out, args.scheduler, args.workers, args.batch,
                   margin=not args.no_margin)
    except (SweepError, RuntimeError) as exc:
        print(f'hoist-tune: {exc}', file=sys.stderr)
        return 1
    except KeyboardInterrupt as exc:
        print(f'hoist-tune: {str(exc) or "interrupted"}', file=sys.stderr)
        return interrupted_exit_code(exc)
    print(fair_comparison_markdown([rep]))
    print(f'best trial {rep["best"]["number"]}: {rep["best"]["params"]}')
    print(f'{rep["sim_s"]:.0f} s simulated in {rep["wall_s"]:.1f} s wall '
          f'({rep["realtime_factor"]:.0f}x); written to {args.out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
