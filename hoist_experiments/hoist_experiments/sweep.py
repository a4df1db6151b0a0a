"""``hoist-sweep``: the six controllers over many rigs drawn from the priors, on dask.

.. code-block:: text

    hoist-sweep [--priors FILE] --rigs N --controllers LIST --seed S --out DIR
                [--scheduler ADDRESS] [--workers N] [--batch B] [--resume]

Rig ``i`` is drawn from ``(S, i)`` only (:mod:`hoist_experiments.priors`), so the results do not
depend on the number of workers or the order in which they finish. Rigs go to the workers in
batches of ``B`` (one dask task runs a batch in the compiled kernels,
:mod:`hoist_experiments.batch`);
each finished batch is written at once as ``DIR/parts/part-<first>-<last>.parquet``, so a sweep
stopped with Ctrl-C keeps every finished batch, and running the same command again (or with
``--resume``, or with more rigs) runs only the missing batches. At the end:

- ``DIR/results.parquet``: one row per rig and controller: the sampled parameters,
  ``peak_n``, ``rmse_n``, ``diverged``, ``sim_s`` (rig, then controller order);
- ``DIR/summary.json``: rigs, controllers, sim_s, wall_s, the claims of the paper with the share
  of rigs where each holds and its 95 % Wilson interval (:mod:`hoist_experiments.stats`), and the
  Spearman correlation of every parameter with each claim's log ratio;
- ``DIR/figures/``: ``mdobc_pi_ratio.png`` and ``claim_sensitivity_<metric>.png``.

The embedded default is a ``dask.distributed.LocalCluster`` of ``--workers`` processes (one
thread each); ``--scheduler tcp://host:8786`` uses a running cluster instead. Exit status 0;
2 for a bad flag or priors file; 1 if the cluster cannot be reached; 130 if interrupted (the
finished batches are kept and summarised).
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import os
import re
import sys
import time
from pathlib import Path
from typing import Any, Dict, Iterator, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from hoist_control.controllers import CONTROLLERS
from hoist_experiments.cli_types import int_in, parse_with_priors
from hoist_experiments.priors import Priors
from hoist_experiments.stats import CLAIMS, METRICS, claim_table, spearman

__all__ = ['sweep_task', 'run_sweep', 'summarise', 'cluster', 'main', 'SweepError',
           'SweepDirError', 'DEFAULT_BATCH']

#: Rigs per dask task.
DEFAULT_BATCH = 4
#: Version of the on-disk layout (manifest, parts).
LAYOUT = 1
EXIT_USAGE = 2
EXIT_CLUSTER = 1
EXIT_INTERRUPTED = 130


class SweepError(RuntimeError):
    """The cluster cannot be used (the message says why)."""


class SweepDirError(SweepError):
    """The output directory holds a sweep with other settings (a usage error)."""


# ---- the task a worker runs -----------------------------------------------------------------

def sweep_task(priors: Priors, seed: int, rigs: Sequence[int], controllers: Sequence[str],
               settings: Optional[Mapping[str, Mapping[str, Any]]] = None
               ) -> List[Dict[str, Any]]:
    """Draw rigs ``rigs`` of ``seed`` and run ``controllers`` on each; return the rows.

    ``settings`` maps a controller name to ``{'gains': Gains, 'tdo': TdoParams, 'cdo':
    CdoParams}`` (any may be absent: the fixed ones).
    """
    from hoist_experiments.batch import run_batch

    settings = settings or {}
    base = priors.base()
    jobs = []
    for i in rigs:
        values, noise_seed = priors.sample(seed, i)
        extra = {k: (float(v) if isinstance(v, bool) else v) for k, v in values.items()}
        extra['noise_seed'] = noise_seed
        jobs.append({
            'rig': int(i), 'seed': noise_seed, 'scenario': priors.scenario(values, base),
            'controllers': list(controllers), 'extra': extra,
            'gains': {c: s['gains'] for c, s in settings.items() if s.get('gains') is not None},
            'tdo_params': {c: s['tdo'] for c, s in settings.items() if s.get('tdo') is not None},
            'cdo_params': {c: s['cdo'] for c, s in settings.items() if s.get('cdo') is not None},
        })
    return run_batch(jobs)


# ---- cluster ----------------------------------------------------------------------------------

@contextlib.contextmanager
def cluster(scheduler: Optional[str] = None, workers: Optional[int] = None) -> Iterator[Any]:
    """Yield a ``dask.distributed.Client``: on ``scheduler`` or on an embedded LocalCluster.

    Raises
    ------
    SweepError
        If the scheduler cannot be reached.
    """
    import logging

    from dask.distributed import Client, LocalCluster

    logging.getLogger('distributed').setLevel(logging.ERROR)
    if scheduler:
        try:
            client = Client(scheduler, timeout='10s')
        except (OSError, TimeoutError) as exc:
            raise SweepError(f'cannot reach the dask scheduler {scheduler!r}: {exc}') from None
        try:
            yield client
        finally:
            client.close()
        return
    n = workers or max(1, os.cpu_count() or 1)
    # On loopback only, no dashboard. A task's error reaches the client as its exception; the
    # workers' own logs are silenced below CRITICAL because their heartbeats race the
    # scheduler's shutdown at the end of every sweep and log a CommClosedError traceback.
    with LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host='127.0.0.1',
                      dashboard_address=None, silence_logs=logging.CRITICAL) as lc, \
            Client(lc) as client:
        yield client


def run_tasks(client: Any, tasks: Sequence[Tuple[Any, tuple]], on_done: Any,
              fn: Any = None) -> None:
    """Submit ``tasks`` (key, args of ``fn``) and call ``on_done(key, result)``.

    ``fn`` is :func:`sweep_task` unless given (``hoist-calibrate`` runs its restarts so). The
    finished ones are handed over as they finish (any order); a KeyboardInterrupt cancels the
    rest and propagates.
    """
    from dask.distributed import as_completed

    fn = sweep_task if fn is None else fn
    futures = {}
    for key, args in tasks:
        fut = client.submit(fn, *args, pure=False)
        futures[fut] = key
    try:
        for fut in as_completed(list(futures)):
            on_done(futures[fut], fut.result())
    except BaseException:
        client.cancel(list(futures))
        raise


# ---- the sweep directory -----------------------------------------------------------------------

def _digest(path: str) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _manifest(priors: Priors, seed: int, controllers: Sequence[str], batch: int
              ) -> Dict[str, Any]:
    return {'layout': LAYOUT, 'priors_file': os.path.abspath(priors.path),
            'priors_sha256': _digest(priors.path), 'seed': int(seed),
            'controllers': list(controllers), 'batch': int(batch)}


def _check_manifest(old: Mapping[str, Any], new: Mapping[str, Any]) -> None:
    for key in ('layout', 'priors_sha256', 'seed', 'controllers', 'batch'):
        if old.get(key) != new.get(key):
            raise SweepDirError(f'the directory holds a sweep with another {key} '
                                f'({old.get(key)!r}, this run {new.get(key)!r}); use '
                                f'another --out or the same settings to resume')


def part_name(first: int, last: int) -> str:
    """File name of the part holding rigs ``first`` .. ``last`` (inclusive)."""
    return f'part-{first:07d}-{last:07d}.parquet'


_PART = re.compile(r'^part-(\d{7})-(\d{7})\.parquet$')


def done_parts(out: Path) -> Dict[Tuple[int, int], Path]:
    """Return the finished parts of a sweep directory: ``{(first, last): path}``."""
    parts = out / 'parts'
    found = {}
    if parts.is_dir():
        for p in parts.iterdir():
            m = _PART.match(p.name)
            if m:
                found[(int(m.group(1)), int(m.group(2)))] = p
    return found


def write_part(out: Path, first: int, last: int, rows: List[Dict[str, Any]]) -> Path:
    """Write one batch's rows atomically (a part is either complete or absent)."""
    import pandas as pd

    parts = out / 'parts'
    parts.mkdir(parents=True, exist_ok=True)
    path = parts / part_name(first, last)
    tmp = path.with_suffix('.tmp')
    pd.DataFrame(rows).to_parquet(tmp, index=False)
    os.replace(tmp, path)
    return path


