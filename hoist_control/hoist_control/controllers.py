r"""The six tension controllers of Section 4.2: none, PI, BC, TDO-BC, CDO-BC and MDOBC.

All six regulate the tension difference :math:`F_{z1} - F_{z2}` with the reference
:math:`x_{ir} = (F_{z1} + F_{z2}) / 2` (the mean of the measured tensions), and all but
``none`` add the same slow common-mode centring loop, because a mean reference leaves the
cylinders' common mode free (docs/controllers.md):

- ``none``: both valves at 0 V.
- ``pi``: :math:`u_i = K_p e_i + K_I \int e_i\,dt` with :math:`e_i = x_{ir} - F_{zi}`, conditional
  integration as anti-windup (the integrator holds while the output is saturated and the error
  would drive it further), plus the centring voltage.
- ``bc``, ``tdo_bc``, ``cdo_bc``, ``mdobc``: the backstepping law (18) with the estimates
  :math:`\hat\Delta_i` (TDO) and :math:`\hat d_{hi}` (CDO) used or set to zero, the load flow
  turned into a voltage by (7). The cross terms of (18) carry the weights of
  docs/controllers.md (:math:`w_{i2} = (\theta_i / k_{i1})^2`,
  :math:`w_{i3} = (\theta_i \theta_{i1} / (k_{i1} k_{i2}))^2`, scheduled with the measured
  rope length), which keep the proof valid in SI.
  The common mode of the two flows is replaced by the centring flow.

Every controller is one call of :func:`controller_step_kernel` (numba), which the offline
runner calls in its compiled loop and :class:`Controller` calls from Python, so both give the
same numbers. Voltages are clamped to :math:`\pm u_{max}`.
"""

from __future__ import annotations

import math
from typing import Optional

import numba as nb
import numpy as np

from hoist_control.gains import Gains, GainError, check_stability_conditions
from hoist_control.registry import (CONTROLLERS, LABELS, OBSERVERS_USED,  # noqa: F401
                                    controller_spec)
from hoist_msgs_py.channels import N_Y, Y_F1, Y_F2, Y_PL1, Y_PL2, Y_V1, Y_V2, Y_XP1, Y_XP2
from hoist_observers.design_model import (D_AP, D_CTL, D_TH1, D_TH2, D_TH3, D_TH4, D_TH5,
                                          D_TH6, D_UMAX, DesignModel, N_DESIGN,
                                          flow_to_voltage, sheave_velocity_i, theta_i,
                                          theta_rate_i)

#: Kernel modes: the index of the controller in :data:`hoist_control.registry.CONTROLLERS`.
MODE_NONE, MODE_PI, MODE_BC, MODE_TDO_BC, MODE_CDO_BC, MODE_MDOBC = (
    CONTROLLERS.index(n) for n in ('none', 'pi', 'bc', 'tdo_bc', 'cdo_bc', 'mdobc'))
#: Per kernel mode: whether the controller uses the TDO's / the CDO's estimates (from
#: :data:`hoist_control.registry.OBSERVERS_USED`; tuples of bool, constants to numba).
USES_TDO = tuple('tdo' in OBSERVERS_USED[n] for n in CONTROLLERS)
USES_CDO = tuple('cdo' in OBSERVERS_USED[n] for n in CONTROLLERS)

# parameter vector of controller_step_kernel
P_K1, P_K2, P_K3 = 0, 2, 4              # two values each
P_KP, P_KI, P_WC, P_AF, P_DT, P_TH0 = 6, 7, 8, 9, 10, 11
P_DESIGN = 12
N_PARAMS = P_DESIGN + N_DESIGN
# state vector
# S_GAP: samples since the previous update, set by the caller before a step after a gap (0 or
# 1: one sample); the acceleration difference quotient and the PI integral span that time.
S_I1, S_I2, S_XPF1, S_XPF2, S_APF1, S_APF2, S_STARTED, S_GAP = range(8)
N_STATE = 8


