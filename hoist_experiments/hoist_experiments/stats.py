r"""Shares with Wilson intervals, the paper's claims, rank correlations (docs/robustness.md).

The Wilson score interval of a share :math:`\hat p = k / n` (Wilson 1927; Agresti and Coull
1998):

.. math::

    \frac{\hat p + z^2 / (2n) \pm z \sqrt{\hat p (1 - \hat p) / n + z^2 / (4 n^2)}}
         {1 + z^2 / n}
"""

from __future__ import annotations

import math
from typing import Dict, List, Sequence, Tuple

import numpy as np

__all__ = ['Z95', 'CLAIMS', 'METRICS', 'wilson_interval', 'claim_holds', 'claim_table',
           'spearman', 'mean_interval']

#: Two-sided 95 % normal quantile.
Z95 = 1.959963984540054

#: The paper's claims, (better, worse): "better < worse" on a metric (Table 3).
CLAIMS: Tuple[Tuple[str, str], ...] = (
    ('pi', 'none'), ('bc', 'pi'), ('tdo_bc', 'bc'), ('cdo_bc', 'bc'), ('mdobc', 'cdo_bc'),
    ('mdobc', 'pi'))

#: Metric columns of results.parquet the claims are judged on.
METRICS = ('peak_n', 'rmse_n')


def wilson_interval(k: int, n: int, z: float = Z95) -> Tuple[float, float]:
    """Return the Wilson score interval ``(low, high)`` of ``k`` successes in ``n`` trials.

    Raises
    ------
    ValueError
        If ``n < 1`` or ``k`` is not within ``[0, n]``.
    """
    if n < 1 or not 0 <= k <= n:
        raise ValueError(f'wilson_interval needs n >= 1 and 0 <= k <= n (got k={k}, n={n})')
    p = k / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2.0 * n)) / denom
    half = z * math.sqrt(p * (1.0 - p) / n + z * z / (4.0 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def claim_holds(better: np.ndarray, worse: np.ndarray) -> np.ndarray:
    """Return per rig whether ``better < worse`` (NaN, as a failed run, counts as +inf)."""
    b = np.where(np.isnan(better), np.inf, better)
    w = np.where(np.isnan(worse), np.inf, worse)
    return b < w


def claim_table(values: Dict[str, Dict[str, np.ndarray]], claims: Sequence[Tuple[str, str]]
                = CLAIMS) -> List[Dict[str, object]]:
    """Return one entry per claim and metric: share of rigs where it holds, with interval.

    ``values[metric][controller]`` is the per-rig array (rigs in the same order for all).
    Claims whose controllers were not run are left out.
    """
    out: List[Dict[str, object]] = []
    for metric, per in values.items():
        for better, worse in claims:
            if better not in per or worse not in per:
                continue
            holds = claim_holds(per[better], per[worse])
            n = int(holds.size)
            if n == 0:
                continue
            k = int(holds.sum())
            lo, hi = wilson_interval(k, n)
            out.append({'claim': f'{better} < {worse}', 'metric': metric, 'rigs': n,
                        'holds': k, 'share': k / n, 'ci95': [lo, hi]})
    return out


def _ranks(x: np.ndarray) -> np.ndarray:
    """Average ranks (ties share their mean rank)."""
    order = np.argsort(x, kind='mergesort')
    ranks = np.empty(x.size)
    xs = x[order]
    i = 0
    while i < x.size:
        j = i
        while j + 1 < x.size and xs[j + 1] == xs[i]:
            j += 1
        ranks[order[i:j + 1]] = 0.5 * (i + j)
        i = j + 1
    return ranks


def spearman(x: np.ndarray, y: np.ndarray) -> float:
    """Spearman rank correlation of ``x`` and ``y`` (NaN if either is constant)."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    if x.size < 3:
        return float('nan')
    rx, ry = _ranks(x), _ranks(y)
    sx, sy = rx.std(), ry.std()
    if sx == 0.0 or sy == 0.0:
        return float('nan')
    return float(np.mean((rx - rx.mean()) * (ry - ry.mean())) / (sx * sy))


def mean_interval(x: np.ndarray, z: float = Z95) -> Tuple[float, float, float]:
    """Return ``(mean, low, high)``, a normal 95 % interval of the mean of the finite values."""
    x = np.asarray(x, dtype=np.float64)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return float('nan'), float('nan'), float('nan')
    m = float(x.mean())
    if x.size < 2:
        return m, float('nan'), float('nan')
    h = z * float(x.std(ddof=1)) / math.sqrt(x.size)
    return m, m - h, m + h