def read_results(out: Path, rigs: Optional[int] = None, controllers: Sequence[str] = ()
                 ) -> Any:
    """Return the finished rows (rigs below ``rigs``), sorted by rig and controller order."""
    import pandas as pd

    frames = [pd.read_parquet(p) for _, p in sorted(done_parts(out).items())]
    if not frames:
        return pd.DataFrame()
    df = pd.concat(frames, ignore_index=True)
    # parts of runs with other --rigs may overlap; a rig's rows depend on (seed, rig) only
    df = df.drop_duplicates(['rig', 'controller'], keep='first')
    if rigs is not None:
        df = df[df['rig'] < rigs]
    order = {c: j for j, c in enumerate(controllers or CONTROLLERS)}
    df = df.assign(_o=df['controller'].map(order)).sort_values(['rig', '_o'])
    return df.drop(columns='_o').reset_index(drop=True)


# ---- summary and figures -------------------------------------------------------------------

def _pivot(df: Any, metric: str) -> Dict[str, np.ndarray]:
    wide = df.pivot(index='rig', columns='controller', values=metric)
    return {c: wide[c].to_numpy(dtype=np.float64) for c in wide.columns}


def _complete_rigs(df: Any, controllers: Sequence[str]) -> Any:
    counts = df.groupby('rig')['controller'].nunique()
    full = counts[counts == len(controllers)].index
    return df[df['rig'].isin(full)]


