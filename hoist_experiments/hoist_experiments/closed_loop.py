r"""The one compiled closed loop: rig model, sensors, TDO, CDO, controller, safety clamp.

:func:`closed_loop` is the step protocol of docs/architecture.md, in numba, written once. Per
sample :math:`k` it calls the very kernels the Python classes (and so the ROS nodes) call:

.. math::

    \hat\Delta[k] &= \mathrm{TDO}(y[k])                         && (9)\text{-}(12) \\
    \hat d_h[k]   &= \mathrm{CDO}(y[k])                         && (13)\text{-}(15) \\
    u[k]          &= \kappa(y[k],\ \hat\Delta[k-1],\ \hat d_h[k-1]),
                     \quad \hat\Delta[-1] = \hat d_h[-1] = 0    && (18),\ (7) \\
    \bar u_i[k]   &= \min(\max(u_i[k], -u_{max}), u_{max})      && \text{Table 2: } u_{max} \\
    y[k+1]        &= \mathrm{rig}(\bar u[k],\ \text{noise row } k+1)

with :func:`hoist_observers.tdo.tdo_step_kernel`, :func:`hoist_observers.cdo.cdo_step_kernel`,
:func:`hoist_control.controllers.controller_step_kernel` and the rig's step kernel (the rig's
sensors included). The clamp is the rig node's safety layer
(:class:`hoist_plant.safety.SafetySupervisor`, ``limits.voltage_max_v``) in lock-step.

What a call records is chosen by its record arrays (:func:`record_arrays`): the full record
(every signal per sample) and the tension difference, each not written when its arrays have no
rows. The offline run (:func:`hoist_experiments.offline.run_offline`) records every signal; the
batch (:mod:`hoist_experiments.batch`: sweeps, tuning, calibration) records only the tension
difference of (46),

.. math::

    e[k] = F_{z1}[k] - F_{z2}[k],

and stops a run at the first non-finite :math:`e[k]`. Both call the same compiled function
with arguments of the same types, so one compilation serves both.

:func:`closed_loop` takes the rig's step kernel as its first argument (any plant with the rig
kernel's signature, e.g. :func:`hoist_observers.design_model.design_plant_kernel`); numba
compiles it once per kernel and cannot cache it on disk. :func:`closed_loop_rig` is the same
loop on the rig model, cached on disk (``cache=True``): it inlines :func:`closed_loop`
(``inline='always'``, numba's IR inlining), as a call passing the kernel as an argument would
leave the cache unusable. numba checks only this file's time stamp before it reuses that
cache, but the rig, observer and controller kernels are compiled into it:
:func:`_tie_cache_to_sources` adds a digest of those modules' sources to the cache's stamp, so
that a change in any of them recompiles (see also the caution in ``hoist_plant/rig.py``).
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path
from typing import Any, Callable, Tuple

import numba as nb
import numpy as np

from hoist_control import controllers as _controllers_module
from hoist_control.controllers import controller_step_kernel
from hoist_msgs_py.channels import Y_F1, Y_F2
from hoist_observers import cdo as _cdo_module
from hoist_observers import design_model as _design_module
from hoist_observers import tdo as _tdo_module
from hoist_observers.cdo import cdo_step_kernel
from hoist_observers.tdo import tdo_step_kernel
from hoist_plant import profile as _profile_module
from hoist_plant import rig as _rig_module
from hoist_plant import sensors as _sensors_module
from hoist_plant.rig import rig_step_kernel

__all__ = ['closed_loop', 'closed_loop_rig', 'loop_for', 'record_arrays']


@nb.njit(cache=True, inline='always')
def _check_rows(rows: int, k1: int) -> None:
    if rows < k1:
        raise ValueError('closed_loop: a record array has fewer rows than k1')


@nb.njit(cache=False, inline='always')
def closed_loop(rig_kernel, k0, k1, y, rig_state, rig_params, noise, truth_row,
                tdo_state, tdo_params, cdo_state, cdo_params, mode, c_state, c_params,
                dl_prev, dh_prev, u_max, stop_nonfinite, ys, truths, dls, dhs, us, u_apps,
                diffs):
    r"""Run the closed loop over samples ``k0 .. k1-1``; return the sample it stopped at.

    Every state array is advanced in place, so consecutive calls over ``[k0, k1)``,
    ``[k1, k2)`` run the same samples as one call over ``[k0, k2)``.

    Parameters
    ----------
    rig_kernel : numba dispatcher
        ``rig_kernel(state, params, noise_row, u_v, y_out, truth_out)``: one sample of the
        plant (:func:`hoist_plant.rig.rig_step_kernel` or a plant with its signature).
    k0, k1 : int
        First sample and one past the last.
    y : numpy.ndarray
        ``y[k0]`` in RIG_MEASUREMENT order; receives ``y[k1]``.
    rig_state, rig_params, noise, truth_row : numpy.ndarray
        The plant's state, parameters, noise rows (row ``k + 1`` steps sample k, modulo the
        rows) and truth buffer (the truth at sample k0; receives that at k1).
    tdo_state, tdo_params, cdo_state, cdo_params : numpy.ndarray
        The observers' states and kernel parameters.
    mode : int
        The controller's kernel mode (:func:`hoist_control.controllers.mode_of`).
    c_state, c_params : numpy.ndarray
        The controller's state and kernel parameters.
    dl_prev, dh_prev : numpy.ndarray
        ``(2,)``: :math:`\hat\Delta[k_0-1]`, :math:`\hat d_h[k_0-1]` (zeros for k0 = 0);
        receive those of sample k1 - 1.
    u_max : float
        The safety clamp :math:`u_{max}`, V.
    stop_nonfinite : bool
        Stop at the first sample whose :math:`e[k]` is not finite (after recording it).
    ys, truths, dls, dhs, us, u_apps : numpy.ndarray
        The full record, per sample k (row k): y[k], the truth at k, :math:`\hat\Delta[k]`,
        :math:`\hat d_h[k]`, u[k] and the clamped :math:`\bar u[k]`; written if ``ys`` has
        rows (then each needs at least k1 rows), not written if it has none
        (:func:`record_arrays`).
    diffs : numpy.ndarray
        1-D record of :math:`e[k] = F_{z1}[k] - F_{z2}[k]` (46): written if it has rows (at
        least k1), not written if it has none.

    Returns
    -------
    int
        ``k1``, or the first sample whose :math:`e[k]` is not finite if ``stop_nonfinite``.

    Raises
    ------
    ValueError
        If a record array to be written has fewer rows than ``k1``.
    """
    full = ys.shape[0] > 0
    rec_diff = diffs.shape[0] > 0
    if full:
        for rows in (ys.shape[0], truths.shape[0], dls.shape[0], dhs.shape[0], us.shape[0],
                     u_apps.shape[0]):
            _check_rows(rows, k1)
    if rec_diff:
        _check_rows(diffs.shape[0], k1)
    dl = np.zeros(2)
    dh = np.zeros(2)
    u = np.zeros(2)
    u_app = np.zeros(2)
    for k in range(k0, k1):
        if full:
            ys[k, :] = y
            truths[k, :] = truth_row
        e = y[Y_F1] - y[Y_F2]                                     # e[k], (46)
        if rec_diff:
            diffs[k] = e
        if stop_nonfinite and not math.isfinite(e):
            return k
        tdo_step_kernel(tdo_state, tdo_params, y, dl)             # delta_hat[k], (12)
        cdo_step_kernel(cdo_state, cdo_params, y, dh)             # d_hat[k], (13)-(15)
        controller_step_kernel(mode, c_state, c_params, y, dl_prev, dh_prev, u)  # u[k], (18)
        dl_prev[:] = dl
        dh_prev[:] = dh
        for i in range(2):                                        # the rig's safety clamp
            u_app[i] = min(max(u[i], -u_max), u_max)
        if full:
            dls[k, :] = dl
            dhs[k, :] = dh
            us[k, :] = u
            u_apps[k, :] = u_app
        rig_kernel(rig_state, rig_params, noise[(k + 1) % noise.shape[0]], u_app, y,
                   truth_row)                                     # y[k+1], noise row k+1
    return k1


@nb.njit(cache=True)
def closed_loop_rig(k0, k1, y, rig_state, rig_params, noise, truth_row,
                    tdo_state, tdo_params, cdo_state, cdo_params, mode, c_state, c_params,
                    dl_prev, dh_prev, u_max, stop_nonfinite, ys, truths, dls, dhs, us, u_apps,
                    diffs):
    """:func:`closed_loop` on the rig model (:func:`hoist_plant.rig.rig_step_kernel`), cached.

    Parameters and return value as :func:`closed_loop`, without ``rig_kernel``.
    """
    return closed_loop(rig_step_kernel, k0, k1, y, rig_state, rig_params, noise, truth_row,
                       tdo_state, tdo_params, cdo_state, cdo_params, mode, c_state, c_params,
                       dl_prev, dh_prev, u_max, stop_nonfinite, ys, truths, dls, dhs, us,
                       u_apps, diffs)


def loop_for(rig_kernel: Callable) -> Callable:
    """Return the loop for ``rig_kernel``: :func:`closed_loop_rig` for the rig model's kernel.

    Parameters
    ----------
    rig_kernel : numba dispatcher
        The plant's step kernel.

    Returns
    -------
    callable
        Called with the arguments of :func:`closed_loop` after ``rig_kernel``.
    """
    if rig_kernel is rig_step_kernel:
        return closed_loop_rig

    def loop(*args: Any) -> int:
        return closed_loop(rig_kernel, *args)
    return loop


def record_arrays(n_full: int, n_y: int, n_truth: int, n_diff: int
                  ) -> Tuple[np.ndarray, ...]:
    """Return the record arguments of :func:`closed_loop`, its last seven, in their order.

    ``(ys, truths, dls, dhs, us, u_apps, diffs)``.

    Parameters
    ----------
    n_full : int
        Rows of the per-sample signals (0: not recorded).
    n_y, n_truth : int
        Measurement and truth widths.
    n_diff : int
        Rows of the tension difference (0: not recorded).

    Returns
    -------
    tuple of numpy.ndarray
        Uninitialised float64 arrays, of the same types whatever is recorded.
    """
    return (np.empty((n_full, n_y)), np.empty((n_full, n_truth)), np.empty((n_full, 2)),
            np.empty((n_full, 2)), np.empty((n_full, 2)), np.empty((n_full, 2)),
            np.empty(n_diff))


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


_tie_cache_to_sources(closed_loop_rig)
