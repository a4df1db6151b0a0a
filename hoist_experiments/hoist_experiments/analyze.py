"""``hoist-analyze BAG [BAG ...] --out DIR``: Table 3, per-cycle results and figures from bags.

Each bag is streamed (:class:`hoist_bags.bag_stream.BagStream`: contract topics only, in
batches, so memory stays bounded whatever the bag's length; a bag cut short is analysed up to
the cut with a warning) into a :class:`hoist_experiments.session.SessionAnalysis`, which
accumulates the whole session's Table 3 figures, the same per hoisting cycle and per phase, and
min/max envelopes for the figures. Then

- ``metrics.json`` and ``table3.md``, as ``hoist-experiment`` writes them, mode ``'bag'``
  (:func:`hoist_experiments.results.write_tables`): the whole-session row per run;
- ``cycles.csv`` and ``cycles.md``: one row per run and cycle (peak, RMSE, per phase);
- ``figures/``: ``run_<name>.png`` drawn from the envelopes, ``run_<name>_worst_cycle.png``
  (the cycle with the largest peak at full resolution, read in a second pass over its time
  range only), ``comparison_difference.png`` and ``cycle_trend.png``;
- ``bags.json``: what was found in each bag (namespace, counts, truncation, missing samples,
  cycles).

A progress bar per bag goes to stderr (``--no-progress`` turns it off).

Each run is named by ``--names``, else by the bag's label (``custom_data`` ``hoist.label``,
which the graph sets to the controller name), else by the bag directory's name. The scenario
comes from ``custom_data`` ``hoist.scenario`` (JSON) when the recorder was given it (else
``{"name": ...}`` from ``scenario``, as the graph runner sets it), and ``wall_s`` from
``hoist.wall_s``; otherwise they are empty and null.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

from hoist_bags.bag_reader import BagError, BagTruncatedWarning, read_run
from hoist_bags.bag_stream import BagStream
from hoist_msgs_py.contract import SCENARIO_METADATA_KEY, SCENARIO_NAME_METADATA_KEY
from hoist_bags.run_record import RunRecord

#: The bag custom_data keys of the contract (written by the graph runner).
SCENARIO_KEY = SCENARIO_METADATA_KEY
SCENARIO_NAME_KEY = SCENARIO_NAME_METADATA_KEY
WALL_KEY = 'hoist.wall_s'
EXIT_BAD_INPUT = 2
#: Longest stretch of the worst cycle drawn at full resolution, s.
ZOOM_MAX_S = 120.0


@dataclass
class StreamedRun:
    """One analysed bag.

    Its name, what the stream found (``meta``, as ``read_run``'s, plus ``cycles``), the
    accumulated :class:`~hoist_experiments.session.SessionAnalysis` and the worst cycle's record.
    """

    controller: str
    meta: Dict[str, Any]
    session: Any
    zoom: Optional[Tuple[RunRecord, list, int]] = None


def build_parser() -> argparse.ArgumentParser:
    """Return the command-line parser of ``hoist-analyze``."""
    parser = argparse.ArgumentParser(
        prog='hoist-analyze', description='Compute metrics.json, table3.md and figures from '
        'recorded bags (the contract topics only).')
    parser.add_argument('bags', nargs='+', metavar='BAG',
                        help='bag directories or .mcap files (complete or cut short)')
    parser.add_argument('--out', required=True, help='output directory')
    parser.add_argument('--names', nargs='+', metavar='NAME',
                        help='one run name per bag (default: the bag label or directory name)')
    parser.add_argument('--namespace', default=None,
                        help='graph namespace to read if a bag holds several')
    parser.add_argument('--no-figures', action='store_true', help='skip the PNG figures')
    parser.add_argument('--no-progress', action='store_true',
                        help='no progress bar on stderr')
    parser.add_argument('--zoom-max-s', type=float, default=ZOOM_MAX_S,
                        help='longest stretch of the worst cycle drawn at full resolution, s '
                        f'(default {ZOOM_MAX_S:g}: a longer cycle is cut around its peak)')
    return parser


def load_runs(bags: Sequence[str], names: Optional[Sequence[str]] = None,
              namespace: Optional[str] = None) -> Tuple[Dict[str, RunRecord], List[str]]:
    """Read every bag; return ``({run name: RunRecord}, warnings)``.

    Raises
    ------
    BagError
        If a path is no bag (the message names it).
    ValueError
        If ``names`` does not give one name per bag.
    """
    if names is not None and len(names) != len(bags):
        raise ValueError(f'--names: {len(names)} names for {len(bags)} bags')
    records: Dict[str, RunRecord] = {}
    notes: List[str] = []
    for i, bag in enumerate(bags):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter('always', BagTruncatedWarning)
            record = read_run(bag, controller=names[i] if names else None,
                              namespace=namespace)
        notes.extend(str(w.message) for w in caught
                     if issubclass(w.category, BagTruncatedWarning))
        name = record.controller
        n = 2
        while name in records:
            name = f'{record.controller}-{n}'
            n += 1
        record.controller = name
        records[name] = record
    return records, notes


def scenario_of(records: Dict[str, RunRecord]) -> Dict[str, Any]:
    """Return the scenario the bags were recorded with (``{}`` if none or if they differ)."""
    found = []
    for record in records.values():
        text = record.meta.get('custom_data', {}).get(SCENARIO_KEY)
        if text:
            try:
                found.append(json.loads(text))
            except json.JSONDecodeError:
                warnings.warn(f'{record.meta.get("bag")}: {SCENARIO_KEY} is not JSON; ignored',
                              RuntimeWarning, stacklevel=2)
    if found and all(s == found[0] for s in found):
        return found[0]
    names = {r.meta.get('custom_data', {}).get(SCENARIO_NAME_KEY) for r in records.values()}
    if not found and len(names) == 1 and None not in names:
        return {'name': names.pop()}
    return {}


def wall_of(records: Dict[str, RunRecord]) -> Dict[str, float]:
    """Return ``{name: wall seconds}`` for the bags that carry ``hoist.wall_s``."""
    out = {}
    for name, record in records.items():
        text = record.meta.get('custom_data', {}).get(WALL_KEY)
        try:
            out[name] = float(text)
        except (TypeError, ValueError):
            continue
    return out


def bag_summary(records: Dict[str, RunRecord]) -> Dict[str, Any]:
    """Return what ``bags.json`` holds per run."""
    keys = ('bag', 'namespace', 'truncated', 'messages', 'end_stamp_ns', 'missing_samples')
    return {name: {k: r.meta.get(k) for k in keys} for name, r in records.items()}


def stream_run(bag: str, name: Optional[str] = None, namespace: Optional[str] = None,
               figures: bool = True, progress: bool = False,
               zoom_max_s: float = ZOOM_MAX_S) -> Tuple[StreamedRun, List[str]]:
    """Stream one bag into a :class:`StreamedRun`; return it and the truncation notes.

    Raises
    ------
    BagError
        If the path is no bag (the message names it).
    """
    from hoist_experiments.session import SessionAnalysis

    stream = BagStream(bag, controller=name, namespace=namespace)
    session = SessionAnalysis(stream.controller, envelopes=figures)
    bar = _progress_bar(stream, progress)
    try:
        for batch in stream.batches(progress=bar.update if bar else None):
            session.update(batch)
    finally:
        if bar is not None:
            bar.close()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter('always')
        meta = stream.finish()
    notes = []
    for w in caught:
        if issubclass(w.category, BagTruncatedWarning):
            notes.append(str(w.message))
        else:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    meta['cycles'] = len(session.splitter.cycles)
    run = StreamedRun(stream.controller, meta, session)
    worst = session.worst_cycle() if figures else None
    if worst is not None:
        run.zoom = _zoom(stream, session, worst, zoom_max_s)
    return run, notes


def _progress_bar(stream: BagStream, enabled: bool):
    if not enabled:
        return None
    from tqdm import tqdm
    return tqdm(total=stream.total_bytes, unit='B', unit_scale=True, unit_divisor=1024,
                desc=stream.controller, file=sys.stderr, leave=False, mininterval=0.5)


def _zoom(stream: BagStream, session, worst, zoom_max_s: float):
    """Read the worst cycle (at most ``zoom_max_s`` around its peak) at full resolution."""
    from hoist_bags.run_record import TopicSeries
    t0, t1 = worst.start_ns, worst.end_ns
    span = int(zoom_max_s * 1e9)
    if t1 - t0 > span:
        mid = worst.whole.t_peak_ns
        t0 = max(t0, mid - span // 2)
        t1 = min(t1, t0 + span)
    parts: Dict[str, List[TopicSeries]] = {}
    for batch in stream.batches(start_ns=t0, stop_ns=t1, tally=False):
        for k, s in batch.items():
            parts.setdefault(k, []).append(s)
    series = {k: TopicSeries(np.concatenate([p.stamps_ns for p in v]),
                             np.concatenate([p.values for p in v])) for k, v in parts.items()}
    record = RunRecord(stream.controller, series, session.dt_s, {})
    a, b = t0 * 1e-9, t1 * 1e-9 + session.dt_s
    spans = [(max(s0, a), min(s1, b), p) for s0, s1, p in session.phase_spans()
             if s1 > a and s0 < b]
    return record, spans, worst.cycle


def analyze(bags: Sequence[str], out: Path, names: Optional[Sequence[str]] = None,
            namespace: Optional[str] = None, figures: bool = True, progress: bool = False,
            zoom_max_s: float = ZOOM_MAX_S) -> Dict[str, Any]:
    """Analyse ``bags`` into ``out``; return ``{'metrics', 'cycles', 'notes', 'timing'}``.

    Raises
    ------
    BagError
        If a path is no bag.
    ValueError
        If ``names`` does not give one name per bag, or a run has no measurement or a
        non-finite tension difference.
    """
    from hoist_experiments.results import write_cycles, write_tables

    if names is not None and len(names) != len(bags):
        raise ValueError(f'--names: {len(names)} names for {len(bags)} bags')
    t0 = time.perf_counter()
    runs: Dict[str, StreamedRun] = {}
    notes: List[str] = []
    for i, bag in enumerate(bags):
        run, found = stream_run(bag, names[i] if names else None, namespace, figures,
                                progress, zoom_max_s)
        notes.extend(found)
        name, n = run.controller, 2
        while name in runs:
            name = f'{run.controller}-{n}'
            n += 1
        run.controller = run.session.name = name
        runs[name] = run
    t_read = time.perf_counter() - t0
    walls = wall_of(runs)
    metrics = {name: r.session.metrics(walls.get(name)) for name, r in runs.items()}
    write_tables(out, 'bag', scenario_of(runs), metrics, {})
    rows_of = {name: r.session.cycle_rows() for name, r in runs.items()}
    write_cycles(out, rows_of)
    if figures:
        from hoist_experiments.figures import write_session_figures
        write_session_figures(
            out / 'figures',
            {name: r.session.envelope_record() for name, r in runs.items()},
            {name: r.session.phase_spans() for name, r in runs.items()}, rows_of,
            {name: r.zoom for name, r in runs.items() if r.zoom is not None})
    summary = bag_summary(runs)
    for name, r in runs.items():
        summary[name]['cycles'] = r.meta['cycles']
    (out / 'bags.json').write_text(json.dumps(summary, indent=2) + '\n', encoding='utf-8')
    return {'metrics': metrics, 'cycles': rows_of, 'notes': notes,
            'timing': {'read_s': t_read, 'total_s': time.perf_counter() - t0}}


def main(argv: Optional[List[str]] = None) -> int:
    """Run ``hoist-analyze``; return the exit code (0 done, 2 bad bag or flag)."""
    args = build_parser().parse_args(argv)
    out = Path(args.out)
    if not args.zoom_max_s > 0:
        print(f'hoist-analyze: --zoom-max-s must be > 0 s, got {args.zoom_max_s}',
              file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        result = analyze(args.bags, out, args.names, args.namespace, not args.no_figures,
                         progress=not args.no_progress, zoom_max_s=args.zoom_max_s)
    except (BagError, ValueError) as err:
        print(f'hoist-analyze: {err}', file=sys.stderr)
        return EXIT_BAD_INPUT
    for note in result['notes']:
        print(f'hoist-analyze: warning: {note}', file=sys.stderr)
    print((out / 'table3.md').read_text(encoding='utf-8'))
    timing = result['timing']
    print(f'streamed {len(args.bags)} bag(s) in {timing["read_s"]:.2f} s, wrote {out} in '
          f'{timing["total_s"]:.2f} s')
    return 0


if __name__ == '__main__':
    sys.exit(main())
