"""``hoist-calibrate``: a digital twin of the rig from recorded bags.

.. code-block:: text

    hoist-calibrate BAG [BAG ...] --out DIR [--params LIST] [--priors FILE] [--seed S]
                    [--scheduler ADDRESS] [--workers N] [--restarts R] [--design-ea N]
    hoist-calibrate --table3 FILE --out DIR [--priors FILE] [--workers N]   (calibrate_table3)

Fits the uncertain parameters of the rig model (the priors) to the bags with the core of
:mod:`hoist_experiments.calibrate` (method: docs/calibration.md). One fit per value of each
discrete parameter (the input delay) and per start (``--restarts``: the prior median, then
starts drawn with ``--seed``) runs as a task on the sweep's dask cluster
(:func:`hoist_experiments.sweep.cluster`); each finished fit is written at once to
``DIR/parts/``, so an interrupted calibration continues where it stopped when run again with
the same bags and settings. Writes

- ``DIR/twin.yaml``: the twin as a complete scenario file (``rig_sim``'s ``scenario``,
  ``hoist-experiment --scenario``);
- ``DIR/twin_priors.yaml``: a priors file on the twin (base ``twin.yaml``; the fitted
  parameters within their 95 % intervals, the others their priors) for ``hoist-sweep`` and
  ``hoist-tune --priors``;
- ``DIR/calibration.json``: values, 95 % intervals (method named), correlation,
  identifiability per parameter, the held-out prediction error;
- ``DIR/report.md`` and ``DIR/figures/``.

Exit status 0; 2 for a bad flag, priors file, bag or parameter (the message names it); 1 if
the cluster cannot be reached; 130 if interrupted (finished fits kept).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import sys
import time
from pathlib import Path
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np
import yaml

from hoist_experiments.calibrate import (BURN_IN_S, HOLDOUT_EVERY, OUT_CHANNELS, WINDOW_S, Z95,
                                         Z_SD, CalibrationError, Problem, Session,
                                         classify_parameters, fit_restart, interval_quantile,
                                         load_session,
                                         noise_levels, prior_interval, prior_median, to_value)
from hoist_experiments.cli_types import int_in, parse_with_priors
from hoist_experiments.priors import Priors

__all__ = ['calibrate', 'restart_task', 'main', 'build_parser', 'fit_warning',
           'EXIT_USAGE', 'POOR_FIT_MEAN_SQUARE']

EXIT_USAGE = 2
EXIT_CLUSTER = 1
#: Layout version of DIR (manifest and parts).
LAYOUT = 2
#: Posterior / prior standard deviation (in z) at or above which a parameter counts as not
#: informed by the data (left at its prior), and above which as weakly informed.
NOT_INFORMED_RATIO = 0.9
WEAK_RATIO = 0.5
#: Mean square of the scaled residual (1 at a perfect twin) above which the best fit is
#: reported as failed (docs/calibration.md, section 5.1: 1.2-1.5 converged, 128 and more not).
POOR_FIT_MEAN_SQUARE = 4.0
#: Covariance the intervals are taken from (docs/calibration.md, section 3): the window
#: jackknife (``cov_jackknife``) or the window-clustered sandwich (``cov_sandwich``).
INTERVAL_COV = 'cov_jackknife'
#: Method name of the intervals in calibration.json.
INTERVAL_METHOD = ('window_jackknife: delete-one-fit-window jackknife (CR3) of the estimate '
                   'in z, each deletion one Gauss-Newton step from the optimum with the prior '
                   'kept, 95 % t interval (G-1 degrees of freedom, G fit windows) in z mapped '
                   'to the value; the Laplace and the window-clustered sandwich (CR1) are '
                   'reported beside it')


def fit_warning(mean_square: float) -> Optional[str]:
    """Return the warning for a best fit whose scaled residual has ``mean_square``, or None."""
    if math.isfinite(mean_square) and mean_square < POOR_FIT_MEAN_SQUARE:
        return None
    return (f'the best fit leaves residuals of {mean_square:.3g} x the noise in mean square '
            f'(a twin that fits has about 1-1.5): a local minimum, its values and intervals '
            "are not the rig's; run again with more --restarts")


def restart_task(problem: Problem, z0: Sequence[float]) -> Dict[str, Any]:
    """One fit (a dask task): :func:`hoist_experiments.calibrate.fit_restart`, timed."""
    t0 = time.perf_counter()
    out = fit_restart(problem, z0)
    out['wall_s'] = time.perf_counter() - t0
    return out


def _digest_paths(paths: Sequence[str]) -> str:
    h = hashlib.sha256()
    for p in paths:
        pp = Path(p)
        files = sorted(pp.rglob('*')) if pp.is_dir() else [pp]
        for f in files:
            if f.is_file():
                h.update(f.name.encode())
                h.update(f.read_bytes())
    return h.hexdigest()


def _scales(noise: Mapping[str, Mapping[str, Any]], dt_s: float, vel_filter_hz: float
            ) -> Dict[str, float]:
    alpha = 1.0 - math.exp(-2.0 * math.pi * vel_filter_hz * dt_s)
    sx = noise['position']['sigma']
    return {'tension': noise['tension']['sigma'], 'pressure': noise['pressure']['sigma'],
            'position': sx,
            'velocity': alpha * sx / dt_s * math.sqrt(2.0 / (2.0 - alpha))}


def _parse_params(text: Optional[str], priors: Priors) -> List[str]:
    if text is None or text.strip() in ('', 'all'):
        return list(priors.names)
    names = [t.strip() for t in text.split(',') if t.strip()]
    bad = [n for n in names if n not in priors.names]
    if bad:
        raise CalibrationError(f'--params: {", ".join(bad)} not in the priors ({priors.path}); '
                               f'its parameters are {", ".join(priors.names)}')
    return names


def _combos(discrete: Sequence[str], by_name: Mapping[str, Any]) -> List[Dict[str, Any]]:
    combos: List[Dict[str, Any]] = [{}]
    for name in discrete:
        combos = [dict(c, **{name: v}) for c in combos for v in by_name[name].values]
    return combos


def calibrate(bags: Sequence[str], out: str, priors: Priors, params: Sequence[str],
              seed: int = 0, scheduler: Optional[str] = None, workers: Optional[int] = None,
              restarts: int = 2, progress: bool = True, figures: bool = True,
              design_ea_n: Optional[float] = None) -> Dict[str, Any]:
    """Calibrate the twin from ``bags`` into ``out``; return calibration.json's content.

    ``design_ea_n``: the rope EA of the design model the deployed controllers use (no bag
    tells it); the twin's ``ropes.nominal_ea_n`` and twin_priors.yaml then fix it.

    Raises
    ------
    CalibrationError
        For a bag or parameter the calibration cannot use (or a DIR of other settings).
    hoist_experiments.sweep.SweepError
        If the cluster cannot be reached.
    """
    from tqdm import tqdm

    from hoist_experiments.sweep import cluster, run_tasks

    t_start = time.perf_counter()
    sessions: List[Session] = [load_session(b) for b in bags]
    info = classify_parameters(priors)
    by_name = {p.name: p for p in priors.priors}
    base = priors.base()
    noise = noise_levels(sessions)
    scales = _scales(noise, sessions[0].dt_s, base.sensors.velocity_filter_hz)
    selected = set(params)
    free = [n for n in priors.names if n in selected and info[n].kind == 'fit']
    discrete = [n for n in priors.names if n in selected and info[n].kind == 'discrete']
    fixed: Dict[str, Any] = {}
    how: Dict[str, str] = {}
    for n in priors.names:
        kind = info[n].kind
        if n in free or n in discrete:
            continue
        if kind == 'noise' and n in selected:
            fixed[n] = noise[info[n].group]['sigma']
            how[n] = 'estimated from the bag noise (second differences), interval over blocks'
        elif kind == 'profile' and n in selected:
            fixed[n] = sessions[0].profile['profile.peak_speed_mps']
            how[n] = 'read from the recorded velocity reference'
        elif kind == 'design':
            fixed[n] = prior_median(by_name[n])
            given = '' if design_ea_n is None else f' (design EA given: {design_ea_n:g} N)'
            how[n] = ('not informed: sets only the design model the controllers know; left at '
                      f'{fixed[n]!r}{given}')
        else:
            fixed[n] = prior_median(by_name[n])
            how[n] = 'not selected (--params): held at the prior median'
    for n in discrete:
        fixed[n] = prior_median(by_name[n])
    out_p = Path(out)
    parts = out_p / 'parts'
    parts.mkdir(parents=True, exist_ok=True)
    manifest = {'layout': LAYOUT, 'bags_sha256': _digest_paths(bags),
                'priors_sha256': hashlib.sha256(Path(priors.path).read_bytes()).hexdigest(),
                'params': sorted(selected), 'seed': int(seed), 'restarts': int(restarts),
                'window_s': WINDOW_S, 'burn_in_s': BURN_IN_S, 'holdout_every': HOLDOUT_EVERY}
    man_path = out_p / 'calibrate_run.json'
    if man_path.exists():
        old = json.loads(man_path.read_text(encoding='utf-8'))
        for key, val in manifest.items():
            if old.get(key) != val:
                raise CalibrationError(f'{out}: holds a calibration with another {key}; use '
                                       'another --out or the same bags and settings')
    man_path.write_text(json.dumps(manifest, indent=1), encoding='utf-8')

    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence(int(seed))))
    starts = [np.zeros(len(free))]
    starts += [rng.standard_normal(len(free)) for _ in range(max(0, restarts - 1))]
    tasks = []
    problems: Dict[int, Problem] = {}
    combos = _combos(discrete, by_name)
    for ci, combo in enumerate(combos):
        problems[ci] = Problem(sessions, priors, free, dict(fixed, **combo), scales)
        for ri, z0 in enumerate(starts):
            tasks.append(((ci, ri), (problems[ci], z0.tolist())))
    results: Dict[Tuple[int, int], Dict[str, Any]] = {}
    for (ci, ri), _ in tasks:
        p = parts / f'fit-{ci:03d}-{ri:03d}.json'
        if p.exists():
            results[(ci, ri)] = json.loads(p.read_text(encoding='utf-8'))
    todo = [t for t in tasks if t[0] not in results]
    if todo:
        with cluster(scheduler, workers) as client, \
                tqdm(total=len(todo), unit='fit', disable=not progress,
                     desc='hoist-calibrate') as bar:
            def on_done(key: Tuple[int, int], res: Dict[str, Any]) -> None:
                res = dict(res, combo=combos[key[0]], start=key[1])
                tmp = parts / f'fit-{key[0]:03d}-{key[1]:03d}.tmp'
                tmp.write_text(json.dumps(res), encoding='utf-8')
                tmp.replace(parts / f'fit-{key[0]:03d}-{key[1]:03d}.json')
                results[key] = res
                bar.update(1)
            run_tasks(client, todo, on_done, fn=restart_task)
    report = _summarise(results, problems, combos, free, discrete, fixed, how, noise, priors,
                        info, sessions, scales)
    report['design_ea_n'] = design_ea_n
    report['wall_s'] = time.perf_counter() - t_start
    report['fit_wall_s'] = sum(r.get('wall_s', 0.0) for r in results.values())
    _write_outputs(out_p, report, problems, sessions, priors, figures)
    return report


def _class_of(ratio: float) -> str:
    if not math.isfinite(ratio) or ratio >= NOT_INFORMED_RATIO:
        return 'not_informed'
    return 'weak' if ratio >= WEAK_RATIO else 'identified'


def _summarise(results: Mapping[Tuple[int, int], Mapping[str, Any]],
               problems: Mapping[int, Problem], combos: Sequence[Mapping[str, Any]],
               free: Sequence[str], discrete: Sequence[str], fixed: Mapping[str, Any],
               how: Mapping[str, str], noise: Mapping[str, Any], priors: Priors,
               info: Mapping[str, Any], sessions: Sequence[Session],
               scales: Mapping[str, float]) -> Dict[str, Any]:
    by_name = {p.name: p for p in priors.priors}
    best_key = min(results, key=lambda k: results[k]['cost'])
    best = results[best_key]
    ci_best = best_key[0]
    z = np.array(best['z'], dtype=np.float64)

    def cov_of(key: str) -> np.ndarray:
        return np.array(best[key], dtype=np.float64).reshape(len(free), len(free))

    def sd_of(c: np.ndarray) -> np.ndarray:
        return np.sqrt(np.maximum(np.diag(c), 0.0)) if len(free) else np.zeros(0)

    cov_s = cov_of('cov_sandwich')
    cov_j = cov_of('cov_jackknife')
    cov = cov_j if INTERVAL_COV == 'cov_jackknife' else cov_s
    sd = sd_of(cov)
    sd_l = sd_of(cov_of('cov_laplace'))
    sd_s = sd_of(cov_s)
    sd_j = sd_of(cov_j)
    inflation = float(np.median(sd / np.maximum(sd_l, 1e-300)) ** 2) if len(free) else 1.0
    inflation = max(1.0, inflation)
    values = problems[ci_best].values(z)
    q = interval_quantile(int(best.get('clusters', 0)))
    per: Dict[str, Dict[str, Any]] = {}
    for i, n in enumerate(free):
        pr = by_name[n]
        ratio = float(sd[i] / Z_SD)
        cls = _class_of(ratio)
        entry = {'kind': 'fit', 'identifiability': cls, 'posterior_prior_sd_ratio': ratio,
                 'laplace_sd_z': float(sd_l[i]), 'sandwich_sd_z': float(sd_s[i]),
                 'jackknife_sd_z': float(sd_j[i]), 'sd_z': float(sd[i]),
                 'jacobian_column_norm': float(best['jac_col_norm'][i]),
                 'prior_median': prior_median(pr), 'prior_ci95': prior_interval(pr),
                 'z': float(z[i])}
        if cls == 'not_informed':
            values[n] = prior_median(pr)
            entry.update(value=values[n], ci95=prior_interval(pr),
                         how='not informed by the bag (posterior width ~ prior width): left '
                             "at the prior median, interval the prior's")
        else:
            entry.update(value=to_value(pr, z[i]),
                         ci95=[to_value(pr, z[i] - q * sd[i]), to_value(pr, z[i] + q * sd[i])],
                         how=INTERVAL_METHOD)
        # how far the value moved from the prior median, in prior standard deviations of z
        entry['moved_prior_sd'] = float(z[i] / Z_SD) if cls != 'not_informed' else 0.0
        per[n] = entry
    costs = {ci: min(r['cost'] for k, r in results.items() if k[0] == ci) for ci in
             {k[0] for k in results}}
    for n in discrete:
        vals_ok = []
        table = []
        for ci, combo in enumerate(combos):
            if ci not in costs:
                continue
            d = 2.0 * (costs[ci] - costs[ci_best]) / inflation
            table.append({'value': combo[n], 'cost': costs[ci], 'delta_chi2_adjusted': d})
            if d < 3.84:
                vals_ok.append(combo[n])
        values[n] = combos[ci_best][n]
        per[n] = {'kind': 'discrete', 'value': values[n], 'set95': vals_ok, 'profile': table,
                  'identifiability': 'identified' if len(vals_ok) == 1 else (
                      'not_informed' if len(vals_ok) == len(by_name[n].values) else 'weak'),
                  'how': 'one fit per value; values whose cost exceeds the best by less than '
                         'chi2(1, 0.95) = 3.84 (deflated by the variance inflation) form the set',
                  'prior_values': list(by_name[n].values)}
    for n, v in fixed.items():
        if n in per:
            continue
        kind = info[n].kind
        entry = {'kind': kind, 'value': v, 'how': how.get(n, '')}
        if kind == 'noise' and 'estimated' in how.get(n, ''):
            entry['ci95'] = list(noise[info[n].group]['ci95'])
            entry['identifiability'] = 'identified'
        elif kind == 'profile' and 'read' in how.get(n, ''):
            entry['identifiability'] = 'identified'
        else:
            selected = 'not selected' not in how.get(n, '')
            entry['identifiability'] = 'not_informed' if selected else 'not_selected'
            entry['prior_ci95'] = prior_interval(by_name[n])
        per[n] = entry
    corr = None
    if len(free):
        d = np.sqrt(np.maximum(np.diag(cov), 1e-300))
        corr = (cov / np.outer(d, d)).tolist()
    # spread over the starts of the best discrete combination
    same = [np.array(r['z']) for k, r in results.items() if k[0] == ci_best]
    spread = (np.std(np.stack(same), axis=0, ddof=1).tolist()
              if len(same) > 1 and len(free) else None)
    mean_square = 2.0 * float(best['cost']) / max(1, int(best['n_resid']))
    return {'values': {n: values[n] for n in priors.names}, 'parameters': per,
            'residual_mean_square': mean_square, 'fit_warning': fit_warning(mean_square),
            'free': list(free), 'correlation': corr, 'correlation_order': list(free),
            'interval_method': INTERVAL_METHOD, 'variance_inflation': inflation,
            'interval_quantile': q, 'fit_windows': int(best.get('clusters', 0)),
            'restart_spread_sd_z': spread, 'best_fit': {k: best[k] for k in
                                                        ('cost', 'nfev', 'status', 'message',
                                                         'n_resid')},
            'best_combo': combos[ci_best], 'noise': noise, 'residual_scales': dict(scales),
            'window_s': WINDOW_S, 'burn_in_s': BURN_IN_S, 'holdout_every': HOLDOUT_EVERY,
            'fits': len(results),
            'sessions': [{'bag': s.name, 'samples': s.n, 'duration_s': s.n * s.dt_s,
                          'truncated': s.truncated, 'missing_samples': s.missing,
                          'profile': s.profile, 'notes': s.notes} for s in sessions],
            'priors_file': priors.path}


def _heldout(problem: Problem, values: Mapping[str, Any]) -> Tuple[Dict[str, Any], list]:
    """Twin against the recording on the held-out windows: RMSE per channel and of F1 - F2."""
    from hoist_experiments.calibrate import _Y_COLS

    sims = []
    stats: Dict[str, Any] = {'per_channel_rmse': {}, 'diff_rmse_n': None}
    err_all: List[np.ndarray] = []
    diff_err: List[np.ndarray] = []
    for j, s in enumerate(problem.sessions):
        out = problem.simulate(values, j)
        sims.append(out)
        for rows in problem._prep[j]['hold_rows']:
            e = out[rows] - s.y[rows][:, _Y_COLS]
            err_all.append(e)
            diff_err.append(e[:, 0] - e[:, 1])
    if err_all:
        e = np.concatenate(err_all)
        stats['per_channel_rmse'] = {c[0]: float(np.sqrt(np.mean(e[:, i] ** 2)))
                                     for i, c in enumerate(OUT_CHANNELS)}
        d = np.concatenate(diff_err)
        stats['diff_rmse_n'] = float(np.sqrt(np.mean(d * d)))
        stats['samples'] = int(d.size)
    sig = problem.scales['tension']
    stats['noise_floor_diff_n'] = float(math.sqrt(2.0) * sig)
    if stats['diff_rmse_n'] is not None:
        stats['ratio_to_noise_floor'] = stats['diff_rmse_n'] / stats['noise_floor_diff_n']
    return stats, sims


def _twin_priors(report: Mapping[str, Any], priors: Priors) -> Dict[str, Any]:
    """Return a priors file on the twin: fitted parameters within their 95 % intervals."""
    import copy

    raw = yaml.safe_load(Path(priors.path).read_text(encoding='utf-8'))
    params: Dict[str, Any] = {}
    for n, spec in raw['parameters'].items():
        e = report['parameters'][n]
        spec = copy.deepcopy(spec)
        if e['kind'] == 'profile':
            continue                       # the twin's profile is the recorded one
        if e['kind'] == 'design' and report.get('design_ea_n') is not None:
            continue                       # the deployed design is given (twin.yaml)
        if e['kind'] in ('fit', 'noise') and e['identifiability'] != 'not_informed' \
                and e.get('ci95'):
            lo, hi = sorted(float(x) for x in e['ci95'])
            if not hi > lo:
                hi = lo * (1.0 + 1e-6) + 1e-12
            if spec['dist'] == 'log_uniform' and lo <= 0.0:
                spec['dist'] = 'uniform'
            spec['low'], spec['high'] = lo, hi
            spec['source'] = 'hoist-calibrate: the 95 % interval of the fit'
        elif e['kind'] == 'discrete' and e.get('set95'):
            spec['values'] = list(e['set95'])
            spec['source'] = 'hoist-calibrate: the values the data do not reject'
        params[n] = spec
    return {'base_scenario': 'twin.yaml', 'parameters': params}


def _write_outputs(out: Path, report: Dict[str, Any], problems: Mapping[int, Problem],
                   sessions: Sequence[Session], priors: Priors, figures: bool) -> None:
    from hoist_msgs_py.scenario import load_scenario

    ci_best = next(ci for ci, p in problems.items()
                   if all(p.fixed.get(k) == v for k, v in report['best_combo'].items()))
    prob = problems[ci_best]
    values = report['values']
    scen = prob.scenario(values, sessions[0])
    if report.get('design_ea_n') is not None:
        scen = scen.replace({'ropes.nominal_ea_n': float(report['design_ea_n'])})
    data = scen.to_dict()
    data['name'] = 'twin'
    twin_path = out / 'twin.yaml'
    header = ('# Digital twin written by hoist-calibrate from '
              + ', '.join(s.name for s in sessions) + '\n# values and intervals: '
              'calibration.json; method: docs/calibration.md\n')
    twin_path.write_text(header + yaml.safe_dump(data, sort_keys=False), encoding='utf-8')
    load_scenario(twin_path)                      # what rig_sim and hoist-experiment load
    tp = out / 'twin_priors.yaml'
    tp.write_text('# Priors on the twin (hoist-calibrate): base twin.yaml\n'
                  + yaml.safe_dump(_twin_priors(report, priors), sort_keys=False),
                  encoding='utf-8')
    held, sims = _heldout(prob, values)
    report['heldout'] = held
    report['twin_yaml'] = str(twin_path)
    report['twin_priors_yaml'] = str(tp)
    figs: List[str] = []
    if figures:
        figs = _figures(out, prob, sims, report)
    report['figures'] = figs
    (out / 'calibration.json').write_text(json.dumps(report, indent=1, default=_json),
                                          encoding='utf-8')
    (out / 'report.md').write_text(report_markdown(report), encoding='utf-8')


def _json(v: Any) -> Any:
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    return str(v)


def _figures(out: Path, prob: Problem, sims: Sequence[np.ndarray], report: Mapping[str, Any]
             ) -> List[str]:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    from hoist_experiments.calibrate import _Y_COLS

    fdir = out / 'figures'
    fdir.mkdir(exist_ok=True)
    names: List[str] = []
    s, sim, prep = prob.sessions[0], sims[0], prob._prep[0]
    hold = prep['hold_rows']
    if hold:
        fig, axes = plt.subplots(5, 2, figsize=(12, 12), sharex=True)
        t = np.arange(s.n) * s.dt_s
        for i, (name, col, _) in enumerate(OUT_CHANNELS):
            ax = axes[i // 2, i % 2] if i < 4 else axes[(i - 4) // 2 + 2, (i - 4) % 2]
            for rows in hold:
                ax.plot(t[rows], s.y[rows, _Y_COLS[i]], color='0.6', lw=0.6)
                ax.plot(t[rows], sim[rows, i], color='C1', lw=0.9)
            ax.set_title(name, fontsize=9)
        axes[0, 0].legend(['recorded', 'twin'], fontsize=8)
        axes[-1, 0].set_xlabel('t / s')
        axes[-1, 1].set_xlabel('t / s')
        fig.suptitle('held-out windows: recorded (grey) and twin (orange), re-anchored at each '
                     'window start')
        fig.tight_layout()
        fig.savefig(fdir / 'heldout.png', dpi=80)
        plt.close(fig)
        names.append('figures/heldout.png')
        fig, ax = plt.subplots(2, 1, figsize=(10, 6))
        for rows in hold:
            d = (sim[rows, 0] - sim[rows, 1]) - (s.y[rows, _Y_COLS[0]] - s.y[rows, _Y_COLS[1]])
            ax[0].plot(t[rows], d, color='C0', lw=0.6)
        ax[0].set_ylabel('twin - recorded, F1 - F2 / N')
        allr = np.concatenate([(sim[r] - s.y[r][:, _Y_COLS]) / prep['sigma'] for r in hold])
        ax[1].boxplot([allr[:, i] for i in range(allr.shape[1])], showfliers=False)
        ax[1].set_xticks(range(1, len(OUT_CHANNELS) + 1),
                         [c[0].replace('chamber_pressure', 'p').replace('cylinder_', '')
                          for c in OUT_CHANNELS], fontsize=7, rotation=20)
        ax[1].set_ylabel('residual / noise sigma')
        fig.tight_layout()
        fig.savefig(fdir / 'residuals.png', dpi=80)
        plt.close(fig)
        names.append('figures/residuals.png')
    fit = [(n, e) for n, e in report['parameters'].items() if e['kind'] == 'fit']
    if fit:
        fig, ax = plt.subplots(figsize=(8, 0.4 * len(fit) + 1.5))
        for j, (n, e) in enumerate(fit):
            ax.plot([-Z95, Z95], [j, j], color='0.8', lw=6)
            if e['identifiability'] != 'not_informed' and 'z' in e:
                zc, sdz = e['z'], e['sd_z']
                qt = report.get('interval_quantile', Z95)
                ax.plot([(zc - qt * sdz) / Z_SD, (zc + qt * sdz) / Z_SD], [j, j],
                        color='C3', lw=2)
                ax.plot([zc / Z_SD], [j], 'o', color='C3')
        ax.set_yticks(range(len(fit)), [f'{n} ({e["identifiability"]})' for n, e in fit],
                      fontsize=8)
        ax.set_xlabel('z / prior sd (grey: the prior, 95 %; red: the fit, 95 %)')
        fig.tight_layout()
        fig.savefig(fdir / 'parameters.png', dpi=80)
        plt.close(fig)
        names.append('figures/parameters.png')
    return names


def _fmt(v: Any) -> str:
    if isinstance(v, bool) or v is None:
        return str(v)
    if isinstance(v, (int, float)):
        return f'{v:.4g}'
    if isinstance(v, (list, tuple)):
        return '[' + ', '.join(_fmt(x) for x in v) + ']'
    return str(v)


def report_markdown(report: Mapping[str, Any]) -> str:
    """Return report.md: parameters, held-out prediction, figures."""
    lines = ['# hoist-calibrate report', '',
             f'Bags: {", ".join(s["bag"] for s in report["sessions"])}; windows of '
             f'{report["window_s"]} s re-anchored on the recording, {report["burn_in_s"]} s '
             f'burn-in, every {report["holdout_every"]}th window held out. Intervals: '
             f'{report["interval_method"]} (variance inflation over the Laplace '
             f'{report["variance_inflation"]:.2f}).',
             '']
    for s in report['sessions']:
        for note in s['notes']:
            lines.append(f'- partial: {s["bag"]}: {note}')
    if report.get('fit_warning'):
        lines.append(f'- **failed fit**: {report["fit_warning"]}')
    lines += ['', '| parameter | kind | identifiability | value | 95 % interval | prior 95 % | '
              'moved (prior sd) |', '|---|---|---|---|---|---|---|']
    for n, e in report['parameters'].items():
        lines.append(f'| {n} | {e["kind"]} | {e.get("identifiability", "")} | '
                     f'{_fmt(e.get("value"))} | {_fmt(e.get("ci95", e.get("set95")))} | '
                     f'{_fmt(e.get("prior_ci95"))} | {_fmt(e.get("moved_prior_sd", ""))} |')
    h = report.get('heldout', {})
    lines += ['', '## Held-out windows', '']
    if h.get('diff_rmse_n') is not None:
        lines.append(f'RMSE of F_z1 - F_z2, twin against the recording: {h["diff_rmse_n"]:.3g} N '
                     f'over {h["samples"]} samples; the noise floor sqrt(2) sigma_F = '
                     f'{h["noise_floor_diff_n"]:.3g} N (ratio {h["ratio_to_noise_floor"]:.3f}).')
        lines += ['', '| channel | RMSE |', '|---|---|']
        for c, v in h['per_channel_rmse'].items():
            lines.append(f'| {c} | {v:.4g} |')
    else:
        lines.append('No held-out window (the session is too short).')
    lines.append('')
    for f in report.get('figures', []):
        lines.append(f'![{f}]({f})')
    return '\n'.join(lines) + '\n'


def build_parser() -> argparse.ArgumentParser:
    """Return the argument parser of ``hoist-calibrate``."""
    from hoist_experiments.sweep import add_common_arguments

    parser = argparse.ArgumentParser(
        prog='hoist-calibrate',
        description='Fit the rig model to recorded bags (a digital twin); write twin.yaml, '
                    'twin_priors.yaml, calibration.json and report.md.')
    parser.add_argument('bags', nargs='*', metavar='BAG', help='recorded bag(s) of one rig')
    parser.add_argument('--table3', default=None, metavar='FILE',
                        help='instead of bags: fit the model family to a published Table 3 '
                             '(YAML rows {peak_n, rmse_n}; docs/fidelity.md, section 6)')
    parser.add_argument('--out', required=True, help='output directory')
    parser.add_argument('--params', default=None,
                        help='comma list of prior parameters to calibrate (default: all the '
                             'bag can inform)')
    add_common_arguments(parser, seed_help='seed of the drawn starts of the restarts '
                         '(default 0)')
    parser.add_argument('--restarts', type=int_in('--restarts', 1), default=2,
                        help='starts per discrete value (the prior median, then drawn ones)')
    parser.add_argument('--design-ea', type=float, default=None, metavar='N',
                        help="rope EA of the deployed controllers' design model, N (default: "
                             "the base scenario's; a bag does not tell it)")
    parser.add_argument('--no-figures', action='store_true', help='skip the figures')
    return parser


def _run(args: Any, work: Callable[[], Any]) -> Tuple[Any, int]:
    """Run ``work()``; return ``(its result, 0)``, or ``(None, exit code)`` once said why."""
    from hoist_experiments.graph_processes import interrupted_exit_code
    from hoist_experiments.sweep import SweepError

    try:
        return work(), 0
    except CalibrationError as exc:
        print(f'hoist-calibrate: {exc}', file=sys.stderr)
        return None, EXIT_USAGE
    except SweepError as exc:
        print(f'hoist-calibrate: {exc}', file=sys.stderr)
        return None, EXIT_CLUSTER
    except KeyboardInterrupt as exc:
        print(f'hoist-calibrate: interrupted; the finished fits are kept in {args.out}/parts; '
              'run the same command again to continue', file=sys.stderr)
        return None, interrupted_exit_code(exc)     # 130 for Ctrl-C, 143 for SIGTERM


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of ``hoist-calibrate``."""
    parser = build_parser()
    args, priors = parse_with_priors(parser, argv)
    if args.table3 is not None:
        if args.bags:
            parser.error('--table3 fits a table, not bags: give one or the other')
        return _table3_main(args, priors)
    if not args.bags:
        parser.error('the following arguments are required: BAG (or --table3 FILE)')

    def work() -> Dict[str, Any]:
        params = _parse_params(args.params, priors)
        if args.design_ea is not None and not (math.isfinite(args.design_ea)
                                               and args.design_ea > 0.0):
            raise CalibrationError(f'--design-ea must be a positive number of N '
                                   f'(got {args.design_ea!r})')
        return calibrate(args.bags, args.out, priors, params, args.seed, args.scheduler,
                         args.workers, args.restarts, figures=not args.no_figures,
                         design_ea_n=args.design_ea)
    report, code = _run(args, work)
    if report is None:
        return code
    for s in report['sessions']:
        for note in s['notes']:
            print(f'hoist-calibrate: partial: {s["bag"]}: {note}', file=sys.stderr)
    if report.get('fit_warning'):
        print(f'hoist-calibrate: warning: {report["fit_warning"]}', file=sys.stderr)
    print(report_markdown(report))
    print(f'written to {args.out} ({report["wall_s"]:.1f} s)')
    return 0


def _table3_main(args: Any, priors: Priors) -> int:
    from hoist_experiments.calibrate_table3 import run_table3, table3_markdown

    report, code = _run(args, lambda: run_table3(args.table3, args.out, priors, 0,
                                                 args.scheduler, args.workers))
    if report is None:
        return code
    print(table3_markdown(report))
    return 0


if __name__ == '__main__':
    sys.exit(main())
