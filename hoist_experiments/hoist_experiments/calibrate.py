r"""Calibration core: fit the rig model's uncertain parameters to recorded sessions.

Pure (no rclpy). The method, the window length and what the intervals mean are in
docs/calibration.md; in short:

- A session (one bag) becomes arrays: the measurements ``y[k]`` (``rig/measurement``), the
  voltages the rig applied over sample k (``rig/applied_voltage``) and the hoisting profile,
  rebuilt from the recorded velocity reference and phase (:func:`reconstruct_profile`).
- The rig model is replayed open loop from the recorded voltages in windows of
  :data:`WINDOW_S`. At the start of each window the state is re-anchored on the recorded
  measurements (multiple shooting): rod positions, velocities and chamber pressures, the
  vertical-side tensions (through the conveyance height and tilt; the catenary side keeps the
  model's sheave friction), the tension-chain filter, the valve delay line. Hidden states
  (spool, sheaves, conveyance velocities, friction bristles) continue from the model's own
  trajectory. The first :data:`BURN_IN_S` of a window is left out of the residual.
- The residual, per sample and channel, is :math:`r = (\hat y - y) / \sigma`, with
  :math:`\sigma` each channel's noise level estimated from the bag itself
  (:func:`noise_levels`); the twin runs without process noise and without measurement noise.
- Each continuous prior is mapped to an unbounded :math:`z` (logit of its uniform coordinate,
  on the log scale for a log-uniform prior); the prior penalty is :math:`z / s_z`,
  :math:`s_z = \pi / \sqrt 3` (a Gaussian of the logistic density's variance, the density of
  :math:`z` under the prior). A ``choice`` prior (the input delay) is profiled: one fit per
  value. Noise levels are estimated directly; profile parameters are read from the profile;
  a parameter that sets only the design model is not informed by a bag.
- The fit is ``scipy.optimize.least_squares`` (trust region reflective, forward-difference
  Jacobian with a step of :data:`JAC_STEP_Z` in z).
- Uncertainty: Laplace at the optimum, :math:`H = J^T J + S^{-2}` in :math:`z`, corrected for
  residuals correlated within a window by the window-clustered sandwich
  :math:`H^{-1} (\frac{G}{G-1} \sum_w g_w g_w^T + S^{-2}) H^{-1}`, :math:`g_w = J_w^T r_w`,
  G fit windows, with the t quantile of G - 1 degrees of freedom.
"""

from __future__ import annotations

import math
import os
import warnings
from dataclasses import dataclass, field
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

import numba as nb
import numpy as np

from hoist_msgs_py.channels import (N_Y, Y_F1, Y_K, Y_PA1, Y_PA2, Y_PB1, Y_PB2, Y_PHASE, Y_V1,
                                    Y_VREF, Y_XP1)
from hoist_msgs_py.contract import RIG_APPLIED, RIG_MEASUREMENT
from hoist_plant.profile import profile_velocity
from hoist_plant.rig import (MAX_INPUT_DELAY, N_NOISE, N_STATE, N_TRUTH, P_A, P_ALPHA_T,
                             P_ALPHA_V, P_DT, P_EA, P_LV0, P_R, P_R0, P_TAUR, S_PA, S_PB,
                             S_SD, S_TF, S_TH, S_UBUF, S_VD, S_VM, S_VP, S_XM, S_XP, S_YC,
                             T_TENSION, pack_params, rig_reset_kernel, rig_step_kernel,
                             rope_forces)

__all__ = ['CalibrationError', 'Session', 'load_session', 'reconstruct_profile',
           'noise_levels', 'replay_loop', 'Problem', 'ParamInfo', 'classify_parameters',
           'fit_restart', 'laplace', 'interval_quantile', 'WINDOW_S', 'BURN_IN_S',
           'HOLDOUT_EVERY', 'Z_SD', 'OUT_CHANNELS', 'Z95', 'ForwardJacobian', 'JAC_STEP_Z']

#: Window (multiple-shooting horizon) length, s (docs/calibration.md, section 2).
WINDOW_S = 0.5
#: Samples after each re-anchoring left out of the residual, s.
BURN_IN_S = 0.02
#: Every ``HOLDOUT_EVERY``-th window (the last of each group) is held out of the fit.
HOLDOUT_EVERY = 4
#: Standard deviation of z under the prior (the logistic density: pi / sqrt(3)).
Z_SD = math.pi / math.sqrt(3.0)
#: Forward-difference step of the Jacobian, in z.
JAC_STEP_Z = 1e-3
#: Two-sided 95 % normal quantile.
Z95 = 1.959964
#: Keys that set the design model only (what the controllers know, not the rig's physics).
DESIGN_KEYS = ('ropes.nominal_ea_n',)
#: Keys estimated from the bag's noise directly: key -> channel group.
NOISE_KEYS = {'sensors.tension_noise_n': 'tension', 'sensors.pressure_noise_pa': 'pressure'}

