"""Results of an experiment or an analysis: ``metrics.json``, ``table3.md`` and the figures.

``metrics.json`` is exactly::

    {"mode": ..., "scenario": {...},
     "controllers": {NAME: {"peak_n": ..., "rmse_n": ..., "sim_s": ..., "wall_s": ...,
                            "steps": ...}}}

A run that was aborted (a node died, the rig went to its safe state) also gets
``"aborted": REASON`` in its entry; its figures cover the samples before the abort.

``table3.md`` sets the paper's Table 3 (measured on the physical rig) beside ours, with the
ratio ours / paper and each row over the PI row, for both metrics.
"""

from __future__ import annotations

import json
import math
import os
import warnings
from pathlib import Path
from typing import Any, Dict, Mapping, Optional, Union

from hoist_experiments.metrics import RunMetrics, compute_metrics
from hoist_control.registry import CONTROLLERS, LABELS
from hoist_bags.run_record import RunRecord

#: The paper's Table 3 (peak error / N, RMSE / N) on the physical rig.
PAPER_TABLE3: Dict[str, tuple] = {
    'none': (417.9225, 106.5372),
    'pi': (252.2123, 38.1489),
    'bc': (240.6131, 37.5700),
    'tdo_bc': (219.3711, 32.7556),
    'cdo_bc': (208.1213, 30.7174),
    'mdobc': (190.2951, 28.2601),
}