def summarise(df: Any, controllers: Sequence[str], param_names: Sequence[str]
              ) -> Dict[str, Any]:
    """Return the claims (share, Wilson interval) and the parameter correlations of ``df``."""
    df = _complete_rigs(df, controllers)
    values = {m: _pivot(df, m) for m in METRICS}
    claims = claim_table(values)
    per_ctrl = {}
    for c in controllers:
        sub = df[df['controller'] == c]
        fin = sub[np.isfinite(sub['rmse_n'])]
        per_ctrl[c] = {'rigs': int(len(sub)), 'diverged': int(sub['diverged'].sum()),
                       'median_peak_n': float(np.median(sub['peak_n'])) if len(sub) else None,
                       'median_rmse_n': float(np.median(sub['rmse_n'])) if len(sub) else None,
                       'mean_rmse_n_finite': float(fin['rmse_n'].mean()) if len(fin) else None}
    params = df.drop_duplicates('rig').set_index('rig').sort_index()
    sens: Dict[str, Dict[str, Dict[str, float]]] = {}
    for metric in METRICS:
        sens[metric] = {}
        for better, worse in CLAIMS:
            if better not in values[metric] or worse not in values[metric]:
                continue
            with np.errstate(divide='ignore', invalid='ignore'):
                lr = np.log(values[metric][better] / values[metric][worse])
            ok = ~np.isnan(lr)
            lr = np.where(np.isposinf(lr), np.finfo(float).max, lr)
            lr = np.where(np.isneginf(lr), -np.finfo(float).max, lr)
            sens[metric][f'{better} < {worse}'] = {
                p: spearman(params[p].to_numpy(dtype=np.float64)[ok], lr[ok])
                for p in param_names if p in params}
    return {'claims': claims, 'controllers_summary': per_ctrl, 'spearman_log_ratio': sens,
            'rigs_complete': int(df['rig'].nunique()) if len(df) else 0}


def write_figures(out: Path, df: Any, summary: Mapping[str, Any]) -> List[str]:
    """Draw the MDOBC/PI ratio distribution and the claim sensitivity bars; return the paths."""
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig_dir = out / 'figures'
    fig_dir.mkdir(parents=True, exist_ok=True)
    written = []
    if {'mdobc', 'pi'} <= set(df['controller']):
        fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
        for ax, metric, paper in zip(axes, METRICS, (0.755, 0.741)):
            v = _pivot(df, metric)
            with np.errstate(divide='ignore', invalid='ignore'):
                r = v['mdobc'] / v['pi']
            r = r[np.isfinite(r) & (r > 0)]
            if r.size:
                bins = np.geomspace(max(r.min(), 1e-3), max(r.max(), 1e-3 * 1.01), 40)
                ax.hist(r, bins=bins, color='tab:blue', alpha=0.8)
                ax.set_xscale('log')
            ax.axvline(1.0, color='k', lw=1)
            ax.axvline(paper, color='tab:red', ls='--', lw=1, label=f'paper {paper}')
            ax.set_xlabel(f'MDOBC / PI, {metric[:-2]}')
            ax.set_ylabel('rigs')
            ax.legend(fontsize=8)
        fig.suptitle(f'MDOBC / PI over {df["rig"].nunique()} rigs (fixed gains; infinite '
                     'ratios left out)')
        fig.tight_layout()
        p = fig_dir / 'mdobc_pi_ratio.png'
        fig.savefig(p, dpi=110)
        plt.close(fig)
        written.append(str(p))
    for metric, per_claim in summary['spearman_log_ratio'].items():
        if not per_claim:
            continue
        names = list(next(iter(per_claim.values())).keys())
        fig, axes = plt.subplots(1, len(per_claim), figsize=(3.0 * len(per_claim), 4.5),
                                 sharey=True, squeeze=False)
        for ax, (claim, corr) in zip(axes[0], per_claim.items()):
            vals = [corr[n] if corr[n] == corr[n] else 0.0 for n in names]
            ax.barh(range(len(names)), vals,
                    color=['tab:red' if v > 0 else 'tab:blue' for v in vals])
            ax.set_yticks(range(len(names)), names, fontsize=7)
            ax.axvline(0.0, color='k', lw=0.8)
            ax.set_xlim(-1, 1)
            ax.set_title(claim, fontsize=9)
            ax.set_xlabel('Spearman(param, log ratio)', fontsize=7)
        fig.suptitle(f'What moves each claim ({metric}): red = the parameter works against it')
        fig.tight_layout()
        p = fig_dir / f'claim_sensitivity_{metric}.png'
        fig.savefig(p, dpi=110)
        plt.close(fig)
        written.append(str(p))
    return written