#: Twin output columns (``replay_loop``'s ``out``) and the measurement column each matches.
OUT_CHANNELS: Tuple[Tuple[str, int, str], ...] = (
    ('tension_1', Y_F1, 'tension'), ('tension_2', Y_F1 + 1, 'tension'),
    ('cylinder_position_1', Y_XP1, 'position'), ('cylinder_position_2', Y_XP1 + 1, 'position'),
    ('cylinder_velocity_1', Y_V1, 'velocity'), ('cylinder_velocity_2', Y_V1 + 1, 'velocity'),
    ('chamber_pressure_1a', Y_PA1, 'pressure'), ('chamber_pressure_1b', Y_PB1, 'pressure'),
    ('chamber_pressure_2a', Y_PA2, 'pressure'), ('chamber_pressure_2b', Y_PB2, 'pressure'),
)
N_OUT = len(OUT_CHANNELS)
_Y_COLS = np.array([c[1] for c in OUT_CHANNELS], dtype=np.int64)

# anchor vector (one row per window): smoothed recorded values at the window's start
AN_XP, AN_VP, AN_PA, AN_PB, AN_F, AN_FD, AN_VM = 0, 2, 4, 6, 8, 10, 12
N_ANCH = 14
#: Half width of the centred local regression the anchors are taken from, samples.
ANCHOR_HALF = 30


class CalibrationError(ValueError):
    """Input the calibration cannot use (a bag, a flag, a parameter); the message says which."""


# ---- sessions -------------------------------------------------------------------------------

@dataclass
class Session:
    """One recorded session as arrays indexed by sample ``k - k0``.

    ``y`` (n, N_Y) holds NaN rows for samples the bag lacks; ``u`` (n, 2) the applied
    voltages (a missing one holds the one before); ``profile`` the rebuilt profile
    parameters (``profile.*`` scenario keys); ``notes`` what was partial about the bag.
    """

    name: str
    k0: int
    dt_s: float
    y: np.ndarray
    u: np.ndarray
    profile: Dict[str, float]
    profile_error_mps: float
    truncated: bool = False
    missing: int = 0
    notes: List[str] = field(default_factory=list)

    @property
    def n(self) -> int:
        """Samples in the session."""
        return int(self.y.shape[0])


def _profile_v(t: np.ndarray, packed: np.ndarray) -> np.ndarray:
    return np.array([profile_velocity(float(tt), packed) for tt in t])


def reconstruct_profile(t_s: np.ndarray, vref: np.ndarray, phase: np.ndarray,
                        duration_s: float) -> Tuple[Dict[str, float], float, List[str]]:
    """Rebuild the six-stage profile's parameters from the recorded reference.

    Phase boundaries give the first guess (first sample of each phase), the peak speed the
    largest recorded speed and the height the integral of the hoisting speed; then
    ``least_squares`` fits the five shape parameters to the recorded velocity.

    Returns
    -------
    (profile, max_error_mps, notes)
        ``profile`` maps ``profile.*`` keys to values; ``max_error_mps`` is the largest
        difference between the rebuilt and the recorded reference.
    """
    from scipy.optimize import least_squares

    notes: List[str] = []
    ok = np.isfinite(vref) & np.isfinite(phase)
    t, v, ph = t_s[ok], vref[ok], phase[ok]
    if t.size < 10 or not np.any(v > 0.0):
        raise CalibrationError('the recorded velocity reference never hoists: no profile to '
                               'replay')

    def first(p: int, after: float = -1.0) -> Optional[float]:
        idx = np.nonzero((ph == p) & (t > after))[0]
        return float(t[idx[0]]) if idx.size else None

    dt = float(np.median(np.diff(t))) if t.size > 1 else 1e-3
    t1 = first(1)
    t2 = first(2, t1 if t1 is not None else -1.0)
    t3 = first(3, t2 if t2 is not None else -1.0)
    v_peak = float(np.max(np.abs(v)))
    hoist = (ph == 1)
    height = float(np.sum(v[hoist]) * dt)
    idle0 = max(0.0, (t1 if t1 is not None else 0.0) - dt)
    travel = (t2 - idle0) if t2 is not None else 2.0 * height / max(v_peak, 1e-6)
    ta = max(1e-3, travel - height / max(v_peak, 1e-6))
    stop = (t3 - t2) if (t2 is not None and t3 is not None) else 0.0
    if t2 is None or t3 is None:
        notes.append('the bag ends before the lowering: the profile after the recorded part is '
                     'a guess')
    x0 = np.array([idle0, height, v_peak, ta, stop])

    def pack(x: np.ndarray) -> np.ndarray:
        return np.array([x[0], x[1], x[2], x[3], x[4], 0.0])

    def res(x: np.ndarray) -> np.ndarray:
        return _profile_v(t, pack(x)) - v

    lo = np.array([0.0, 1e-3, 1e-3, 1e-3, 0.0])
    x0 = np.clip(x0, lo + 1e-9, np.inf)
    fit = least_squares(res, x0, bounds=(lo, np.inf), x_scale=np.maximum(np.abs(x0), 1e-2),
                        diff_step=1e-7, xtol=1e-12, ftol=1e-12)
    x = fit.x
    err = float(np.max(np.abs(res(x))))
    v_run = min(x[2], x[1] / x[3])
    travel = 2.0 * x[3] + (x[1] - v_run * x[3]) / v_run
    idle_end = max(0.0, duration_s - (x[0] + 2.0 * travel + x[4]))
    prof = {'profile.idle_start_s': float(x[0]), 'profile.hoist_height_m': float(x[1]),
            'profile.peak_speed_mps': float(x[2]), 'profile.accel_time_s': float(x[3]),
            'profile.stop_s': float(x[4]), 'profile.idle_end_s': float(idle_end)}
    return prof, err, notes