def _json_value(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {str(k): _json_value(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_json_value(x) for x in v]
    if hasattr(v, 'item') and not isinstance(v, (str, bytes)):
        try:
            return _json_value(v.item())
        except (TypeError, ValueError):
            pass
    return v


def _ordered(names) -> list:
    known = [c for c in CONTROLLERS if c in names]
    return known + sorted(n for n in names if n not in CONTROLLERS)


def _fmt(v: Optional[float], digits: int = 1) -> str:
    if v is None or not math.isfinite(v):
        return '-'
    return f'{v:.{digits}f}'


def _ratio(a: Optional[float], b: Optional[float]) -> Optional[float]:
    if a is None or b is None or not (math.isfinite(a) and math.isfinite(b)) or b == 0.0:
        return None
    return a / b


def table3_markdown(metrics: Mapping[str, RunMetrics], mode: str = '',
                    scenario_name: str = '',
                    aborted: Optional[Mapping[str, str]] = None) -> str:
    """Return ``table3.md``: the paper's Table 3 beside ours, with ratios.

    Rows of runs in ``aborted`` (``{name: reason}``) are marked and their reasons listed: their
    figures cover only the samples before the abort.
    """
    aborted = dict(aborted or {})
    title = 'Table 3: peak and RMSE of the tension difference F_z1 - F_z2'
    lines = [f'# {title}', '']
    if mode or scenario_name:
        lines += [f'Mode: {mode or "-"}; scenario: {scenario_name or "-"}.', '']
    lines += ["The paper's figures were measured on the physical rig; ours come from the run "
              'named. "/ paper" is ours over the paper\'s; "/ PI" is each row over its own PI '
              'row.', '',
              '| Controller | Paper peak / N | Ours peak / N | Peak / paper | Paper peak / PI '
              '| Ours peak / PI | Paper RMSE / N | Ours RMSE / N | RMSE / paper '
              '| Paper RMSE / PI | Ours RMSE / PI |',
              '|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|']
    ours_pi = metrics.get('pi')
    paper_pi = PAPER_TABLE3['pi']
    for name in _ordered(metrics):
        m = metrics[name]
        paper = PAPER_TABLE3.get(name)
        pp, pr = (paper if paper else (None, None))
        label = LABELS.get(name, name) + (' (aborted)' if name in aborted else '')
        row = [label,
               _fmt(pp), _fmt(m.peak_n), _fmt(_ratio(m.peak_n, pp), 3),
               _fmt(_ratio(pp, paper_pi[0]), 3),
               _fmt(_ratio(m.peak_n, ours_pi.peak_n if ours_pi else None), 3),
               _fmt(pr), _fmt(m.rmse_n), _fmt(_ratio(m.rmse_n, pr), 3),
               _fmt(_ratio(pr, paper_pi[1]), 3),
               _fmt(_ratio(m.rmse_n, ours_pi.rmse_n if ours_pi else None), 3)]
        lines.append('| ' + ' | '.join(row) + ' |')
    lines.append('')
    ranking = [n for n in CONTROLLERS if n in metrics]
    if len(ranking) > 1:
        for key, label in (('peak_n', 'peak'), ('rmse_n', 'RMSE')):
            order = sorted(ranking, key=lambda n: -getattr(metrics[n], key))
            verdict = "the paper's order" if order == ranking else 'differs from the paper'
            lines.append(f'Ranking by {label}, largest first: '
                         f'{" > ".join(LABELS[n] for n in order)} ({verdict}).')
        lines.append('')
    for name in _ordered(aborted):
        lines.append(f'Aborted: {LABELS.get(name, name)}: {aborted[name]}')
    if aborted:
        lines.append('')
    return '\n'.join(lines)


def aborted_runs(records: Mapping[str, RunRecord]) -> Dict[str, str]:
    """Return ``{name: reason}`` of the runs whose record says they were aborted."""
    return {name: str(rec.meta['aborted']) for name, rec in records.items()
            if rec.meta.get('aborted')}


def write_results(out_dir: Union[str, os.PathLike], mode: str, scenario_dict: Mapping[str, Any],
                  records: Mapping[str, RunRecord], wall_s: Mapping[str, float],
                  figures: bool = True) -> Dict[str, RunMetrics]:
    """Write ``metrics.json``, ``table3.md`` and the figures of ``records`` into ``out_dir``.

    Parameters
    ----------
    out_dir : path
        Output directory (created).
    mode : str
        ``'offline'``, ``'graph'`` or ``'bag'``.
    scenario_dict : mapping
        The scenario as a JSON-able dict (``Scenario.to_dict()``).
    records : mapping
        ``{controller_name: RunRecord}``.
    wall_s : mapping
        ``{controller_name: seconds}`` (missing names get NaN, written as null).
    figures : bool
        Also call ``hoist_experiments.figures.write_figures(out_dir / 'figures', records)``.

    Returns
    -------
    dict
        ``{controller_name: RunMetrics}``.
    """
    out = Path(out_dir)
    metrics = {name: compute_metrics(rec, wall_s.get(name)) for name, rec in records.items()}
    extra = {name: rec.meta['metrics_extra'] for name, rec in records.items()
             if rec.meta.get('metrics_extra')}
    write_tables(out, mode, scenario_dict, metrics, aborted_runs(records), extra)
    if figures:
        try:
            from hoist_experiments.figures import write_figures
        except ImportError as exc:
            warnings.warn(f'figures skipped: hoist_experiments.figures is not available ({exc})',
                          RuntimeWarning, stacklevel=2)
        else:
            write_figures(out / 'figures', dict(records))
    return metrics


def write_tables(out_dir: Union[str, os.PathLike], mode: str, scenario_dict: Mapping[str, Any],
                 metrics: Mapping[str, RunMetrics],
                 aborted: Optional[Mapping[str, str]] = None,
                 extra: Optional[Mapping[str, Mapping[str, Any]]] = None) -> None:
    """Write ``metrics.json`` and ``table3.md`` of ``metrics`` into ``out_dir`` (created).

    The part of :func:`write_results` a streamed analysis shares: it has the metrics, not the
    records. ``extra`` adds entries per controller (a graph run's ``layout``, ``timing`` and
    ``realtime``: the record's ``meta['metrics_extra']``).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    aborted = dict(aborted or {})
    doc = {'mode': mode, 'scenario': _json_value(dict(scenario_dict)),
           'controllers': {name: _json_value(metrics[name].as_dict()) for name in
                           _ordered(metrics)}}
    for name, values in (extra or {}).items():
        if name in doc['controllers']:
            doc['controllers'][name].update(_json_value(dict(values)))
    for name, reason in aborted.items():
        doc['controllers'][name]['aborted'] = reason
    (out / 'metrics.json').write_text(json.dumps(doc, indent=2) + '\n', encoding='utf-8')
    name = str(scenario_dict.get('name', '')) if isinstance(scenario_dict, Mapping) else ''
    (out / 'table3.md').write_text(table3_markdown(metrics, mode, name, aborted),
                                   encoding='utf-8')


#: Columns of ``cycles.csv`` after ``run``, in order (see ``CycleStats.row``).
CYCLE_COLUMNS = ('cycle', 't_start_s', 't_end_s', 'samples', 'peak_n', 'rmse_n', 't_peak_s',
                 'idle_peak_n', 'idle_rmse_n', 'hoist_peak_n', 'hoist_rmse_n', 'stop_peak_n',
                 'stop_rmse_n', 'lower_peak_n', 'lower_rmse_n')


def cycles_csv(rows_of: Mapping[str, Any]) -> str:
    """Return ``cycles.csv``: one line per run and cycle (empty where a phase is absent)."""
    lines = [','.join(('run',) + CYCLE_COLUMNS)]
    for name in _ordered(rows_of):
        for row in rows_of[name]:
            cells = [name]
            for key in CYCLE_COLUMNS:
                v = row[key]
                cells.append('' if isinstance(v, float) and not math.isfinite(v) else repr(v))
            lines.append(','.join(cells))
    return '\n'.join(lines) + '\n'


def cycles_markdown(rows_of: Mapping[str, Any]) -> str:
    """Return ``cycles.md``: per run, a table of the cycles and the drift over them."""
    lines = ['# Per hoisting cycle: peak and RMSE of the tension difference F_z1 - F_z2', '',
             'A cycle starts where the hoist phase starts (the first also holds the idle '
             'before it) and runs to the next one. Peaks and RMSEs in N; per phase: '
             'hoist / stop / lower.', '']
    for name in _ordered(rows_of):
        rows = rows_of[name]
        lines += [f'## {LABELS.get(name, name)}', '',
                  '| Cycle | Start / s | End / s | Peak | RMSE | Peak at / s | Peak hoist / '
                  'stop / lower | RMSE hoist / stop / lower |',
                  '|---:|---:|---:|---:|---:|---:|---|---|']
        for r in rows:
            by = ' / '.join(_fmt(r[f'{p}_peak_n']) for p in ('hoist', 'stop', 'lower'))
            br = ' / '.join(_fmt(r[f'{p}_rmse_n']) for p in ('hoist', 'stop', 'lower'))
            lines.append(f'| {r["cycle"]} | {_fmt(r["t_start_s"], 3)} | '
                         f'{_fmt(r["t_end_s"], 3)} | {_fmt(r["peak_n"])} | '
                         f'{_fmt(r["rmse_n"])} | {_fmt(r["t_peak_s"], 3)} | {by} | {br} |')
        if len(rows) > 1:
            first, last = rows[0], rows[-1]
            worst = max(rows, key=lambda r: r['peak_n'])
            lines += ['', f'Cycles: {len(rows)}; largest peak in cycle {worst["cycle"]} '
                      f'({_fmt(worst["peak_n"])} N); last over first: peak '
                      f'{_fmt(_ratio(last["peak_n"], first["peak_n"]), 3)}, RMSE '
                      f'{_fmt(_ratio(last["rmse_n"], first["rmse_n"]), 3)}.']
        lines.append('')
    return '\n'.join(lines)


def write_cycles(out_dir: Union[str, os.PathLike], rows_of: Mapping[str, Any]) -> None:
    """Write ``cycles.csv`` and ``cycles.md`` into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / 'cycles.csv').write_text(cycles_csv(rows_of), encoding='utf-8')
    (out / 'cycles.md').write_text(cycles_markdown(rows_of), encoding='utf-8')
