"""The batch path: many rigs, every controller, in the one compiled closed loop, metrics only.

:func:`run_rig_metrics` runs the controllers on one rig, one call of
:func:`hoist_experiments.closed_loop.closed_loop_rig` per controller that records only the tension
difference (no Python per step, no per-sample records), and :func:`run_batch` runs a list of
rigs one after the other: that is what one dask task of ``hoist-sweep`` and ``hoist-tune``
does. It is the very compiled loop :func:`hoist_experiments.offline.run_offline` runs, so the peak
and RMSE it gives are bit-identical to ``compute_metrics(run_offline(...))``
(``test_sweep.py``).
"""

from __future__ import annotations

import math
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from hoist_experiments.closed_loop import closed_loop_rig, record_arrays
from hoist_control.controllers import make_controller, mode_of
from hoist_control.gains import Gains
from hoist_observers.cdo import Cdo, CdoParams
from hoist_observers.design_model import DesignModel
from hoist_observers.tdo import Tdo, TdoParams
from hoist_plant.rig import RigModel
from hoist_plant.safety import SafetyLimits

__all__ = ['RigResult', 'run_rig_metrics', 'run_batch', 'DIVERGED_PEAK_N']

#: A run whose peak |F_z1 - F_z2| exceeds this is flagged diverged (unstable or saturating;
#: bench/sensitivity.py's mark, 40 % of the load cell's range); so is a non-finite one.
DIVERGED_PEAK_N = 2000.0


class RigResult(dict):
    """Metrics of one rig and controller: ``peak_n``, ``rmse_n``, ``diverged``, ``sim_s``."""


def _metrics_of(diff: np.ndarray, n_done: int, n: int, dt_s: float) -> Dict[str, Any]:
    if n_done < n:
        return {'peak_n': math.inf, 'rmse_n': math.inf, 'diverged': True,
                'sim_s': n_done * dt_s}
    peak = float(np.max(np.abs(diff)))                  # as compute_metrics (Table 3, peak)
    rmse = float(np.sqrt(np.mean(diff * diff)))          # (46), R_in = 0
    return {'peak_n': peak, 'rmse_n': rmse, 'diverged': bool(peak > DIVERGED_PEAK_N),
            'sim_s': n * dt_s}


def run_rig_metrics(scenario: Any, controllers: Sequence[str], seed: int,
                    gains: Optional[Mapping[str, Gains]] = None,
                    tdo_params: Optional[Mapping[str, TdoParams]] = None,
                    cdo_params: Optional[Mapping[str, CdoParams]] = None
                    ) -> Dict[str, Dict[str, Any]]:
    """Run ``controllers`` on one rig; return ``{controller: {peak_n, rmse_n, diverged, sim_s}}``.

    Parameters
    ----------
    scenario : hoist_msgs_py.scenario.Scenario
        The rig.
    controllers : sequence of str
        Controller names (``hoist_control.controllers.CONTROLLERS``).
    seed : int
        Seed of the rig's randomness (noise, gusts, rope forcing).
    gains, tdo_params, cdo_params : mapping, optional
        Per controller name: its gain set and observer parameters (the fixed ones if absent).
    """
    gains = gains or {}
    tdo_params = tdo_params or {}
    cdo_params = cdo_params or {}
    rig = RigModel(scenario, seed=seed)
    y0 = np.array(rig.reset(), dtype=np.float64)
    n = int(rig.n_steps)
    dt_s = float(rig.dt_s)
    design = DesignModel.from_scenario_dict(scenario.design)
    u_max = float(SafetyLimits().voltage_max_v)
    observers: Dict[Tuple[Any, Any], Tuple[Tdo, Cdo]] = {}
    out: Dict[str, Dict[str, Any]] = {}
    for name in controllers:
        key = (tdo_params.get(name, TdoParams()), cdo_params.get(name, CdoParams()))
        if key not in observers:
            observers[key] = (Tdo(design, key[0], dt_s), Cdo(design, key[1], dt_s))
        tdo, cdo = observers[key]
        ctrl = make_controller(name, design, gains.get(name), dt_s)
        ys, truths, dls, dhs, us, u_apps, diffs = record_arrays(0, y0.shape[0],
                                                                rig.truth_buffer.shape[0], n)
        # every run starts from the rig and observers as built (copies: the loop advances them)
        n_done = closed_loop_rig(0, n, y0.copy(), rig.state.copy(), rig.params, rig.noise,
                                 rig.truth_buffer.copy(), tdo.state.copy(), tdo.kernel_params,
                                 cdo.state.copy(), cdo.kernel_params, mode_of(name),
                                 ctrl.state.copy(), ctrl.kernel_params, np.zeros(2),
                                 np.zeros(2), u_max, True, ys, truths, dls, dhs, us, u_apps,
                                 diffs)
        out[name] = _metrics_of(diffs, int(n_done), n, dt_s)
    return {nm: out[nm] for nm in controllers}


def run_batch(jobs: Sequence[Mapping[str, Any]]) -> List[Dict[str, Any]]:
    """Run a batch of rigs (one dask task); return one row per rig and controller.

    Each job holds ``rig`` (index), ``seed``, ``scenario`` (a Scenario), ``controllers`` and
    optionally ``gains`` / ``tdo_params`` / ``cdo_params`` mappings and ``extra`` (columns
    copied into every row of the rig, e.g. its sampled parameters).
    """
    rows: List[Dict[str, Any]] = []
    for job in jobs:
        res = run_rig_metrics(job['scenario'], job['controllers'], int(job['seed']),
                              job.get('gains'), job.get('tdo_params'), job.get('cdo_params'))
        for name, m in res.items():
            row = {'rig': int(job['rig']), 'controller': name}
            row.update(job.get('extra', {}))
            row.update(m)
            rows.append(row)
    return rows
