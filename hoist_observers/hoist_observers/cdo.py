r"""Coupled disturbance observer (CDO), (13)-(15): estimates :math:`d_{hi}` of (8).

Continuous form, with :math:`\mathbf A = [k_{d11}, k_{d12}; k_{d21}, k_{d22}]`:

.. math::

    \hat{\mathbf d}_h &= \mathbf A (\mathbf x_2 - \hat{\mathbf x}_2) && (13) \\
    \dot{\hat x}_{i2} &= \theta_{i1} x_{i3} - \theta_{i2} x_{i2} - \theta_{i3} x_{i1}
        + \hat d_{hi} && (14)

so that :math:`\dot{\tilde{\mathbf d}}_h = -\mathbf A \tilde{\mathbf d}_h + \dot{\mathbf d}_h`
(the garbled (16), NOTES): it is :math:`-\mathbf A` that must be Hurwitz, i.e. the eigenvalues
of :math:`\mathbf A` must have positive real parts (the text says "A is Hurwitz").
:math:`\theta_{i3} = (1 + \sin\gamma)/m_i` (NOTES), so :math:`d_{hi}` holds gravity
:math:`-g`, the rope-friction and structural terms and the coupled :math:`d_{12}, d_{21}`.

Discretisation for the sample period :math:`T`
-----------------------------------------------
(14) is integrated over each sample with the trapezoidal mean of its measured part
:math:`f_i = \theta_{i1} x_{i3} - \theta_{i2} x_{i2} - \theta_{i3} x_{i1}` and the estimate of
the previous sample held, and (13) uses the discrete counterpart of :math:`\mathbf A`:

.. math::

    \hat x_{i2}[k] &= \hat x_{i2}[k-1] + T\left(\tfrac12 (f_i[k-1] + f_i[k])
        + \hat d_{hi}[k-1]\right) \\
    \hat{\mathbf d}_h[k] &= \mathbf A_d (\mathbf x_2[k] - \hat{\mathbf x}_2[k]),
    \qquad \mathbf A_d = (\mathbf I - e^{-\mathbf A T}) / T

(:math:`\mathbf A_d = \mathbf A` to 1 % at :math:`\|\mathbf A\| T = 0.02`). For a constant
disturbance the sampled error then obeys
:math:`\tilde{\mathbf d}_h[k] = e^{-\mathbf A T} \tilde{\mathbf d}_h[k-1]`: exactly the sampled
continuous error dynamics, without bias. At the first sample :math:`\hat x_{i2} = x_{i2}`, so
:math:`\hat{\mathbf d}_h` starts at zero.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Sequence, Tuple

import numba as nb
import numpy as np
from scipy.linalg import expm

from hoist_msgs_py.channels import Y_F1, Y_F2, Y_PL1, Y_PL2, Y_V1, Y_V2
from hoist_observers.design_model import D_TH1, D_TH2, D_TH3, DesignModel, N_DESIGN
from hoist_observers.sample_observer import SampleObserver

# state vector of cdo_step_kernel
S_XHAT1, S_XHAT2, S_DHAT1, S_DHAT2, S_F1, S_F2, S_STARTED = range(7)
N_STATE = 7
# parameter vector: [Ad11, Ad12, Ad21, Ad22, T, design...]
P_AD = 0
P_DT = 4
P_DESIGN = 5
N_PARAMS = P_DESIGN + N_DESIGN


def _as_matrix(gain_matrix: Sequence[Sequence[float]]) -> Tuple[Tuple[float, float], ...]:
    try:
        a = np.asarray(gain_matrix, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f'CDO parameter gain_matrix must be a 2x2 matrix of numbers '
                         f'(got {gain_matrix!r})') from None
    if a.size == 4:
        a = a.reshape(2, 2)
    if a.shape != (2, 2):
        raise ValueError(f'CDO parameter gain_matrix must be 2x2 (got shape {a.shape})')
    if not np.all(np.isfinite(a)):
        raise ValueError('CDO parameter gain_matrix must hold finite values')
    return ((float(a[0, 0]), float(a[0, 1])), (float(a[1, 0]), float(a[1, 1])))


def hurwitz_violation(gain_matrix: Sequence[Sequence[float]]) -> Optional[str]:
    r"""Return why :math:`-\mathbf A` is not Hurwitz, or None if it is (the rule of (16)).

    The estimation error obeys :math:`\dot{\tilde{\mathbf d}}_h = -\mathbf A \tilde{\mathbf d}_h
    + \dot{\mathbf d}_h` (NOTES), so every eigenvalue of :math:`\mathbf A` needs a positive
    real part. ``gain_matrix`` is 2x2 or 4 values row by row. The one spelling of the rule:
    :class:`CdoParams` and the ``cdo`` node's ``gain_matrix`` parameter both call it.
    """
    eig = np.linalg.eigvals(np.asarray(gain_matrix, dtype=np.float64).reshape(2, 2))
    if np.all(eig.real > 0.0):
        return None
    return (f'must make -A Hurwitz (every eigenvalue of A with a positive real part); '
            f'eigenvalues are {", ".join(f"{e:.4g}" for e in eig)}')


@dataclass(frozen=True)
class CdoParams:
    r"""Parameters of the CDO.

    Parameters
    ----------
    gain_matrix : 2x2 sequence
        :math:`\mathbf A`, 1/s; a flat sequence of 4 is read row by row. Rules: :math:`-\mathbf A`
        Hurwitz (eigenvalues of :math:`\mathbf A` with positive real parts) and :math:`\mathbf A`
        strictly diagonally dominant (:math:`k_{dii} > |k_{dij}|`). The paper's experiment:
        ``[[20, 0.1], [0.1, 20]]``.
    """

    gain_matrix: Tuple[Tuple[float, float], Tuple[float, float]] = ((20.0, 0.1), (0.1, 20.0))

    def __post_init__(self) -> None:
        a = _as_matrix(self.gain_matrix)
        object.__setattr__(self, 'gain_matrix', a)
        broken = hurwitz_violation(a)
        if broken:
            raise ValueError(f'CDO parameter gain_matrix {broken}')
        for i in range(2):
            if not a[i][i] > abs(a[i][1 - i]):
                raise ValueError(f'CDO parameter gain_matrix: A must be diagonally dominant, '
                                 f'row {i + 1} has k_d{i + 1}{i + 1} = {a[i][i]} <= '
                                 f'|k_d{i + 1}{2 - i}| = {abs(a[i][1 - i])}')

    @property
    def matrix(self) -> np.ndarray:
        r"""Return :math:`\mathbf A` as a 2x2 array."""
        return np.array(self.gain_matrix)


def discrete_gain(params: CdoParams, dt_s: float) -> np.ndarray:
    r"""Return :math:`\mathbf A_d = (\mathbf I - e^{-\mathbf A T}) / T`."""
    return (np.eye(2) - expm(-params.matrix * dt_s)) / dt_s


def cdo_params_array(design: DesignModel, params: CdoParams, dt_s: float) -> np.ndarray:
    """Return the parameter vector of :func:`cdo_step_kernel`."""
    if not (math.isfinite(dt_s) and dt_s > 0.0):
        raise ValueError(f'CDO dt_s must be finite and > 0 (got {dt_s})')
    p = np.zeros(N_PARAMS)
    p[P_AD:P_AD + 4] = discrete_gain(params, dt_s).ravel()
    p[P_DT] = dt_s
    p[P_DESIGN:] = design.as_array()
    return p


@nb.njit(cache=True)
def cdo_step_kernel(state: np.ndarray, params: np.ndarray, y: np.ndarray,
                    out: np.ndarray) -> None:
    r"""Advance the CDO by one sample with measurement ``y``; write :math:`\hat d_h` to ``out``.

    Parameters
    ----------
    state : numpy.ndarray
        ``(N_STATE,)``, zeros before the first sample.
    params : numpy.ndarray
        From :func:`cdo_params_array`.
    y : numpy.ndarray
        Measurement, RIG_MEASUREMENT order.
    out : numpy.ndarray
        ``(2,)``, receives :math:`\hat d_{h1}, \hat d_{h2}` in m/s^2.
    """
    d = params[P_DESIGN:]
    t_s = params[P_DT]
    r1 = 0.0
    r2 = 0.0
    for i in range(2):
        x1 = y[Y_F1] if i == 0 else y[Y_F2]                       # F_zi
        x2 = y[Y_V1] if i == 0 else y[Y_V2]                       # dx_pi/dt
        x3 = y[Y_PL1] if i == 0 else y[Y_PL2]                     # P_Li
        f = d[D_TH1] * x3 - d[D_TH2] * x2 - d[D_TH3] * x1         # (14), measured part
        if state[S_STARTED] == 0.0:
            state[S_XHAT1 + i] = x2                               # start: d^ = 0
        else:
            state[S_XHAT1 + i] += t_s * (0.5 * (f + state[S_F1 + i])   # (14), trapezoid
                                         + state[S_DHAT1 + i])          # d^[k-1] held
        state[S_F1 + i] = f
        if i == 0:
            r1 = x2 - state[S_XHAT1]
        else:
            r2 = x2 - state[S_XHAT2]
    out[0] = params[P_AD] * r1 + params[P_AD + 1] * r2            # (13), discrete gain A_d
    out[1] = params[P_AD + 2] * r1 + params[P_AD + 3] * r2        # (13)
    state[S_DHAT1] = out[0]
    state[S_DHAT2] = out[1]
    state[S_STARTED] = 1.0


class Cdo(SampleObserver):
    r"""The CDO (13)-(15) for both cylinders, one sample at a time.

    :meth:`update` returns :math:`\hat d_h` (2,), m/s^2.

    Parameters
    ----------
    design : DesignModel
        The design model (8).
    params : CdoParams
        Observer parameters.
    dt_s : float
        Sample period, s.
    """

    label = 'CDO'
    n_state = N_STATE
    kernel = staticmethod(cdo_step_kernel)
    params_array = staticmethod(cdo_params_array)

    def __init__(self, design: DesignModel, params: CdoParams = CdoParams(),
                 dt_s: float = 1e-3) -> None:
        super().__init__(design, params, dt_s)