def load_session(path: Any, max_profile_error_mps: float = 1e-3) -> Session:
    """Read a bag into a :class:`Session`.

    Raises
    ------
    CalibrationError
        If the path is no bag of this contract, lacks ``rig/measurement`` or
        ``rig/applied_voltage``, holds too few samples, or its profile is not the six-stage
        profile; the message names the bag and what is wrong. A cut-short bag or one with
        gaps is read as far as it goes and says so in ``notes``.
    """
    from hoist_bags.bag_reader import (BagError, BagSkippedWarning, BagTruncatedWarning,
                                       read_run)

    where = str(path)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter('always')
            rec = read_run(path)
    except BagError as exc:
        raise CalibrationError(f'{where}: {exc}') from None
    notes = [str(w.message) for w in caught
             if issubclass(w.category, (BagTruncatedWarning, UserWarning))]
    for topic in (RIG_MEASUREMENT, RIG_APPLIED):
        if not rec.has(topic):
            why = ''.join(f'; {w.message}' for w in caught
                          if issubclass(w.category, BagSkippedWarning))
            raise CalibrationError(f'{where}: the bag has no {topic.name} messages of this '
                                   'contract (the calibration replays the applied voltages '
                                   f'and compares the measurements; both topics are needed)'
                                   f'{why}')
    ym = rec.series[RIG_MEASUREMENT.name]
    ua = rec.series[RIG_APPLIED.name]
    k_all = ym.values[:, Y_K]
    if not np.all(np.isfinite(k_all)):
        raise CalibrationError(f'{where}: rig/measurement has non-finite sample indices')
    k_all = k_all.astype(np.int64)
    k0, k1 = int(k_all.min()), int(k_all.max())
    n = k1 - k0 + 1
    dt = float(rec.dt_s)
    min_samples = int(round(2 * WINDOW_S / dt))
    if n < min_samples:
        raise CalibrationError(f'{where}: only {n} samples ({n * dt:.3f} s) of rig/measurement;'
                               f' the calibration needs at least {min_samples} (two windows)')
    y = np.full((n, N_Y), np.nan)
    y[k_all - k0] = ym.values
    # the applied voltage of sample k has the stamp of measurement k
    stamp_of_k = {int(s): int(k) for s, k in zip(ym.stamps_ns, k_all)}
    u = np.full((n, 2), np.nan)
    a_u1 = RIG_APPLIED.index('valve_voltage_1')
    for s, row in zip(ua.stamps_ns, ua.values):
        k = stamp_of_k.get(int(s))
        if k is not None:
            u[k - k0] = row[a_u1:a_u1 + 2]
    n_u_missing = int(np.sum(~np.isfinite(u[:, 0])))
    if n_u_missing == n:
        raise CalibrationError(f'{where}: no rig/applied_voltage message matches a '
                               'measurement stamp (the applied voltage of sample k carries '
                               'the stamp of measurement k)')
    last = np.zeros(2)
    for k in range(n):                 # a missing command: the rig held the one before
        if np.all(np.isfinite(u[k])):
            last = u[k].copy()
        else:
            u[k] = last
    missing = int(np.sum(~np.isfinite(y[:, Y_K])))
    if missing:
        notes.append(f'{missing} samples are missing from rig/measurement: the windows that '
                     'hold them are left out of the fit')
    if n_u_missing:
        notes.append(f'{n_u_missing} samples have no applied voltage: the one before is held')
    t = (np.arange(n) + k0) * dt
    prof, err, pnotes = reconstruct_profile(t, y[:, Y_VREF], y[:, Y_PHASE], n * dt)
    notes.extend(pnotes)
    if err > max_profile_error_mps:
        raise CalibrationError(f'{where}: the recorded hoist_velocity_reference is not the '
                               f'six-stage profile (rebuilt with an error of {err:.3g} m/s, '
                               f'above {max_profile_error_mps:g})')
    return Session(name=os.path.basename(os.path.normpath(where)), k0=k0, dt_s=dt, y=y, u=u,
                   profile=prof, profile_error_mps=err, truncated=bool(rec.meta.get('truncated')),
                   missing=missing, notes=notes)


