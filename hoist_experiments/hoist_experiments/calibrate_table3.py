"""``hoist-calibrate --table3 FILE``: fit the model family to a published Table 3.

The split is written down in docs/fidelity.md, section 6, before any run: fit the rows of
none, PI and BC (peak and RMSE of F_z1 - F_z2, the project's fixed gains, seed 0, the whole
profile) and predict the rows of TDO-BC, CDO-BC and MDOBC. The residual is
``log(model / table) / SIGMA_LOG`` per fitted number, plus the prior penalty in z of
:mod:`hoist_experiments.calibrate`; every continuous prior is fitted (noise and peak speed
too: they change the closed-loop rows), the discrete ones are profiled (one fit per value).
Run within the priors and with every continuous range widened (:func:`widen`).

A table file is YAML, one row per controller name: ``pi: {peak_n: 252.2, rmse_n: 38.1}``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Dict, List, Mapping, Sequence, Tuple

import numpy as np
import yaml

from hoist_experiments.calibrate import (CalibrationError, ForwardJacobian, Z95, Z_SD,
                                         prior_median, to_value)
from hoist_experiments.priors import Priors

__all__ = ['FIT_ROWS', 'PREDICT_ROWS', 'SIGMA_LOG', 'load_table', 'widen', 'Table3Problem',
           'table3_task', 'summarise', 'run_table3', 'table3_markdown', 'LOWER_LIMITS',
           'WIDEN_FACTOR']

#: Forward-difference step in z (the peak is not smooth in the parameters at a finer scale).
JAC_STEP_Z = 0.05
#: How far the priors are widened for the second fit (docs/fidelity.md, section 6).
WIDEN_FACTOR = 2.0

#: Rows fitted and rows predicted (docs/fidelity.md, section 6).
FIT_ROWS = ('none', 'pi', 'bc')
PREDICT_ROWS = ('tdo_bc', 'cdo_bc', 'mdobc')
#: Scale of a fitted number's log ratio: 5 % (the seed-to-seed spread of the rows is about 1 %,
#: docs/rig-model.md section 11; the rest is the model's own error, not known).
SIGMA_LOG = 0.05
#: Physical lower limits of widened ranges (by scenario key; others may go to any value).
LOWER_LIMITS = {'valve.dead_zone_fraction': 0.0, 'ropes.catenary_length_m': 0.2,
                'drums.ripple_fraction': 0.0, 'profile.peak_speed_mps': 0.1,
                'conveyance.mass_kg': 20.0, 'ropes.ea_n': 1.0e5}


def load_table(path: str) -> Dict[str, Tuple[float, float]]:
    """Read a Table 3 file: ``{controller: (peak_n, rmse_n)}``.

    Raises
    ------
    CalibrationError
        If the file is unreadable or lacks a row of :data:`FIT_ROWS` + :data:`PREDICT_ROWS`.
    """
    try:
        with open(path, encoding='utf-8') as fh:
            data = yaml.safe_load(fh)
    except (OSError, yaml.YAMLError) as exc:
        raise CalibrationError(f'--table3 {path}: cannot read it ({exc})') from None
    if not isinstance(data, Mapping):
        raise CalibrationError(f'--table3 {path}: must map controller names to '
                               '{peak_n, rmse_n}')
    out: Dict[str, Tuple[float, float]] = {}
    for row in FIT_ROWS + PREDICT_ROWS:
        spec = data.get(row)
        try:
            out[row] = (float(spec['peak_n']), float(spec['rmse_n']))
        except (TypeError, KeyError, ValueError):
            raise CalibrationError(f'--table3 {path}: row {row!r} must have peak_n and rmse_n '
                                   f'(got {spec!r})') from None
        if not all(v > 0 and math.isfinite(v) for v in out[row]):
            raise CalibrationError(f'--table3 {path}: row {row!r} must be positive numbers')
    return out


def widen(priors: Priors, factor: float) -> Priors:
    """Return the priors with every continuous range widened ``factor`` x about its centre.

    On the log scale for a log-uniform prior; a uniform one is clipped at the physical lower
    limit of the first key it sets (:data:`LOWER_LIMITS`).
    """
    new = []
    for p in priors.priors:
        if p.dist == 'log_uniform':
            c = 0.5 * (math.log(p.low) + math.log(p.high))
            h = 0.5 * (math.log(p.high) - math.log(p.low)) * factor
            new.append(dataclasses.replace(p, low=math.exp(c - h), high=math.exp(c + h)))
        elif p.dist == 'uniform':
            c, h = 0.5 * (p.low + p.high), 0.5 * (p.high - p.low) * factor
            lo = c - h
            if p.targets:
                t = p.targets[0]
                lim = LOWER_LIMITS.get(f'{t.section}.{t.param}')
                if lim is not None:
                    lo = max(lo, (lim - t.offset) / t.scale if t.scale > 0 else lo)
                if t.section == 'drums' and t.param == 'radius_m':
                    lo = max(lo, 0.0)
            new.append(dataclasses.replace(p, low=lo, high=c + h))
        else:
            new.append(p)
    return Priors(priors.path, priors.base_scenario, tuple(new))


class Table3Problem:
    """The residual of the fitted rows for the continuous priors' z (picklable)."""

    def __init__(self, priors: Priors, table: Mapping[str, Tuple[float, float]],
                 fixed: Mapping[str, Any], seed: int = 0) -> None:
        self.priors = priors
        self.by_name = {p.name: p for p in priors.priors}
        self.free = [p.name for p in priors.priors if p.dist != 'choice']
        self.fixed = dict(fixed)
        self.table = dict(table)
        self.seed = int(seed)
        self._base = priors.base()

    def values(self, z: Sequence[float]) -> Dict[str, Any]:
        """Return every parameter's value for the free parameters' ``z``."""
        vals = dict(self.fixed)
        for n, zi in zip(self.free, z):
            vals[n] = to_value(self.by_name[n], float(zi))
        return vals

    def rows(self, values: Mapping[str, Any], controllers: Sequence[str]
             ) -> Dict[str, Dict[str, Any]]:
        """Run ``controllers`` on the rig of ``values`` (batch path, seed ``self.seed``)."""
        from hoist_experiments.batch import run_rig_metrics

        scen = self.priors.scenario(values, self._base)
        return run_rig_metrics(scen, list(controllers), self.seed)

    def residual(self, z: Sequence[float]) -> np.ndarray:
        """Return the log-ratio residuals of the fitted rows, then the prior penalty."""
        res = self.rows(self.values(z), FIT_ROWS)
        r = []
        for row in FIT_ROWS:
            for j, key in enumerate(('peak_n', 'rmse_n')):
                v = res[row][key]
                r.append(math.log(v / self.table[row][j]) / SIGMA_LOG
                         if math.isfinite(v) and v > 0 else 50.0)
        return np.concatenate([np.array(r), np.asarray(z, dtype=np.float64) / Z_SD])


