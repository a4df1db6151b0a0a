"""The batch path: many rigs, every controller, in the compiled kernels, metrics only.

:func:`run_rig_metrics` runs the controllers on one rig with one compiled call
(:func:`metrics_loop`: no Python per step, no per-sample records), and
:func:`run_batch` runs a list of rigs one after the other: that is what one dask task of
``hoist-sweep`` and ``hoist-tune`` does. The loop is the step protocol of
:mod:`hoist_experiments.offline` (docs/architecture.md), sample for sample, calling the same
kernels; the peak and RMSE it gives are bit-identical to
``compute_metrics(run_offline(...))`` (``test_batch.py``).

Both compiled loops here are cached on disk (``cache=True``), and so is the one
:func:`hoist_experiments.offline.run_offline` uses for the rig model (:data:`closed_loop_rig`).
numba checks only this file's time stamp before it reuses a cached loop, but the loops have the
rig, observer and controller kernels compiled into them; :func:`_tie_cache_to_sources` adds a
digest of those modules' sources to the cache's stamp, so that a change in any of them
recompiles (numba's documented limitation; see also the caution in ``hoist_plant/rig.py``).
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

import numba as nb
import numpy as np

from hoist_control import controllers as _controllers_module
from hoist_control.controllers import controller_step_kernel, make_controller, mode_of
from hoist_control.gains import Gains
from hoist_observers import cdo as _cdo_module
from hoist_observers import design_model as _design_module
from hoist_observers import tdo as _tdo_module
from hoist_observers.cdo import Cdo, CdoParams, cdo_step_kernel
from hoist_observers.design_model import DesignModel
from hoist_observers.tdo import Tdo, TdoParams, tdo_step_kernel
from hoist_plant import profile as _profile_module
from hoist_plant import rig as _rig_module
from hoist_plant import sensors as _sensors_module
from hoist_msgs_py.contract import RIG_MEASUREMENT
from hoist_plant.rig import RigModel, rig_step_kernel
from hoist_plant.safety import SafetyLimits

__all__ = ['closed_loop_rig', 'metrics_loop', 'RigResult', 'run_rig_metrics', 'run_batch',
           'DIVERGED_PEAK_N']

#: A run whose peak |F_z1 - F_z2| exceeds this is flagged diverged (unstable or saturating;
#: bench/sensitivity.py's mark, 40 % of the load cell's range); so is a non-finite one.
DIVERGED_PEAK_N = 2000.0


@nb.njit(cache=True)
def closed_loop_rig(k0, k1, y, rig_state, rig_params, noise, truth_row,
                    tdo_state, tdo_params, cdo_state, cdo_params, mode, c_state, c_params,
                    dl_prev, dh_prev, ys, us, dls, dhs, truths, u_max, u_apps):
    """:func:`hoist_experiments.offline` closed loop on the rig model (the same body), cached.

    numba caches module-level functions only, so the body of the closure ``offline._loop_for``
    builds for any rig kernel is written here once more for the rig model's kernel; the two
    are tested equal bit for bit (``test_offline``, ``test_batch``).
    """
    dl = np.zeros(2)
    dh = np.zeros(2)
    u = np.zeros(2)
    u_app = np.zeros(2)
    for k in range(k0, k1):
        ys[k, :] = y
        truths[k, :] = truth_row
        tdo_step_kernel(tdo_state, tdo_params, y, dl)            # delta_hat[k]
        cdo_step_kernel(cdo_state, cdo_params, y, dh)            # d_hat[k]
        controller_step_kernel(mode, c_state, c_params, y, dl_prev, dh_prev, u)  # u[k]
        us[k, :] = u
        dls[k, :] = dl
        dhs[k, :] = dh
        dl_prev[:] = dl
        dh_prev[:] = dh
        for i in range(2):                                    # the rig's safety clamp
            u_app[i] = min(max(u[i], -u_max), u_max)
        u_apps[k, :] = u_app
        rig_step_kernel(rig_state, rig_params, noise[(k + 1) % noise.shape[0]], u_app, y,
                        truth_row)                                 # y[k+1], noise row k+1


@nb.njit(cache=True)
def metrics_loop(n, y0, rig_state0, rig_params, noise, truth0, tdo_state0, tdo_params,
                 cdo_state0, cdo_params, modes, c_params, diffs, u_max):
    """Run every controller of ``modes`` for ``n`` samples; write F_z1 - F_z2 to ``diffs``.

    Controller ``modes[j]`` (parameters ``c_params[j]``) starts from the given rig and observer
    states; ``diffs[j, k]`` receives the tension difference of y[k]. The rig applies the
    command clamped to ``+-u_max`` (its safety layer), as offline.

    Returns the number of samples run per controller (``< n`` where a measurement went
    non-finite: the run stops there).
    """
    n_done = np.empty(modes.shape[0], dtype=np.int64)
    for j in range(modes.shape[0]):
        y = y0.copy()
        rig_state = rig_state0.copy()
        truth_row = truth0.copy()
        tdo_state = tdo_state0.copy()
        cdo_state = cdo_state0.copy()
        c_state = np.zeros(_C_N_STATE)
        dl_prev = np.zeros(2)
        dh_prev = np.zeros(2)
        dl = np.zeros(2)
        dh = np.zeros(2)
        u = np.zeros(2)
        u_app = np.zeros(2)
        cp = c_params[j]
        mode = modes[j]
        done = n
        for k in range(n):
            d = y[_Y_T1] - y[_Y_T2]
            diffs[j, k] = d
            if not math.isfinite(d):
                done = k
                break
            tdo_step_kernel(tdo_state, tdo_params, y, dl)
            cdo_step_kernel(cdo_state, cdo_params, y, dh)
            controller_step_kernel(mode, c_state, cp, y, dl_prev, dh_prev, u)
            dl_prev[:] = dl
            dh_prev[:] = dh
            for i in range(2):
                u_app[i] = min(max(u[i], -u_max), u_max)
            rig_step_kernel(rig_state, rig_params, noise[(k + 1) % noise.shape[0]], u_app, y,
                            truth_row)
        n_done[j] = done
    return n_done


_C_N_STATE = _controllers_module.N_STATE
_Y_T1 = RIG_MEASUREMENT.index('tension_1')
_Y_T2 = RIG_MEASUREMENT.index('tension_2')


def _sources_digest() -> str:
    """Return a digest of the sources compiled into the cached loops."""
    h = hashlib.sha256()
    for mod in (_controllers_module, _tdo_module, _cdo_module, _design_module, _rig_module,
                _profile_module, _sensors_module):
        h.update(Path(mod.__file__).read_bytes())
    return h.hexdigest()[:16]


def _tie_cache_to_sources(*dispatchers: Any) -> None:
    """Make numba's cache of ``dispatchers`` stale when a kernel they inline changes.

    numba stamps a cache with the time and size of the function's own file only; this adds the
    digest of :func:`_sources_digest` to that stamp (a private attribute of numba's
    ``FunctionCache``; if it is absent the cache keeps numba's own stamp).
    """
    digest = _sources_digest()
    for disp in dispatchers:
        cache_file = getattr(getattr(disp, '_cache', None), '_cache_file', None)
        stamp = getattr(cache_file, '_source_stamp', None)
        if stamp is not None:
            cache_file._source_stamp = (stamp, digest)


_tie_cache_to_sources(closed_loop_rig, metrics_loop)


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
    out: Dict[str, Dict[str, Any]] = {}
    # one call per observer setting (observer states differ with their parameters)
    groups: Dict[Tuple[Any, Any], List[str]] = {}
    for name in controllers:
        key = (tdo_params.get(name, TdoParams()), cdo_params.get(name, CdoParams()))
        groups.setdefault(key, []).append(name)
    for (tp, cp), names in groups.items():
        tdo = Tdo(design, tp, dt_s)
        cdo = Cdo(design, cp, dt_s)
        modes = np.array([mode_of(nm) for nm in names], dtype=np.int64)
        c_params = np.stack([make_controller(nm, design, gains.get(nm), dt_s).kernel_params
                             for nm in names])
        diffs = np.empty((len(names), n))
        n_done = metrics_loop(n, y0, rig.state, rig.params, rig.noise, rig.truth_buffer,
                              tdo.state, tdo.kernel_params, cdo.state, cdo.kernel_params,
                              modes, c_params, diffs, SafetyLimits().voltage_max_v)
        for j, nm in enumerate(names):
            out[nm] = _metrics_of(diffs[j], int(n_done[j]), n, dt_s)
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