def _mad_sigma(d: np.ndarray) -> float:
    d = d[np.isfinite(d)]
    if d.size == 0:
        return float('nan')
    return float(1.482602 * np.median(np.abs(d - np.median(d))))


def noise_levels(sessions: Sequence[Session], blocks: int = 20) -> Dict[str, Dict[str, float]]:
    r"""Estimate each channel group's noise (1 sigma) from the recorded samples.

    The second difference of a signal sampled much faster than it moves is its noise:
    :math:`\sigma = \mathrm{MAD}(\Delta^2 y) \cdot 1.4826 / \sqrt 6`, per channel, the median
    over the channels of a group; the interval is the spread over ``blocks`` consecutive
    blocks of the samples (mean +- 1.96 standard errors). The velocity channels are the rig's
    filtered difference of the position, so their level follows from the position's:
    :math:`\sigma_v = \alpha \sigma_x / T_s \sqrt{2 / (2 - \alpha)}`.
    """
    groups: Dict[str, List[int]] = {'tension': [Y_F1, Y_F1 + 1], 'position': [Y_XP1, Y_XP1 + 1],
                                    'pressure': [Y_PA1, Y_PB1, Y_PA2, Y_PB2]}
    out: Dict[str, Dict[str, float]] = {}
    for g, cols in groups.items():
        per_block: List[float] = []
        whole: List[float] = []
        for s in sessions:
            d2 = s.y[2:, cols] - 2.0 * s.y[1:-1, cols] + s.y[:-2, cols]
            whole.append(float(np.median([_mad_sigma(d2[:, j]) for j in range(len(cols))])))
            for b in np.array_split(np.arange(d2.shape[0]), blocks):
                per_block.append(float(np.median([_mad_sigma(d2[b, j])
                                                  for j in range(len(cols))])))
        sig = float(np.median(whole)) / math.sqrt(6.0)
        pb = np.array(per_block) / math.sqrt(6.0)
        pb = pb[np.isfinite(pb)]
        se = float(np.std(pb, ddof=1) / math.sqrt(pb.size)) if pb.size > 1 else float('nan')
        out[g] = {'sigma': sig, 'ci95': [sig - Z95 * se, sig + Z95 * se], 'blocks': int(pb.size)}
    return out


# ---- the compiled replay ---------------------------------------------------------------------

@nb.njit(cache=True)
def _rope_forces(state, p, i):
    """Return the rig's rope tensions of rope ``i`` (:func:`hoist_plant.rig.rope_forces`).

    The drum's speed ripple is left out of the catenary's damping term: its share of the
    catenary tension stays with the sheave friction the anchor keeps.
    """
    fv, fc, lv, ev, evd, lc, hh = rope_forces(state, p, i, p[P_R + i] / p[P_R0] * state[S_VD + i])
    return fv, fc, lv, evd, hh, lc


