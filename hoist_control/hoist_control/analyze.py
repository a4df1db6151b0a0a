"""``hoist-analyze BAG [BAG ...] --out DIR``: Table 3 and the figures from recorded bags alone.

Each bag is read with :func:`hoist_msgs_py.bag_reader.read_run` (contract topics only, so a
bag of ``ros2 bag record`` on a real ROS install analyses the same way; a bag cut short is
analysed up to the cut with a warning), then :func:`hoist_control.results.write_results` writes
the same ``metrics.json``, ``table3.md`` and ``figures/`` as ``hoist-experiment``, with mode
``'bag'``. ``DIR/bags.json`` adds what was found in each bag (namespace, counts, truncation,
missing samples).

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
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple

from hoist_msgs_py.bag_reader import BagError, BagTruncatedWarning, read_run
from hoist_msgs_py.contract import SCENARIO_METADATA_KEY, SCENARIO_NAME_METADATA_KEY
from hoist_msgs_py.run_record import RunRecord

#: The bag custom_data keys of the contract (written by the graph runner).
SCENARIO_KEY = SCENARIO_METADATA_KEY
SCENARIO_NAME_KEY = SCENARIO_NAME_METADATA_KEY
WALL_KEY = 'hoist.wall_s'
EXIT_BAD_INPUT = 2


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


def analyze(bags: Sequence[str], out: Path, names: Optional[Sequence[str]] = None,
            namespace: Optional[str] = None, figures: bool = True) -> Dict[str, Any]:
    """Analyse ``bags`` into ``out``; return ``{'metrics': ..., 'notes': ..., 'timing': ...}``."""
    from hoist_control.results import write_results

    t0 = time.perf_counter()
    records, notes = load_runs(bags, names, namespace)
    t_read = time.perf_counter() - t0
    out.mkdir(parents=True, exist_ok=True)
    metrics = write_results(out, 'bag', scenario_of(records), records, wall_of(records),
                            figures=figures)
    (out / 'bags.json').write_text(json.dumps(bag_summary(records), indent=2) + '\n',
                                   encoding='utf-8')
    return {'metrics': metrics, 'notes': notes,
            'timing': {'read_s': t_read, 'total_s': time.perf_counter() - t0}}


def main(argv: Optional[List[str]] = None) -> int:
    """Run ``hoist-analyze``; return the exit code (0 done, 2 bad bag or flag)."""
    args = build_parser().parse_args(argv)
    out = Path(args.out)
    try:
        result = analyze(args.bags, out, args.names, args.namespace, not args.no_figures)
    except (BagError, ValueError) as err:
        print(f'hoist-analyze: {err}', file=sys.stderr)
        return EXIT_BAD_INPUT
    for note in result['notes']:
        print(f'hoist-analyze: warning: {note}', file=sys.stderr)
    print((out / 'table3.md').read_text(encoding='utf-8'))
    timing = result['timing']
    print(f'read {len(args.bags)} bag(s) in {timing["read_s"]:.2f} s, wrote {out} in '
          f'{timing["total_s"]:.2f} s')
    return 0


if __name__ == '__main__':
    sys.exit(main())