def table3_task(problem: Table3Problem, z0: Sequence[float], max_nfev: int = 30
                ) -> Dict[str, Any]:
    """One fit (a dask task); returns z, cost and the Laplace covariance in z."""
    from scipy.optimize import least_squares

    fj = ForwardJacobian(problem.residual, JAC_STEP_Z)
    fit = least_squares(fj.residual, np.asarray(z0, dtype=np.float64), jac=fj, method='trf',
                        max_nfev=max_nfev, xtol=1e-6, ftol=1e-8)
    j = fit.jac
    h = j.T @ j
    cov = np.linalg.pinv(h)
    return {'z': fit.x.tolist(), 'cost': float(fit.cost), 'nfev': int(fit.nfev),
            'message': str(fit.message), 'cov_laplace': cov.tolist(),
            'fixed': problem.fixed}


def summarise(problem: Table3Problem, best: Mapping[str, Any]) -> Dict[str, Any]:
    """Return the fitted values, the model's six rows and the ranking against the table's."""
    z = np.array(best['z'])
    values = problem.values(z)
    res = problem.rows(values, FIT_ROWS + PREDICT_ROWS)
    cov = np.array(best['cov_laplace'])
    q = Z95
    params: Dict[str, Any] = {}
    for i, n in enumerate(problem.free):
        pr = problem.by_name[n]
        sd = float(math.sqrt(max(cov[i, i], 0.0)))
        params[n] = {'value': values[n], 'z': float(z[i]), 'sd_z': sd,
                     'ci95': [to_value(pr, z[i] - q * sd), to_value(pr, z[i] + q * sd)],
                     'prior': [pr.low, pr.high], 'prior_median': prior_median(pr),
                     'informed': sd < 0.9 * Z_SD}
    for n, v in problem.fixed.items():
        params[n] = {'value': v, 'kind': 'discrete (profiled)'}
    rows: List[Dict[str, Any]] = []
    for row in FIT_ROWS + PREDICT_ROWS:
        m = res[row]
        t = problem.table[row]
        rows.append({'controller': row, 'role': 'fit' if row in FIT_ROWS else 'predicted',
                     'model_peak_n': m['peak_n'], 'model_rmse_n': m['rmse_n'],
                     'table_peak_n': t[0], 'table_rmse_n': t[1]})

    def order(key: str) -> List[str]:
        return [r['controller'] for r in sorted(rows, key=lambda r: -r[key])]

    ranking = {m: {'model': order(f'model_{m}'), 'table': order(f'table_{m}')}
               for m in ('peak_n', 'rmse_n')}
    for m in ranking.values():
        m['same'] = m['model'] == m['table']
    return {'values': values, 'parameters': params, 'rows': rows, 'ranking': ranking,
            'cost': best['cost'], 'sigma_log': SIGMA_LOG,
            'interval_method': 'Laplace (Gauss-Newton) in z, the six fitted numbers with a '
                               f'{SIGMA_LOG:.0%} log scale; a guide, not a calibrated interval'}


