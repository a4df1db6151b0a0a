"""The offline closed loop: rig model, TDO, CDO and one controller, without ROS.

It follows the step protocol of docs/architecture.md exactly:

.. code-block:: text

    y[0] = rig.reset()
    for k = 0 .. N-1:
        delta_hat[k] = tdo.update(y[k])
        d_hat[k]     = cdo.update(y[k])
        u[k] = controller.update(y[k], delta_hat[k-1], d_hat[k-1])   # zeros for k = 0
        u_applied[k] = clip(u[k], +-voltage_max_v)                      # the rig's safety
        y[k+1] = rig.step(u_applied[k])

Both observers always run; which estimates a controller uses is the controller's business
(``bc`` none, ``tdo_bc`` the TDO's, ``cdo_bc`` the CDO's, ``mdobc`` both). :func:`run_offline`
runs the one compiled closed loop (:func:`hoist_experiments.closed_loop.closed_loop`, the loop the
batch runs too), recording every signal, in chunks of samples with a progress callback between
chunks.

The graph's controller node runs the step synchronisation
:class:`hoist_control.step_sync.StepSync` (estimates of k-1, zeros at the first sample) and the
rig node applies the command through :class:`hoist_plant.safety.SafetySupervisor` (clamp to
``limits.voltage_max_v``). In lock-step with every node alive both reduce to the loop above.
Calling those Python objects per sample is many times slower than the compiled loop
(``bench/offline.py``), so :func:`run_offline` keeps the compiled loop with the clamp inside,
and :func:`run_stepwise`, the reference the tests compare the compiled loop with, runs the very
objects the nodes run, per sample, in Python: ``hoist_experiments/test/test_offline.py`` proves the
two equal bit for bit. ``RIG_APPLIED`` holds what the safety layer applied (the clamped
voltages, age 0, latency NaN as in a lock-step bag, safe state 0).
"""

from __future__ import annotations

import time
from dataclasses import replace
from typing import Any, Callable, Dict, Optional

import numpy as np

from hoist_experiments.closed_loop import loop_for, record_arrays
from hoist_control.controllers import N_STATE as C_N_STATE, make_controller, mode_of
from hoist_control.gains import Gains
from hoist_msgs_py.channels import A_AGE, A_LATENCY, A_SAFE, A_U1, N_A
from hoist_msgs_py.contract import (CDO_ESTIMATE, RIG_APPLIED, RIG_MEASUREMENT, TDO_ESTIMATE,
                                    VALVE_COMMAND, stamp_to_ns)
from hoist_bags.run_record import RunRecord, record_from_arrays
from hoist_observers.cdo import Cdo, CdoParams
from hoist_observers.design_model import DesignModel
from hoist_observers.tdo import Tdo, TdoParams

__all__ = ['CHUNK', 'run_offline', 'run_stepwise']

#: Samples per compiled chunk (the progress callback runs between chunks).
CHUNK = 1000


def _default_voltage_max_v() -> float:
    """Return the rig node's default ``limits.voltage_max_v`` (its safety layer's clamp), V."""
    from hoist_plant.safety import SafetyLimits
    return float(SafetyLimits().voltage_max_v)


def _applied_record(u_applied: np.ndarray) -> np.ndarray:
    """Return RIG_APPLIED of a lock-step run: the applied voltages, age 0, no latency, safe 0."""
    applied = np.zeros((u_applied.shape[0], N_A))
    applied[:, A_U1:A_U1 + 2] = u_applied
    applied[:, A_AGE] = 0.0
    applied[:, A_LATENCY] = np.nan     # lock-step: the latency has no meaning for the sample
    applied[:, A_SAFE] = 0.0
    return applied


def _truth_signals(rig: Any, truths: np.ndarray) -> Dict[str, np.ndarray]:
    """Name the truth columns: the rig module's ``TRUTH_FIELDS`` or the plant's names."""
    names = getattr(rig, 'truth_names', None)
    if names is not None and len(names) == truths.shape[1]:
        return {str(nm): truths[:, j].copy() for j, nm in enumerate(names)}
    fields = getattr(__import__(type(rig).__module__, fromlist=['_']), 'TRUTH_FIELDS', None)
    if fields is None:
        return {'values': truths}
    out = {}
    for name, (i0, n) in fields.items():
        out[name] = truths[:, i0:i0 + n].copy() if n > 1 else truths[:, i0].copy()
    return out


def _rig_module():
    from hoist_plant import rig as rig_module
    return rig_module