# ---- the command --------------------------------------------------------------------------

def run_sweep(priors: Priors, rigs: int, controllers: Sequence[str], seed: int, out: str,
              scheduler: Optional[str] = None, workers: Optional[int] = None,
              batch: int = DEFAULT_BATCH, progress: bool = True, figures: bool = True
              ) -> Dict[str, Any]:
    """Run (or continue) a sweep into ``out``; return the summary (also in summary.json).

    Raises
    ------
    SweepError
        If ``out`` holds a sweep with other settings, or the cluster cannot be reached.
    KeyboardInterrupt
        After writing the summary of the finished batches.
    """
    from tqdm import tqdm

    out_p = Path(out)
    out_p.mkdir(parents=True, exist_ok=True)
    man = _manifest(priors, seed, controllers, batch)
    man_path = out_p / 'sweep.json'
    history: List[Dict[str, Any]] = []
    if man_path.exists():
        old = json.loads(man_path.read_text(encoding='utf-8'))
        _check_manifest(old, man)
        history = list(old.get('runs', []))
    done = done_parts(out_p)
    todo = []
    for first in range(0, rigs, batch):
        last = min(rigs, first + batch) - 1
        if (first, last) not in done:
            todo.append((first, last))
    man['runs'] = history
    man_path.write_text(json.dumps(man, indent=1), encoding='utf-8')
    t0 = time.perf_counter()
    sim_this = [0.0]
    interrupted = False
    if todo:
        try:        # an interrupt anywhere here (also while the cluster stops) keeps the parts
            with cluster(scheduler, workers) as client, \
                    tqdm(total=sum(b - a + 1 for a, b in todo), unit='rig',
                         disable=not progress, desc='hoist-sweep') as bar:
                def on_done(key, rows):
                    write_part(out_p, key[0], key[1], rows)
                    sim_this[0] += sum(r['sim_s'] for r in rows)
                    bar.update(key[1] - key[0] + 1)

                tasks = [((a, b), (priors, seed, list(range(a, b + 1)), list(controllers)))
                         for a, b in todo]
                run_tasks(client, tasks, on_done)
        except KeyboardInterrupt:
            interrupted = True
    wall = time.perf_counter() - t0
    history.append({'batches_run': len(todo), 'wall_s': wall, 'sim_s': sim_this[0],
                    'interrupted': interrupted,
                    'workers': workers if not scheduler else None, 'scheduler': scheduler})
    man['runs'] = history
    man_path.write_text(json.dumps(man, indent=1), encoding='utf-8')
    df = read_results(out_p, rigs, controllers)
    summary: Dict[str, Any] = {
        'rigs': int(df['rig'].nunique()) if len(df) else 0, 'rigs_requested': int(rigs),
        'complete': (df['rig'].nunique() if len(df) else 0) == rigs,
        'interrupted': interrupted,
        'controllers': list(controllers), 'seed': int(seed),
        'priors_file': man['priors_file'], 'priors_sha256': man['priors_sha256'],
        'sim_s': float(df['sim_s'].sum()) if len(df) else 0.0,
        'wall_s': float(sum(h['wall_s'] for h in history)),
        'this_run': {'wall_s': wall, 'sim_s': sim_this[0],
                     'realtime_factor': sim_this[0] / wall if wall > 0 else None},
        'diverged_rule': 'non-finite measurement, or peak |F_z1 - F_z2| > 2000 N',
    }
    if len(df):
        summary.update(summarise(df, controllers, priors.names))
        df.to_parquet(out_p / 'results.parquet', index=False)
        if figures:
            summary['figures'] = write_figures(out_p, df, summary)
    (out_p / 'summary.json').write_text(json.dumps(summary, indent=1), encoding='utf-8')
    if interrupted:
        raise KeyboardInterrupt
    return summary