def run_table3(table_path: str, out: str, priors: Priors, seed: int = 0, scheduler: Any = None,
               workers: Any = None, progress: bool = True) -> Dict[str, Any]:
    """Fit within the priors and within the widened priors; write DIR/table3.{json,md}."""
    import json
    from pathlib import Path

    from tqdm import tqdm

    from hoist_experiments.sweep import cluster, run_tasks

    table = load_table(table_path)
    out_p = Path(out)
    parts = out_p / 'parts'
    parts.mkdir(parents=True, exist_ok=True)
    variants = {'within': priors, 'widened': widen(priors, WIDEN_FACTOR)}
    tasks = []
    problems: Dict[Tuple[str, int], Table3Problem] = {}
    for vname, pri in variants.items():
        discrete = [p for p in pri.priors if p.dist == 'choice']
        combos: List[Dict[str, Any]] = [{}]
        for p in discrete:
            if all(isinstance(v, bool) for v in p.values):
                combos = [dict(c, **{p.name: v}) for c in combos for v in p.values]
            else:
                combos = [dict(c, **{p.name: v}) for c in combos for v in p.values]
        for ci, combo in enumerate(combos):
            prob = Table3Problem(pri, table, combo, seed)
            problems[(vname, ci)] = prob
            tasks.append(((vname, ci), (prob, [0.0] * len(prob.free))))
    results: Dict[Tuple[str, int], Dict[str, Any]] = {}
    for key, _ in tasks:
        f = parts / f'table3-{key[0]}-{key[1]:03d}.json'
        if f.exists():
            results[key] = json.loads(f.read_text(encoding='utf-8'))
    todo = [t for t in tasks if t[0] not in results]
    if todo:
        with cluster(scheduler, workers) as client, \
                tqdm(total=len(todo), unit='fit', disable=not progress,
                     desc='hoist-calibrate --table3') as bar:
            def on_done(key: Tuple[str, int], res: Dict[str, Any]) -> None:
                f = parts / f'table3-{key[0]}-{key[1]:03d}.json'
                f.with_suffix('.tmp').write_text(json.dumps(res), encoding='utf-8')
                f.with_suffix('.tmp').replace(f)
                results[key] = res
                bar.update(1)
            run_tasks(client, todo, on_done, fn=table3_task)
    report: Dict[str, Any] = {'table': {k: list(v) for k, v in table.items()},
                              'fit_rows': list(FIT_ROWS), 'predict_rows': list(PREDICT_ROWS),
                              'widen_factor': WIDEN_FACTOR, 'seed': seed}
    for vname in variants:
        keys = [k for k in results if k[0] == vname]
        best = min(keys, key=lambda k: results[k]['cost'])
        summ = summarise(problems[best], results[best])
        summ['costs'] = {str(results[k]['fixed']): results[k]['cost'] for k in keys}
        report[vname] = summ
    (out_p / 'table3.json').write_text(json.dumps(report, indent=1, default=str),
                                       encoding='utf-8')
    (out_p / 'table3.md').write_text(table3_markdown(report), encoding='utf-8')
    return report


def table3_markdown(report: Mapping[str, Any]) -> str:
    """Return the rows (model against table) and the fitted values of both variants."""
    lines = ['# hoist-calibrate --table3', '']
    for vname in ('within', 'widened'):
        r = report[vname]
        title = ('within the priors' if vname == 'within' else
                 f'priors widened {report["widen_factor"]:g} x')
        lines += [f'## {title} (cost {r["cost"]:.1f})', '',
                  '| controller | role | model peak / N | table peak / N | model RMSE / N | '
                  'table RMSE / N |', '|---|---|---|---|---|---|']
        for row in r['rows']:
            lines.append(f'| {row["controller"]} | {row["role"]} | {row["model_peak_n"]:.1f} | '
                         f'{row["table_peak_n"]:.1f} | {row["model_rmse_n"]:.1f} | '
                         f'{row["table_rmse_n"]:.1f} |')
        for m, v in r['ranking'].items():
            lines.append(f'\n{m} ranking, model: {" > ".join(v["model"])}; table: '
                         f'{" > ".join(v["table"])} (same: {v["same"]})')
        lines += ['', '| parameter | value | prior |', '|---|---|---|']
        for n, e in r['parameters'].items():
            prior = e.get('prior', '')
            val = e['value']
            lines.append(f'| {n} | {val:.4g} | {prior} |' if isinstance(val, float) else
                         f'| {n} | {val} | {prior} |')
        lines.append('')
    return '\n'.join(lines) + '\n'