def mode_of(name: str) -> int:
    """Return the kernel mode of controller ``name``.

    Raises
    ------
    ValueError
        If the name is not one of :data:`CONTROLLERS`.
    """
    return CONTROLLERS.index(controller_spec(name).name)


def controller_params_array(design: DesignModel, gains: Gains, dt_s: float) -> np.ndarray:
    """Return the parameter vector of :func:`controller_step_kernel`."""
    if not (math.isfinite(dt_s) and dt_s > 0.0):
        raise GainError(f'controller dt_s must be finite and > 0 (got {dt_s})')
    p = np.zeros(N_PARAMS)
    p[P_K1:P_K1 + 2] = gains.k1
    p[P_K2:P_K2 + 2] = gains.k2
    p[P_K3:P_K3 + 2] = gains.k3
    p[P_KP] = gains.kp_v_per_n
    p[P_KI] = gains.ki_v_per_n_s
    p[P_WC] = gains.centring_rate_per_s
    p[P_AF] = math.exp(-dt_s / gains.accel_filter_s)
    p[P_DT] = dt_s
    p[P_TH0] = design.theta0
    p[P_DESIGN:] = design.as_array()
    return p


@nb.njit(cache=True, inline='always')
def _clamp(u: float, u_max: float) -> float:
    if u > u_max:
        return u_max
    if u < -u_max:
        return -u_max
    return u


@nb.njit(cache=True, inline='always')
def _model_rates(d: np.ndarray, y: np.ndarray, state: np.ndarray, delta_hat: np.ndarray,
                 d_hat: np.ndarray, use_tdo: bool, use_cdo: bool, i: int) -> tuple:
    """Cylinder ``i``'s measurement and the model rates (8) with the observers' estimates.

    Returns ``(F, v, p_L, theta, dtheta/dt, x_pf, a_pf, Delta_hat, d_hat, dF/dt, dv/dt)``.
    """
    f = y[Y_F1] if i == 0 else y[Y_F2]
    v = y[Y_V1] if i == 0 else y[Y_V2]
    p_l = y[Y_PL1] if i == 0 else y[Y_PL2]
    th = theta_i(d, y, i)
    th_d = theta_rate_i(d, y, i)
    x_pf = state[S_XPF1 + i]
    a_pf = state[S_APF1 + i]
    dl = delta_hat[i] if use_tdo else 0.0
    dh = d_hat[i] if use_cdo else 0.0
    g = th * (v - x_pf) + dl                                       # (8) row 1: model dF/dt
    a = d[D_TH1] * p_l - d[D_TH2] * v - d[D_TH3] * f + dh          # (8) row 2: model dv/dt
    return f, v, p_l, th, th_d, x_pf, a_pf, dl, dh, g, a


