r"""Metrics of a run: peak and RMSE of the tension difference, as in the paper's Table 3.

The paper's (46) with :math:`R_{in} = 0` and :math:`R_{out} = F_{z1} - F_{z2}` (NOTES: its
"displacement sensor" wording is a slip; the table is about the tension difference), over the
whole profile, of the tensions *as the rig measured them* (the RIG_MEASUREMENT channels):

.. math::

    \mathrm{peak} = \max_k |F_{z1}[k] - F_{z2}[k]|, \qquad
    \mathrm{RMSE} = \sqrt{\frac{1}{n} \sum_k (F_{z1}[k] - F_{z2}[k])^2}
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Dict, Optional

import numpy as np

from hoist_msgs_py.contract import RIG_MEASUREMENT
from hoist_bags.run_record import RunRecord


@dataclass(frozen=True)
class RunMetrics:
    """Table 3 figures of one run.

    Parameters
    ----------
    peak_n : float
        Peak absolute tension difference, N.
    rmse_n : float
        Root mean square of the tension difference, N.
    sim_s : float
        Simulated (or recorded) time covered, s: samples times the sample period.
    wall_s : float
        Wall time of the run, s (NaN if unknown).
    steps : int
        Control steps (samples) in the run.
    """

    peak_n: float
    rmse_n: float
    sim_s: float
    wall_s: float
    steps: int

    def as_dict(self) -> Dict[str, float]:
        """Return the figures as plain JSON-able values."""
        return asdict(self)


def tension_difference(record: RunRecord) -> np.ndarray:
    """Return :math:`F_{z1} - F_{z2}` per sample, N, from the measured tensions."""
    f1 = record.channel(RIG_MEASUREMENT, 'tension_1')
    f2 = record.channel(RIG_MEASUREMENT, 'tension_2')
    return f1 - f2


def compute_metrics(record: RunRecord, wall_s: Optional[float] = None) -> RunMetrics:
    """Return the Table 3 figures of ``record``.

    Raises
    ------
    ValueError
        If the record holds no measurement samples or a tension is not finite.
    """
    if not record.has(RIG_MEASUREMENT):
        raise ValueError(f'run {record.controller!r} holds no {RIG_MEASUREMENT.name} samples')
    diff = tension_difference(record)
    if not np.all(np.isfinite(diff)):
        bad = int(np.argmax(~np.isfinite(diff)))
        raise ValueError(f'run {record.controller!r}: tension difference not finite at '
                         f'sample {bad}')
    n = int(diff.shape[0])
    return RunMetrics(peak_n=float(np.max(np.abs(diff))),                  # Table 3, peak
                      rmse_n=float(np.sqrt(np.mean(diff * diff))),          # (46), R_in = 0
                      sim_s=float(n * record.dt_s),
                      wall_s=float('nan') if wall_s is None else float(wall_s),
                      steps=n)