@nb.njit(cache=True)
def _anchor(state, p, a, u, s):
    """Re-anchor the model state on the recorded values ``a`` at sample ``s``."""
    ff = np.empty(2)
    for i in range(2):
        fv, fc, lv, evd, hh, lc = _rope_forces(state, p, i)
        ff[i] = fc - fv                             # the model's sheave friction, kept
    for i in range(2):
        state[S_XP + i] = a[AN_XP + i]
        state[S_VP + i] = a[AN_VP + i]
        state[S_PA + i] = a[AN_PA + i]
        state[S_PB + i] = a[AN_PB + i]
    alpha = p[P_ALPHA_T]
    ft = np.empty(2)
    yatt = np.empty(2)
    for i in range(2):
        ft[i] = a[AN_F + i]
        if alpha > 0.0:
            # invert the first-order tension chain: F[k] = f[k] + (1 - alpha) / alpha (f[k] -
            # f[k - 1])
            ft[i] = a[AN_F + i] + (1.0 - alpha) / alpha * a[AN_FD + i] * p[P_DT]
            state[S_TF + i] = a[AN_F + i]
        fv, fc, lv, evd, hh, lc = _rope_forces(state, p, i)
        ev_t = ft[i] * lv / p[P_EA + i] - p[P_TAUR] * evd
        yatt[i] = p[P_LV0] + hh - lv - ev_t
    state[S_YC] = 0.5 * (yatt[0] + yatt[1])
    state[S_TH] = (yatt[0] - yatt[1]) / (2.0 * p[P_A])
    for i in range(2):
        fv, fc, lv, evd, hh, lc = _rope_forces(state, p, i)
        ds_w = (ft[i] + ff[i] - fc) * lc / p[P_EA + i]
        state[S_SD + i] += ds_w * p[P_R0] / p[P_R + i]
    for i in range(2):
        for j in range(MAX_INPUT_DELAY):
            idx = s - 1 - j
            state[S_UBUF + i * MAX_INPUT_DELAY + j] = u[idx, i] if idx >= 0 else 0.0
        state[S_XM + i] = a[AN_XP + i]
        state[S_VM + i] = a[AN_VM + i]


@nb.njit(cache=True)
def replay_loop(params, state, u, starts, length, anch, out):
    """Replay the recorded voltages window by window; write the twin's outputs.

    ``state`` is the rig at sample 0 (mutated); window ``j`` starts at sample ``starts[j]``
    (increasing), is re-anchored there on ``anch[j]`` (a NaN first entry: not anchored) and
    runs ``length`` samples; ``out[k]`` receives the twin's outputs at sample k
    (:data:`OUT_CHANNELS`: the tension chain's output, the true rod positions, the rig's
    velocity filter of them, the chamber pressures), noise free.
    """
    n = u.shape[0]
    noise = np.zeros(N_NOISE)
    y = np.empty(N_Y)
    tr = np.empty(N_TRUTH)
    vf = np.zeros(2)
    xprev = np.zeros(2)
    for i in range(2):
        xprev[i] = state[S_XP + i]
    alpha_v = params[P_ALPHA_V]
    dt = params[P_DT]
    k = 0
    for j in range(starts.shape[0]):
        s = starts[j]
        end = s + length
        if end > n - 1:
            end = n - 1
        if anch[j, 0] == anch[j, 0]:
            _anchor(state, params, anch[j], u, s)
            for i in range(2):
                vf[i] = anch[j, AN_VM + i]
                xprev[i] = state[S_XP + i]
        k = s
        while k < end:
            rig_step_kernel(state, params, noise, u[k], y, tr)
            k += 1
            for i in range(2):
                x = state[S_XP + i]
                vf[i] += alpha_v * ((x - xprev[i]) / dt - vf[i])
                xprev[i] = x
                out[k, i] = state[S_TF + i] if params[P_ALPHA_T] > 0.0 else tr[T_TENSION + i]
                out[k, 2 + i] = x
                out[k, 4 + i] = vf[i]
            out[k, 6] = state[S_PA]
            out[k, 7] = state[S_PB]
            out[k, 8] = state[S_PA + 1]
            out[k, 9] = state[S_PB + 1]


def _tie() -> None:
    from hoist_experiments.closed_loop import _tie_cache_to_sources
    _tie_cache_to_sources(_rope_forces, _anchor, replay_loop)


_tie()


# ---- parameters ------------------------------------------------------------------------------

@dataclass(frozen=True)
class ParamInfo:
    """How the calibration treats one prior parameter.

    ``kind``: ``fit`` (continuous, fitted in z), ``discrete`` (a choice, one fit per value),
    ``noise`` (estimated from the bag's noise), ``profile`` (read from the recorded profile),
    ``design`` (sets only what the controllers know: no bag informs it).
    """

    name: str
    kind: str
    group: str = ''


def classify_parameters(priors: Any) -> Dict[str, ParamInfo]:
    """Return :class:`ParamInfo` for every parameter of ``priors``, by the keys it sets."""
    out: Dict[str, ParamInfo] = {}
    for p in priors.priors:
        keys = [f'{t.section}.{t.param}' for t in p.targets]
        keys_if = [f'{t.section}.{t.param}' for t, _ in p.if_true]
        if keys and all(k in NOISE_KEYS for k in keys):
            out[p.name] = ParamInfo(p.name, 'noise', NOISE_KEYS[keys[0]])
        elif keys and all(k.startswith('profile.') for k in keys):
            out[p.name] = ParamInfo(p.name, 'profile')
        elif all(k in DESIGN_KEYS for k in keys + keys_if):
            out[p.name] = ParamInfo(p.name, 'design')
        elif p.dist == 'choice':
            out[p.name] = ParamInfo(p.name, 'discrete')
        else:
            out[p.name] = ParamInfo(p.name, 'fit')
    return out


