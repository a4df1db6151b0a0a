r"""Traditional disturbance observer (TDO), (9)-(12): estimates :math:`\Delta_i` of (8).

Continuous form (12), with the slips of (9)/(12) resolved (NOTES): the auxiliary variable is
:math:`\zeta_i` (the paper's :math:`\xi_i`), and ``x_fpi`` is the head-sheave velocity
:math:`\dot x_{pfi}`:

.. math::

    \hat\Delta_i &= \zeta_i + x_{i1} / \lambda_i \\
    \dot\zeta_i &= -\frac{1}{\lambda_i}\left[\zeta_i + \frac{x_{i1}}{\lambda_i}\right]
        + \frac{1}{\lambda_i}\left(-\theta_i x_{i2} + \theta_i \dot x_{pfi}\right)

so that :math:`\dot{\tilde\Delta}_i = -\tilde\Delta_i / \lambda_i` (10) for a constant
:math:`\Delta_i`.

Discretisation for the sample period :math:`T`
-----------------------------------------------
:math:`\zeta_i` is advanced by the exact zero-order-hold solution of its linear dynamics,

.. math::

    \zeta_i[k] = a_i \zeta_i[k-1]
        + (1 - a_i)\left(-c_i x_{i1}[k-1] - \overline{\theta_i(x_{i2} - \dot x_{pfi})}\right),
    \qquad a_i = e^{-T/\lambda_i},\quad c_i = (1 - a_i)/T,

with two choices that make the sampled estimation error obey
:math:`\tilde\Delta_i[k] = a_i \tilde\Delta_i[k-1]`, the sample of :math:`e^{-t/\lambda_i}`:
the gain of :math:`p(x_{i1}) = c_i x_{i1}` (11) is the discrete counterpart :math:`c_i` of
:math:`1/\lambda_i` (equal to it within 0.5 % at :math:`T/\lambda = 0.01`), and the input
:math:`\theta_i (x_{i2} - \dot x_{pfi})` is the trapezoidal mean of samples k-1 and k. Then
:math:`\hat\Delta_i[k] = \zeta_i[k] + c_i x_{i1}[k]`. Without both, a constant disturbance
would be estimated with a bias of about :math:`T / (2\lambda)`. At the first sample the
observer starts at :math:`\hat\Delta = 0`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Tuple

import numba as nb
import numpy as np

from hoist_msgs_py.channels import Y_F1, Y_F2, Y_V1, Y_V2
from hoist_observers.design_model import DesignModel, N_DESIGN, sheave_velocity_i, theta_i
from hoist_observers.sample_observer import SampleObserver

# state vector of tdo_step_kernel
S_ZETA1, S_ZETA2, S_F1, S_F2, S_G1, S_G2, S_STARTED = range(7)
N_STATE = 7
# parameter vector: [a1, a2, c1, c2, design...]
P_A1, P_A2, P_C1, P_C2 = range(4)
P_DESIGN = 4
N_PARAMS = P_DESIGN + N_DESIGN


@dataclass(frozen=True)
class TdoParams:
    r"""Parameters of the TDO.

    Parameters
    ----------
    lambda_s : tuple of float
        :math:`\lambda_1, \lambda_2`, the time constants of the estimation error, s (> 0). The
        paper's experiment uses 0.1.
    """

    lambda_s: Tuple[float, float] = (0.1, 0.1)

    def __post_init__(self) -> None:
        lam = tuple(float(v) for v in self.lambda_s)
        if len(lam) != 2:
            raise ValueError(f'TDO parameter lambda_s must have 2 elements (got {len(lam)})')
        for i, v in enumerate(lam):
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f'TDO parameter lambda_s[{i}] (lambda_{i + 1}) must be finite '
                                 f'and > 0 (got {v})')
        object.__setattr__(self, 'lambda_s', lam)


def tdo_params_array(design: DesignModel, params: TdoParams, dt_s: float) -> np.ndarray:
    """Return the parameter vector of :func:`tdo_step_kernel`."""
    if not (math.isfinite(dt_s) and dt_s > 0.0):
        raise ValueError(f'TDO dt_s must be finite and > 0 (got {dt_s})')
    p = np.zeros(N_PARAMS)
    for i, lam in enumerate(params.lambda_s):
        a = math.exp(-dt_s / lam)
        p[P_A1 + i] = a
        p[P_C1 + i] = (1.0 - a) / dt_s
    p[P_DESIGN:] = design.as_array()
    return p


@nb.njit(cache=True)
def tdo_step_kernel(state: np.ndarray, params: np.ndarray, y: np.ndarray,
                    out: np.ndarray) -> None:
    r"""Advance the TDO by one sample with measurement ``y``; write :math:`\hat\Delta` to ``out``.

    Parameters
    ----------
    state : numpy.ndarray
        ``(N_STATE,)``, zeros before the first sample.
    params : numpy.ndarray
        From :func:`tdo_params_array`.
    y : numpy.ndarray
        Measurement, RIG_MEASUREMENT order.
    out : numpy.ndarray
        ``(2,)``, receives :math:`\hat\Delta_1, \hat\Delta_2` in N/s.
    """
    d = params[P_DESIGN:]
    for i in range(2):
        x1 = y[Y_F1] if i == 0 else y[Y_F2]                      # x_i1 = F_zi
        x2 = y[Y_V1] if i == 0 else y[Y_V2]                      # x_i2 = dx_pi/dt
        g = theta_i(d, y, i) * (x2 - sheave_velocity_i(d, y, i))  # theta_i (x_i2 - xdot_pfi)
        a = params[P_A1 + i]
        c = params[P_C1 + i]
        if state[S_STARTED] == 0.0:
            state[S_ZETA1 + i] = -c * x1                         # Delta^ = 0 at the start
        else:
            g_bar = 0.5 * (g + state[S_G1 + i])                  # trapezoid over the sample
            state[S_ZETA1 + i] = (a * state[S_ZETA1 + i]         # (12) second row, exact ZOH
                                  + (1.0 - a) * (-c * state[S_F1 + i] - g_bar))
        state[S_F1 + i] = x1
        state[S_G1 + i] = g
        out[i] = state[S_ZETA1 + i] + c * x1                     # (12) first row
    state[S_STARTED] = 1.0


class Tdo(SampleObserver):
    r"""The TDO (12) for both ropes, one sample at a time.

    :meth:`update` returns :math:`\hat\Delta` (2,), N/s.

    Parameters
    ----------
    design : DesignModel
        The design model (8).
    params : TdoParams
        Observer parameters.
    dt_s : float
        Sample period, s.
    """

    label = 'TDO'
    n_state = N_STATE
    kernel = staticmethod(tdo_step_kernel)
    params_array = staticmethod(tdo_params_array)

    def __init__(self, design: DesignModel, params: TdoParams = TdoParams(),
                 dt_s: float = 1e-3) -> None:
        super().__init__(design, params, dt_s)