def claims_markdown(summary: Mapping[str, Any]) -> str:
    """Return the claim table (share of rigs and 95 % Wilson interval) as markdown."""
    rows = {}
    for c in summary.get('claims', []):
        rows.setdefault(c['claim'], {})[c['metric']] = c
    lines = [f'Claims over {summary.get("rigs", 0)} rigs (share of rigs where it holds, 95 % '
             'Wilson interval):', '', '| claim | peak | RMSE |', '|---|---|---|']
    for claim, per in rows.items():
        cells = []
        for m in METRICS:
            c = per.get(m)
            cells.append('-' if c is None else
                         f'{c["share"]:.1%} [{c["ci95"][0]:.1%}, {c["ci95"][1]:.1%}] '
                         f'({c["holds"]}/{c["rigs"]})')
        lines.append(f'| {claim} | ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines) + '\n'


def _scheduler(text: str) -> str:
    if not re.match(r'^((tcp|tls|inproc|ucx)://)?[^\s:/]+(:\d+)?$', text.strip()):
        raise argparse.ArgumentTypeError(f'scheduler must be an address such as '
                                         f'tcp://host:8786 (got {text!r})')
    return text.strip()


def add_common_arguments(parser: argparse.ArgumentParser,
                         seed_help: str = 'sweep seed S (default 0)') -> None:
    """Add --priors, --seed, --scheduler and --workers (shared with hoist-tune and -calibrate)."""
    parser.add_argument('--priors', default=None,
                        help='priors YAML (default: the packaged hoist_control/config/'
                             'priors.yaml)')
    parser.add_argument('--seed', type=int_in('seed', 0), default=0, help=seed_help)
    parser.add_argument('--scheduler', type=_scheduler, default=None,
                        help='address of a running dask scheduler (default: an embedded '
                             'LocalCluster)')
    parser.add_argument('--workers', type=int_in('--workers', 1), default=None,
                        help='LocalCluster worker processes (default: the CPU count)')


def build_parser() -> argparse.ArgumentParser:
    """Return the argument parser of ``hoist-sweep``."""
    from hoist_experiments.experiment import parse_controllers

    parser = argparse.ArgumentParser(
        prog='hoist-sweep',
        description='Run the controllers with their fixed gains over rigs drawn from the '
                    'priors, on dask; write results.parquet, summary.json and figures.')
    parser.add_argument('--rigs', type=int_in('--rigs', 1), required=True,
                        help='number of rigs N (rig i is drawn from seed S and i only)')
    parser.add_argument('--controllers', type=parse_controllers, default=list(CONTROLLERS),
                        help=f'all, or a comma list of {", ".join(CONTROLLERS)} (default all)')
    parser.add_argument('--out', required=True, help='output directory')
    add_common_arguments(parser)
    parser.add_argument('--batch', type=int_in('--batch', 1), default=DEFAULT_BATCH,
                        help=f'rigs per dask task (default {DEFAULT_BATCH})')
    parser.add_argument('--resume', action='store_true',
                        help='continue a sweep in DIR (the default when DIR holds one with '
                             'the same settings; the flag only makes it explicit)')
    parser.add_argument('--no-figures', action='store_true', help='skip the figures')
    return parser


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of ``hoist-sweep``."""
    parser = build_parser()
    args, priors = parse_with_priors(parser, argv)
    if args.resume and not (Path(args.out) / 'sweep.json').exists():
        parser.error(f'--resume: {args.out} holds no sweep to resume')
    try:
        summary = run_sweep(priors, args.rigs, args.controllers, args.seed, args.out,
                            args.scheduler, args.workers, args.batch,
                            figures=not args.no_figures)
    except SweepError as exc:
        print(f'hoist-sweep: {exc}', file=sys.stderr)
        return EXIT_USAGE if isinstance(exc, SweepDirError) else EXIT_CLUSTER
    except KeyboardInterrupt:
        print(f'hoist-sweep: interrupted; the finished batches are kept in {args.out}/parts '
              'and summarised; run the same command again to continue', file=sys.stderr)
        return EXIT_INTERRUPTED
    print(claims_markdown(summary))
    tr = summary['this_run']
    if tr['realtime_factor']:
        print(f'this run: {tr["sim_s"]:.0f} s simulated in {tr["wall_s"]:.1f} s wall '
              f'({tr["realtime_factor"]:.0f}x real time, all controllers counted)')
    print(f'results written to {args.out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