def run_offline(scenario: Any, controller_name: str, seed: Optional[int] = None,
                gains: Optional[Gains] = None, progress: Optional[Callable[[int, int], None]]
                = None, tdo_params: Optional[TdoParams] = None,
                cdo_params: Optional[CdoParams] = None, rig: Any = None,
                rig_kernel: Optional[Callable] = None,
                voltage_max_v: Optional[float] = None) -> RunRecord:
    """Run one controller over the scenario's whole profile; return the record.

    Parameters
    ----------
    scenario : hoist_msgs_py.scenario.Scenario
        The rig and profile.
    controller_name : str
        One of ``hoist_control.controllers.CONTROLLERS``.
    seed : int, optional
        Seed of the rig's randomness (``scenario.seed`` if None).
    gains : Gains, optional
        The gain set (:class:`Gains()` if None), with the observers' parameters
        (``gains.tdo``, ``gains.cdo``).
    progress : callable, optional
        ``progress(samples_done, n_steps)``, called between chunks of :data:`CHUNK` samples.
    tdo_params, cdo_params : optional
        Observer parameters replacing ``gains.tdo`` / ``gains.cdo`` (kept for callers that
        give them apart; the stability conditions are checked with them).
    rig, rig_kernel : optional
        A prepared rig object and its step kernel (``hoist_plant.rig.RigModel`` and
        ``rig_step_kernel`` if None); for tests on other plants.
    voltage_max_v : float, optional
        The rig's safety clamp, V (the rig node's default ``limits.voltage_max_v`` if None).

    Returns
    -------
    RunRecord
        Per sample k = 0..N-1: RIG_MEASUREMENT y[k], RIG_APPLIED u[k], TDO_ESTIMATE,
        CDO_ESTIMATE, VALVE_COMMAND, stamped ``k * dt``; ``meta['truth']`` holds the rig's truth
        signals at sample k (if the rig has them); ``meta['loop_wall_s']`` the wall time of the
        compiled loop and ``meta['compile_s']`` that of compiling it (0 once compiled).
    """
    mode = mode_of(controller_name)
    if rig is None:
        rig_module = _rig_module()
        rig = rig_module.RigModel(scenario, seed=seed)
        rig_kernel = rig_module.rig_step_kernel
    dt_s = float(rig.dt_s) if hasattr(rig, 'dt_s') else float(scenario.dt_s)
    design = DesignModel.from_scenario_dict(scenario.design)
    gains = Gains() if gains is None else gains
    if tdo_params is not None:
        gains = replace(gains, tdo=tdo_params)
    if cdo_params is not None:
        gains = replace(gains, cdo=cdo_params)
    # the observers run with the very parameter objects the controller's conditions checked
    tdo = Tdo(design, gains.tdo, dt_s)
    cdo = Cdo(design, gains.cdo, dt_s)
    ctrl = make_controller(controller_name, design, gains, dt_s)

    y = np.array(rig.reset(), dtype=np.float64)
    n = int(rig.n_steps)
    n_y = y.shape[0]
    truth_row = np.array(rig.truth_buffer, dtype=np.float64, copy=True)
    ys, truths, dls, dhs, us, u_apps, no_diffs = record_arrays(n, n_y, truth_row.shape[0], 0)
    u_max = _default_voltage_max_v() if voltage_max_v is None else float(voltage_max_v)
    dl_prev = np.zeros(2)
    dh_prev = np.zeros(2)
    loop = loop_for(rig_kernel)

    def run(k0: int, k1: int) -> None:
        loop(k0, k1, y, rig.state, rig.params, rig.noise, truth_row, tdo.state,
             tdo.kernel_params, cdo.state, cdo.kernel_params, mode, ctrl.state,
             ctrl.kernel_params, dl_prev, dh_prev, u_max, False, ys, truths, dls, dhs, us,
             u_apps, no_diffs)

    t0 = time.perf_counter()
    run(0, 0)                                           # compiles (once), runs nothing
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for k0 in range(0, n, CHUNK):
        k1 = min(n, k0 + CHUNK)
        run(k0, k1)
        if progress is not None:
            progress(k1, n)
    wall_s = time.perf_counter() - t0
    assert ctrl.state.shape == (C_N_STATE,)

    applied = _applied_record(u_apps)
    stamps = np.round(np.arange(n) * dt_s * 1e9).astype(np.int64)   # = stamp_to_ns(k, dt_s)
    assert n == 0 or stamps[-1] == stamp_to_ns(n - 1, dt_s)
    meta: Dict[str, Any] = {
        'mode': 'offline', 'controller': controller_name, 'dt_s': dt_s, 'n_steps': n,
        'seed': scenario.seed if seed is None else seed, 'loop_wall_s': wall_s,
        'compile_s': compile_s,
        'scenario_name': getattr(scenario, 'name', ''),
    }
    meta['truth'] = _truth_signals(rig, truths)
    arrays = {RIG_MEASUREMENT.name: ys, RIG_APPLIED.name: applied, TDO_ESTIMATE.name: dls,
              CDO_ESTIMATE.name: dhs, VALVE_COMMAND.name: us.copy()}
    return record_from_arrays(controller_name, arrays, stamps, dt_s, meta)