def _sigmoid(z: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * np.asarray(z, dtype=np.float64)))


def to_value(prior: Any, z: float) -> float:
    """Map z to the parameter value of a continuous prior."""
    s = float(_sigmoid(z))
    if prior.dist == 'log_uniform':
        lo, hi = math.log(prior.low), math.log(prior.high)
        return float(math.exp(lo + (hi - lo) * s))
    return float(prior.low + (prior.high - prior.low) * s)


def to_z(prior: Any, x: float) -> float:
    """Map a value of a continuous prior to z (clipped inside the open range)."""
    if prior.dist == 'log_uniform':
        s = (math.log(x) - math.log(prior.low)) / (math.log(prior.high) - math.log(prior.low))
    else:
        s = (x - prior.low) / (prior.high - prior.low)
    s = min(max(s, 1e-9), 1.0 - 1e-9)
    return float(math.log(s / (1.0 - s)))


def prior_median(prior: Any) -> Any:
    """Return the prior's median (a choice: its middle value; true/false: false)."""
    if prior.dist == 'choice':
        vals = list(prior.values)
        if all(isinstance(v, bool) for v in vals):
            return False
        return sorted(vals)[len(vals) // 2]
    return to_value(prior, 0.0)


def prior_interval(prior: Any) -> Optional[List[float]]:
    """Return the prior's central 95 % interval (None for a choice)."""
    if prior.dist == 'choice':
        return None
    return [to_value(prior, math.log(0.025 / 0.975)), to_value(prior, math.log(0.975 / 0.025))]


# ---- the problem -----------------------------------------------------------------------------

class Problem:
    """Sessions, priors and the windows: the residual of a parameter vector in z.

    Parameters
    ----------
    sessions : sequence of Session
        The recorded sessions (they share the rig's parameters).
    priors : hoist_experiments.priors.Priors
        Search space and prior penalty; its base scenario is the model family.
    free : sequence of str
        The continuous parameters fitted (``fit`` kind).
    fixed : mapping
        Values of every other prior parameter (discrete choice, noise, design, unselected).
    window_s, burn_in_s, holdout_every : float, float, int
        Window length, samples left out after each anchor, held-out window period.
    """

    def __init__(self, sessions: Sequence[Session], priors: Any, free: Sequence[str],
                 fixed: Mapping[str, Any], scales: Mapping[str, float],
                 window_s: float = WINDOW_S, burn_in_s: float = BURN_IN_S,
                 holdout_every: int = HOLDOUT_EVERY) -> None:
        self.sessions = list(sessions)
        self.priors = priors
        self.by_name = {p.name: p for p in priors.priors}
        self.free = list(free)
        self.fixed = dict(fixed)
        self.scales = dict(scales)
        self.window_s = float(window_s)
        self.burn_in_s = float(burn_in_s)
        self.holdout_every = int(holdout_every)
        self._base = priors.base()
        self._prep = [self._prepare(s) for s in self.sessions]

    def _prepare(self, s: Session) -> Dict[str, Any]:
        dt = s.dt_s
        w = int(round(self.window_s / dt))
        b = max(1, int(round(self.burn_in_s / dt)))
        starts = np.arange(0, s.n - 1, w, dtype=np.int64)
        anch = np.full((starts.size, N_ANCH), np.nan)
        fit_rows: List[np.ndarray] = []
        hold_rows: List[np.ndarray] = []
        win_of_row: List[int] = []
        valid = np.all(np.isfinite(s.y[:, _Y_COLS]), axis=1)
        h = ANCHOR_HALF
        tt = np.arange(-h, h + 1) * dt
        for j, k in enumerate(starts):
            lo, hi = max(0, k - h), min(s.n, k + h + 1)
            seg = s.y[lo:hi]
            tj = tt[(lo - (k - h)):(lo - (k - h)) + (hi - lo)]
            if np.all(np.isfinite(seg[:, _Y_COLS])) and hi - lo >= 3:
                def fit(col: int) -> Tuple[float, float]:
                    c = np.polyfit(tj, seg[:, col], 2)
                    return float(c[2]), float(c[1])
                for i in range(2):
                    anch[j, AN_XP + i], anch[j, AN_VP + i] = fit(Y_XP1 + i)
                    anch[j, AN_F + i], anch[j, AN_FD + i] = fit(Y_F1 + i)
                    anch[j, AN_VM + i] = fit(Y_V1 + i)[0]
                anch[j, AN_PA] = fit(Y_PA1)[0]
                anch[j, AN_PB] = fit(Y_PB1)[0]
                anch[j, AN_PA + 1] = fit(Y_PA2)[0]
                anch[j, AN_PB + 1] = fit(Y_PB2)[0]
                if k == 0:                  # the rig starts at rest: no slope
                    anch[j, AN_VP:AN_VP + 2] = 0.0
                    anch[j, AN_FD:AN_FD + 2] = 0.0
                    anch[j, AN_VM:AN_VM + 2] = 0.0
            rows = np.arange(k + b, min(k + w, s.n - 1) + 1)
            if rows.size == 0 or not np.isfinite(anch[j, 0]) or not np.all(valid[rows]):
                continue
            if (j % self.holdout_every) == self.holdout_every - 1:
                hold_rows.append(rows)
            else:
                fit_rows.append(rows)
                win_of_row.extend([len(fit_rows) - 1] * rows.size)
        return {'w': w, 'b': b, 'starts': starts, 'anch': anch,
                'fit_rows': fit_rows, 'hold_rows': hold_rows,
                'sigma': np.array([self.scales[c[2]] for c in OUT_CHANNELS])}

    # -- values and scenarios
    def values(self, z: Sequence[float]) -> Dict[str, Any]:
        """Return every prior parameter's value for the free parameters' ``z``."""
        vals = dict(self.fixed)
        for name, zi in zip(self.free, z):
            vals[name] = to_value(self.by_name[name], float(zi))
        return vals

    def scenario(self, values: Mapping[str, Any], session: Session) -> Any:
        """Return the scenario of ``values`` with the session's rebuilt profile."""
        scen = self.priors.scenario(values, self._base)
        return scen.replace(session.profile)

    def simulate(self, values: Mapping[str, Any], j: int) -> np.ndarray:
        """Replay session ``j`` with ``values``; return the twin's outputs (n, N_OUT)."""
        s = self.sessions[j]
        pr = self._prep[j]
        params = pack_params(self.scenario(values, s))
        state = np.zeros(N_STATE)
        y0 = np.empty(N_Y)
        tr0 = np.empty(N_TRUTH)
        rig_reset_kernel(state, params, np.zeros(N_NOISE), y0, tr0)
        out = np.full((s.n, N_OUT), np.nan)
        u = np.ascontiguousarray(s.u)
        replay_loop(params, state, u, pr['starts'], pr['w'], pr['anch'], out)
        return out

    def data_residuals(self, values: Mapping[str, Any]) -> List[List[np.ndarray]]:
        """Return per session, per fit window, the scaled residual (rows, N_OUT)."""
        res = []
        for j, s in enumerate(self.sessions):
            pr = self._prep[j]
            out = self.simulate(values, j)
            wins = []
            for rows in pr['fit_rows']:
                r = (out[rows] - s.y[rows][:, _Y_COLS]) / pr['sigma']
                r[~np.isfinite(r)] = 1e3
                wins.append(r)
            res.append(wins)
        return res

    def residual(self, z: Sequence[float]) -> np.ndarray:
        """Return the whole residual: the data's, then the prior penalty ``z / Z_SD``."""
        parts = [r.ravel() for wins in self.data_residuals(self.values(z)) for r in wins]
        parts.append(np.asarray(z, dtype=np.float64) / Z_SD)
        return np.concatenate(parts)

    def window_sizes(self) -> List[int]:
        """Residual entries per fit window, in the order of :meth:`residual`."""
        return [int(rows.size) * N_OUT for pr in self._prep for rows in pr['fit_rows']]


# ---- fitting ------------------------------------------------------------------------------

def laplace(jac: np.ndarray, resid: np.ndarray, sizes: Sequence[int], n_free: int,
            z: Optional[Sequence[float]] = None) -> Dict[str, Any]:
    r"""Return the Laplace, the window-clustered sandwich and the window jackknife in z.

    ``jac``, ``resid``: Jacobian and residual of :meth:`Problem.residual` (data rows in window
    order of ``sizes``, then ``n_free`` prior rows); ``z`` the point they were taken at. The
    sandwich's meat carries the small-sample factor :math:`G / (G - 1)` of G windows (CR1).
    The jackknife (CR3) deletes one fit window at a time, each by one Gauss-Newton step from
    ``z`` with the prior kept,

    .. math::

        \delta_w = -(H - J_w^T J_w)^{-1} (\nabla - J_w^T r_w), \quad
        V_J = \frac{G - 1}{G} \sum_w (\delta_w - \bar\delta)(\delta_w - \bar\delta)^T
              + H^{-1} S^{-2} H^{-1},

    :math:`\nabla = J^T r + S^{-2} z` (0 at an exact optimum); the last term is the prior's
    share, as in the sandwich's meat (a parameter the data do not touch keeps its prior's
    width). The intervals use the t
    quantile with G - 1 degrees of freedom (:func:`interval_quantile`).
    """
    p = n_free
    nd = int(sum(sizes))
    jd = jac[:nd]
    rd = resid[:nd]
    prec = np.eye(p) / Z_SD ** 2
    h = jd.T @ jd + prec
    zz = np.zeros(p) if z is None else np.asarray(z, dtype=np.float64)
    grad = jd.T @ rd + prec @ zz
    meat = np.zeros((p, p))
    deltas = []
    o = 0
    for sz in sizes:
        jw = jd[o:o + sz]
        g = jw.T @ rd[o:o + sz]
        meat += np.outer(g, g)
        deltas.append(-np.linalg.lstsq(h - jw.T @ jw, grad - g, rcond=None)[0])
        o += sz
    h_inv = np.linalg.pinv(h)
    cov_l = h_inv
    g_n = len(sizes)
    cr1 = g_n / (g_n - 1.0) if g_n > 1 else float('inf')     # small-sample factor (CR1)
    cov_s = h_inv @ (cr1 * meat + prec) @ h_inv
    if g_n > 1:
        dev = np.array(deltas) - np.mean(deltas, axis=0)
        cov_j = (g_n - 1.0) / g_n * dev.T @ dev + h_inv @ prec @ h_inv
    else:
        cov_j = np.full((p, p), np.inf)
    col = np.sqrt(np.sum(jd * jd, axis=0))
    return {'cov_laplace': cov_l, 'cov_sandwich': cov_s, 'cov_jackknife': cov_j,
            'jac_col_norm': col, 'hessian': h, 'clusters': g_n}


def interval_quantile(clusters: int, level: float = 0.95) -> float:
    """Return the two-sided t quantile with ``clusters - 1`` degrees of freedom."""
    from scipy.stats import t

    if clusters < 2:
        return float('inf')
    return float(t.ppf(0.5 + 0.5 * level, clusters - 1))


class ForwardJacobian:
    """Forward-difference Jacobian with an absolute step in z (least_squares's ``jac``).

    scipy's own relative step is ``diff_step * |x|``, which is tiny for a parameter near its
    prior median (z = 0); here every column steps ``step`` in z. The residual at ``x`` is
    reused when least_squares has just evaluated it.
    """

    def __init__(self, fun: Any, step: float) -> None:
        self.fun = fun
        self.step = float(step)
        self._last: Optional[Tuple[np.ndarray, np.ndarray]] = None

    def residual(self, x: np.ndarray) -> np.ndarray:
        """Evaluate and remember the residual at ``x``."""
        f = self.fun(x)
        self._last = (np.array(x, dtype=np.float64, copy=True), f)
        return f

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """Return the Jacobian at ``x``."""
        x = np.asarray(x, dtype=np.float64)
        if self._last is not None and np.array_equal(self._last[0], x):
            f0 = self._last[1]
        else:
            f0 = self.fun(x)
        jac = np.empty((f0.size, x.size))
        for i in range(x.size):
            xi = x.copy()
            xi[i] += self.step
            jac[:, i] = (self.fun(xi) - f0) / self.step
        return jac


def fit_restart(problem: Problem, z0: Sequence[float], max_nfev: int = 40) -> Dict[str, Any]:
    """Fit from ``z0`` with ``scipy.optimize.least_squares``; return the optimum's facts."""
    from scipy.optimize import least_squares

    z0 = np.asarray(z0, dtype=np.float64)
    if z0.size == 0:
        r = problem.residual(z0)
        return {'z': [], 'cost': float(0.5 * r @ r), 'nfev': 1, 'status': 0, 'clusters': 0,
                'message': 'no free parameter', 'cov_laplace': [], 'cov_sandwich': [],
                'cov_jackknife': [],
                'jac_col_norm': [], 'n_resid': int(r.size)}
    fj = ForwardJacobian(problem.residual, JAC_STEP_Z)
    fit = least_squares(fj.residual, z0, jac=fj, method='trf', x_scale=1.0,
                        max_nfev=max_nfev, xtol=1e-6, ftol=1e-8, gtol=1e-8)
    lap = laplace(fit.jac, fit.fun, problem.window_sizes(), z0.size, fit.x)
    return {'z': fit.x.tolist(), 'cost': float(fit.cost), 'nfev': int(fit.nfev),
            'status': int(fit.status), 'message': str(fit.message),
            'clusters': int(lap['clusters']),
            'cov_laplace': lap['cov_laplace'].tolist(),
            'cov_sandwich': lap['cov_sandwich'].tolist(),
            'cov_jackknife': lap['cov_jackknife'].tolist(),
            'jac_col_norm': lap['jac_col_norm'].tolist(), 'n_resid': int(fit.fun.size)}