@nb.njit(cache=True)
def controller_step_kernel(mode: int, state: np.ndarray, params: np.ndarray, y: np.ndarray,
                           delta_hat: np.ndarray, d_hat: np.ndarray, u_out: np.ndarray) -> None:
    r"""Compute the valve voltages of sample k from ``y[k]`` and the estimates of sample k-1.

    Parameters
    ----------
    mode : int
        ``MODE_*`` (the index in :data:`CONTROLLERS`).
    state : numpy.ndarray
        ``(N_STATE,)``, zeros before the first sample.
    params : numpy.ndarray
        From :func:`controller_params_array`.
    y : numpy.ndarray
        Measurement, RIG_MEASUREMENT order.
    delta_hat : numpy.ndarray
        :math:`\hat\Delta_i` (N/s), used by TDO-BC and MDOBC only.
    d_hat : numpy.ndarray
        :math:`\hat d_{hi}` (m/s^2), used by CDO-BC and MDOBC only.
    u_out : numpy.ndarray
        ``(2,)``, receives the voltages, V, within :math:`\pm u_{max}`.
    """
    d = params[P_DESIGN:]
    t_s = params[P_DT]
    u_max = d[D_UMAX]
    h_s = t_s * max(state[S_GAP], 1.0)                    # time since the previous sample
    started = state[S_STARTED] != 0.0
    # head-sheave acceleration: filtered difference of the encoder-derived velocity
    a_f = params[P_AF]
    for i in range(2):
        x_pf = sheave_velocity_i(d, y, i)
        if started:
            raw = (x_pf - state[S_XPF1 + i]) / h_s
            state[S_APF1 + i] = a_f * state[S_APF1 + i] + (1.0 - a_f) * raw
        state[S_XPF1 + i] = x_pf
    state[S_STARTED] = 1.0
    f1 = y[Y_F1]
    f2 = y[Y_F2]
    x_r = 0.5 * (f1 + f2)                                  # reference x_ir: mean tension
    v_c = -params[P_WC] * 0.5 * (y[Y_XP1] + y[Y_XP2])      # common-mode centring velocity
    q_c = d[D_AP] * v_c + d[D_CTL] * 0.5 * (y[Y_PL1] + y[Y_PL2])   # common-mode flow
    if mode == MODE_NONE:
        u_out[0] = 0.0
        u_out[1] = 0.0
        return
    if mode == MODE_PI:
        for i in range(2):
            f = f1 if i == 0 else f2
            p_l = y[Y_PL1] if i == 0 else y[Y_PL2]
            e = x_r - f                                    # tension tracking error
            u_c = flow_to_voltage(d, q_c, p_l)             # common-mode (centring) voltage
            integral = state[S_I1 + i] + e * h_s
            u_try = params[P_KP] * e + params[P_KI] * integral + u_c
            if abs(u_try) <= u_max or u_try * e < 0.0:     # anti-windup: conditional
                state[S_I1 + i] = integral
            u = params[P_KP] * e + params[P_KI] * state[S_I1 + i] + u_c   # u = Kp e + KI int e
            u_out[i] = _clamp(u, u_max)
        return
    use_tdo = USES_TDO[mode]                               # registry: observers used
    use_cdo = USES_CDO[mode]
    th1 = d[D_TH1]
    th2 = d[D_TH2]
    th3 = d[D_TH3]
    th4 = d[D_TH4]
    th5 = d[D_TH5]
    th6 = d[D_TH6]
    # model derivatives of both cylinders (for the reference's derivatives)
    xr_d = 0.0
    xr_dd = 0.0
    for i in range(2):
        f, v, p_l, th, th_d, x_pf, a_pf, dl, dh, g, a = _model_rates(
            d, y, state, delta_hat, d_hat, use_tdo, use_cdo, i)
        xr_d += 0.5 * g
        xr_dd += 0.5 * (th * (a - a_pf) + th_d * (v - x_pf))
    q_mean = 0.0
    q0 = 0.0
    q1 = 0.0
    for i in range(2):
        k1 = params[P_K1 + i]
        k2 = params[P_K2 + i]
        k3 = params[P_K3 + i]
        f, v, p_l, th, th_d, x_pf, a_pf, dl, dh, g, a = _model_rates(
            d, y, state, delta_hat, d_hat, use_tdo, use_cdo, i)
        e1 = f - x_r                                                    # (17)
        e1_d = g - xr_d
        e1_dd = th * (a - a_pf) + th_d * (v - x_pf) - xr_dd
        alpha1 = (-k1 * e1 + th * x_pf - dl + xr_d) / th                # (18) first row
        alpha1_d = ((-k1 * e1_d + th_d * x_pf + th * a_pf + xr_dd) / th
                    - th_d / th * alpha1)
        alpha1_dd = -k1 * e1_dd / th                       # third derivative of x_r: 0
        c1 = k1 * k1 / th                    # theta_i / w_i2: departs from (18), weighted
        e2 = v - alpha1                                                 # (17)
        e2_d = a - alpha1_d
        alpha2 = (-k2 * e2 - c1 * e1 + th2 * v + th3 * f - dh + alpha1_d) / th1  # (18) row 2
        alpha2_d = (-k2 * e2_d - c1 * e1_d + th2 * a + th3 * g + alpha1_dd) / th1
        e3 = p_l - alpha2                                               # (17)
        c2 = k2 * k2 / th1                   # theta_i1 w_i2 / w_i3: departs, weighted
        q = (-k3 * e3 - c2 * e2 + th4 * v + th5 * p_l + alpha2_d) / th6  # (18) third row
        q_mean += 0.5 * q
        if i == 0:
            q0 = q
        else:
            q1 = q
    for i in range(2):
        p_l = y[Y_PL1] if i == 0 else y[Y_PL2]
        q = (q0 if i == 0 else q1) - q_mean + q_c   # departs: common mode = centring flow
        u_out[i] = _clamp(flow_to_voltage(d, q, p_l), u_max)             # (7), saturation


