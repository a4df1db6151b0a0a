"""Sensitivity of the Table 3 ranking to rig effects the default model leaves out or under-sizes.

Runs all six controllers offline (the project's fixed gains, no retuning) on the default
scenario and on every variant in ``hoist_msgs_py/scenarios/sensitivity/`` (docs/fidelity.md),
one after the other, and prints per scenario: peak and RMSE of F_z1 - F_z2 for each controller,
the rankings by peak and by RMSE, MDOBC / PI ratios, and the uncontrolled row's deviation from
the paper's 417.9 N / 106.5 N (a variant beyond 15 % breaks the calibration: marked ``CAL!``).

    .venv/bin/python bench/sensitivity.py [--variants a,b,...] [--seed N] [--out FILE.md]

``--variants`` takes variant names (file stems) or ``default``; default all.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

from hoist_control.registry import CONTROLLERS
from hoist_experiments.metrics import compute_metrics
from hoist_experiments.offline import run_offline
from hoist_experiments.results import PAPER_TABLE3
from hoist_msgs_py import scenario as scenario_module
from hoist_msgs_py.scenario import ScenarioError, load_scenario

#: The paper's order, worst first (Table 3).
PAPER_ORDER = ('none', 'pi', 'bc', 'tdo_bc', 'cdo_bc', 'mdobc')
SHORT = {'none': 'none', 'pi': 'PI', 'bc': 'BC', 'tdo_bc': 'TDO', 'cdo_bc': 'CDO',
         'mdobc': 'MDOBC'}
#: Uncontrolled calibration tolerance (issue 2, fidelity target 2).
CAL_TOL = 0.15
#: A run whose peak exceeds this is reported as unstable / saturating.
UNSTABLE_N = 2000.0


def variant_dir() -> Path:
    """Return the directory of the sensitivity variant scenarios."""
    return Path(scenario_module.__file__).resolve().parent / 'scenarios' / 'sensitivity'


def list_variants() -> List[str]:
    """Return the variant names (file stems), sorted."""
    return sorted(p.stem for p in variant_dir().glob('*.yaml'))


def run_scenario(name: str, seed: Optional[int]) -> Dict[str, Tuple[float, float]]:
    """Run the six controllers on one scenario; return {controller: (peak_n, rmse_n)}."""
    path = None if name == 'default' else str(variant_dir() / f'{name}.yaml')
    scen = load_scenario(path)
    out = {}
    for ctrl in CONTROLLERS:
        rec = run_offline(scen, ctrl, seed=seed)
        m = compute_metrics(rec)
        out[ctrl] = (m.peak_n, m.rmse_n)
    return out


def ranking(res: Dict[str, Tuple[float, float]], j: int) -> str:
    """Return the controllers ordered worst first by metric ``j`` (0 peak, 1 RMSE)."""
    order = sorted(res, key=lambda c: -res[c][j] if math.isfinite(res[c][j]) else -math.inf)
    return ' > '.join(SHORT[c] for c in order)


def paper_like(res: Dict[str, Tuple[float, float]], j: int) -> bool:
    """True if metric ``j`` is ordered as in the paper (none > PI > ... > MDOBC)."""
    vals = [res[c][j] for c in PAPER_ORDER]
    return all(a > b for a, b in zip(vals, vals[1:]))


def fmt(v: float) -> str:
    """Format a metric; runs beyond :data:`UNSTABLE_N` are flagged."""
    if not math.isfinite(v):
        return 'nan'
    return f'{v:.0f}!' if v > UNSTABLE_N else (f'{v:.1f}' if v < 1000 else f'{v:.0f}')


def table(results: Dict[str, Dict[str, Tuple[float, float]]]) -> str:
    """Return the markdown table of all scenarios."""
    pk0, rm0 = PAPER_TABLE3['none']
    pkp, rmp = PAPER_TABLE3['pi']
    pkm, rmm = PAPER_TABLE3['mdobc']
    head = ('| scenario | ' + ' | '.join(SHORT[c] for c in CONTROLLERS)
            + ' | none vs paper | MDOBC/PI peak | MDOBC/PI RMSE | PI/paper PI | paper order |')
    lines = [
        'Peak / RMSE of F_z1 - F_z2 in N (offline, fixed gains; `!`: beyond '
        f'{UNSTABLE_N:.0f} N, unstable or saturating). Paper: none {pk0:.1f} / {rm0:.1f}, '
        f'PI {pkp:.1f} / {rmp:.1f}, MDOBC {pkm:.1f} / {rmm:.1f}; MDOBC/PI '
        f'{pkm / pkp:.3f} / {rmm / rmp:.3f}.',
        '',
        head,
        '|' + '---|' * (len(CONTROLLERS) + 6),
    ]
    for name, res in results.items():
        p0, r0 = res['none']
        dp, dr = p0 / pk0 - 1.0, r0 / rm0 - 1.0
        cal = f'{dp:+.0%} / {dr:+.0%}' + (' CAL!' if max(abs(dp), abs(dr)) > CAL_TOL else '')
        pp, rp = res['pi']
        pm, rmd = res['mdobc']
        order = ('peak ' + ('yes' if paper_like(res, 0) else 'no')
                 + ', RMSE ' + ('yes' if paper_like(res, 1) else 'no'))
        cells = ' | '.join(f'{fmt(res[c][0])} / {fmt(res[c][1])}' for c in CONTROLLERS)
        lines.append(f'| {name} | {cells} | {cal} | {pm / pp:.2f} | {rmd / rp:.2f} | '
                     f'{pp / pkp:.2f} / {rp / rmp:.2f} | {order} |')
    lines.append('')
    lines.append('Rankings, worst first (peak; RMSE):')
    lines.append('')
    for name, res in results.items():
        lines.append(f'- {name}: {ranking(res, 0)}; {ranking(res, 1)}')
    return '\n'.join(lines) + '\n'


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run the study and print (and optionally write) the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--variants', default=None,
                        help='comma list of variant names or "default" (default: all)')
    parser.add_argument('--seed', type=int, default=None, help='seed (default: scenario)')
    parser.add_argument('--out', default=None, help='also write the table to this .md file')
    args = parser.parse_args(argv)
    known = ['default'] + list_variants()
    names = known if args.variants is None else [v.strip() for v in args.variants.split(',')
                                                 if v.strip()]
    unknown = [n for n in names if n not in known]
    if unknown:
        parser.error(f'unknown variant(s) {", ".join(unknown)}; known: {", ".join(known)}')
    results: Dict[str, Dict[str, Tuple[float, float]]] = {}
    for name in names:
        t0 = time.perf_counter()
        try:
            results[name] = run_scenario(name, args.seed)
        except ScenarioError as exc:
            print(f'{name}: invalid scenario: {exc}', file=sys.stderr)
            return 2
        res = results[name]
        print(f'{name:22s} ' + ' '.join(f'{SHORT[c]} {fmt(res[c][0])}/{fmt(res[c][1])}'
                                        for c in CONTROLLERS)
              + f'  ({time.perf_counter() - t0:.0f} s)', flush=True)
    text = table(results)
    print()
    print(text)
    if args.out:
        Path(args.out).write_text(text, encoding='utf-8')
        print(f'written to {args.out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