def run_stepwise(scenario: Any, controller_name: str, seed: Optional[int] = None,
                 gains: Optional[Gains] = None, tdo_params: Optional[TdoParams] = None,
                 cdo_params: Optional[CdoParams] = None, n_steps: Optional[int] = None,
                 voltage_max_v: Optional[float] = None, rig: Any = None) -> RunRecord:
    """Run the loop sample by sample with the objects the nodes run (slow; the reference).

    The controller core behind :class:`hoist_control.step_sync.StepSync`, the observers'
    Python classes, and :class:`hoist_plant.safety.SafetySupervisor` between the command and
    the rig, in the order of a lock-step graph: y[k] to the step synchronisation (which has
    the estimates of k-1), then the estimates of k, then the applied command steps the rig.
    :func:`run_offline` computes the same numbers in a compiled loop (tested equal bit for bit).

    Parameters
    ----------
    scenario, controller_name, seed, gains, tdo_params, cdo_params
        As :func:`run_offline`.
    n_steps : int, optional
        Samples to run (the whole profile if None).
    voltage_max_v : float, optional
        The safety layer's clamp (the rig node's default if None).
    rig : optional
        A prepared rig object with ``reset()``, ``step(u)``, ``n_steps``, ``dt_s``.

    Returns
    -------
    RunRecord
        As :func:`run_offline`, without the truth signals.
    """
    from hoist_control.step_sync import OBSERVERS_USED, StepSync
    from hoist_plant.safety import SafetyLimits, SafetySupervisor

    if rig is None:
        rig = _rig_module().RigModel(scenario, seed=seed)
    dt_s = float(rig.dt_s) if hasattr(rig, 'dt_s') else float(scenario.dt_s)
    design = DesignModel.from_scenario_dict(scenario.design)
    tdo = Tdo(design, tdo_params or TdoParams(), dt_s)
    cdo = Cdo(design, cdo_params or CdoParams(), dt_s)
    core = make_controller(controller_name, design, gains, dt_s)
    u_max = _default_voltage_max_v() if voltage_max_v is None else float(voltage_max_v)
    wall = [0.0]                          # lock-step: no wall time passes, the watchdog holds
    safety = SafetySupervisor(SafetyLimits(voltage_max_v=u_max), lambda: wall[0])
    commands: Dict[int, np.ndarray] = {}
    sync = StepSync(core, OBSERVERS_USED[controller_name], dt_s, design.max_voltage_v, 0.0,
                    lambda k, stamp, u: commands.__setitem__(k, np.array(u)))
    n = int(rig.n_steps) if n_steps is None else int(n_steps)
    y = np.array(rig.reset(), dtype=np.float64)
    ys = np.empty((n, y.shape[0]))
    us = np.empty((n, 2))
    u_apps = np.empty((n, 2))
    dls = np.empty((n, 2))
    dhs = np.empty((n, 2))
    for k in range(n):
        ys[k] = y
        sync.measurement(k, None, y.copy(), 'first' if k == 0 else 'ok')
        dls[k] = tdo.update(y)
        dhs[k] = cdo.update(y)
        sync.estimate('tdo', k, dls[k].copy())
        sync.estimate('cdo', k, dhs[k].copy())
        us[k] = commands.pop(k)
        if not safety.command(us[k], k):
            raise RuntimeError(f'the safety layer refused the command of sample {k}: {us[k]}')
        u_apps[k] = safety.output()
        y = np.array(rig.step(u_apps[k]), dtype=np.float64)
    stamps = np.round(np.arange(n) * dt_s * 1e9).astype(np.int64)
    meta: Dict[str, Any] = {'mode': 'stepwise', 'controller': controller_name, 'dt_s': dt_s,
                            'n_steps': n, 'seed': scenario.seed if seed is None else seed,
                            'scenario_name': getattr(scenario, 'name', '')}
    arrays = {RIG_MEASUREMENT.name: ys, RIG_APPLIED.name: _applied_record(u_apps),
              TDO_ESTIMATE.name: dls, CDO_ESTIMATE.name: dhs, VALVE_COMMAND.name: us}
    return record_from_arrays(controller_name, arrays, stamps, dt_s, meta)