class Controller:
    """One of the six controllers, one sample at a time.

    Parameters
    ----------
    name : str
        One of :data:`CONTROLLERS`.
    design : DesignModel
        The design model (8).
    gains : Gains
        The gain set.
    dt_s : float
        Sample period, s.
    """

    def __init__(self, name: str, design: DesignModel, gains: Gains, dt_s: float) -> None:
        self.name = name
        self.mode = mode_of(name)
        self.design = design
        self.gains = gains
        self.dt_s = float(dt_s)
        self.kernel_params = controller_params_array(design, gains, self.dt_s)
        self.state = np.zeros(N_STATE)
        self._u = np.zeros(2)

    def reset(self) -> None:
        """Forget the past (integrators, filters)."""
        self.state[:] = 0.0

    def warm_up(self) -> None:
        """Compile (or load from numba's cache) the kernel :meth:`update` calls.

        One call on scratch arrays of the types :meth:`update` passes (a measurement and
        estimates of zeros); the controller's state is left as it was.
        """
        controller_step_kernel(self.mode, np.zeros_like(self.state), self.kernel_params,
                               np.zeros(N_Y), np.zeros(2), np.zeros(2), np.zeros(2))

    def update(self, y: np.ndarray, delta_hat: np.ndarray, d_hat: np.ndarray,
               samples: int = 1) -> np.ndarray:
        """Return the voltages (2,), V, for measurement ``y`` and the previous estimates.

        ``samples`` is how many sample periods passed since the previous update (more than one
        after a gap in the sample stream): the sheave-acceleration difference quotient and the
        PI integral span that time, not one period.
        """
        y = np.asarray(y, dtype=np.float64)
        if y.shape != (N_Y,):
            raise ValueError(f'controller: measurement must have shape ({N_Y},), got {y.shape}')
        dl = np.asarray(delta_hat, dtype=np.float64).reshape(2)
        dh = np.asarray(d_hat, dtype=np.float64).reshape(2)
        if samples < 1:
            raise ValueError(f'controller: samples since the previous update must be >= 1, '
                             f'got {samples}')
        self.state[S_GAP] = samples
        controller_step_kernel(self.mode, self.state, self.kernel_params, y, dl, dh, self._u)
        return self._u.copy()


def make_controller(name: str, design: DesignModel, gains: Optional[Gains] = None,
                    dt_s: float = 1e-3) -> Controller:
    """Build controller ``name`` with ``gains`` (default :class:`Gains()`).

    The backstepping controllers check the stability conditions after (19) first.

    Raises
    ------
    ValueError
        For an unknown name; :class:`GainError` for a broken rule or condition.
    """
    mode = mode_of(name)
    gains = Gains() if gains is None else gains
    if mode >= MODE_BC:
        check_stability_conditions(gains)
    return Controller(name, design, gains, dt_s)
