r"""The design model (8) of the paper: the coefficients the observers and controllers use.

Per cylinder :math:`i = 1, 2` the state is :math:`x_i = [F_{zi}, \dot x_{pi}, P_{Li}]` and

.. math::

    \dot x_{i1} &= \theta_i x_{i2} - \theta_i \dot x_{pfi} + \Delta_i \\
    \dot x_{i2} &= \theta_{i1} x_{i3} - \theta_{i2} x_{i2} - \theta_{i3} x_{i1} + d_{hi} \\
    \dot x_{i3} &= -\theta_{i4} x_{i2} - \theta_{i5} x_{i3} + \theta_{i6} Q_{Li}

How the paper's symbols map onto what the rig measures (agreed with the rig model, see
``docs/observers.md``):

- :math:`\theta_i = k_i (1 + \sin\gamma)`, :math:`k_i = EA / L_i`,
  :math:`L_i = L_0 - s_{di}` with :math:`s_{di}` the rope wound in by drum i (measured). The
  paper writes :math:`k_f / (1 + \sin\gamma)`; a head-sheave lift :math:`x_p` lengthens the rope
  path by :math:`x_p (1 + \sin\gamma)`, so the stretch rate, and with it the tension rate, is
  :math:`k_i (1 + \sin\gamma) \dot x_p` (departure from the paper's text).
- :math:`\dot x_{pfi} = -(v_{di} - \bar v_d) / (1 + \sin\gamma)` from the two drum encoders: a
  drum winding in faster than the mean stretches its rope as a sheave lowered by that amount
  would. NOTES: (9) and (12) write ``x_fpi`` for this velocity.
- :math:`\theta_{i3} = (1 + \sin\gamma) / m_i` (the paper writes :math:`1/m_i`; (4) has
  :math:`F_{zi}(1 + \sin\gamma)`), so gravity :math:`-g` is part of :math:`d_{hi}`.

Everything a numba kernel needs is packed in one float64 vector (:meth:`DesignModel.as_array`,
offsets ``D_*``); the measurement channels are read through the ``Y_*`` indices of
:mod:`hoist_msgs_py.channels`, the one place that turns contract channel names into indices.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Callable, Dict, Mapping, Tuple

import numba as nb
import numpy as np

# --- measurement channels: the one table, hoist_msgs_py.channels (re-exported here) -----------
from hoist_msgs_py.channels import (N_Y, Y_F1, Y_F2, Y_K, Y_PA1, Y_PA2, Y_PB1,  # noqa: F401
                                    Y_PB2, Y_PHASE, Y_PL1, Y_PL2, Y_SD1, Y_SD2, Y_V1, Y_V2,
                                    Y_VD1, Y_VD2, Y_VREF, Y_XP1, Y_XP2)

# --- offsets in DesignModel.as_array() -------------------------------------------------------
D_AP, D_M, D_BP, D_CTL, D_VT, D_BETA, D_PS, D_DPR, D_QR, D_UMAX = range(10)
D_SING, D_EA, D_L0, D_STROKE, D_G, D_RDRUM = range(10, 16)
D_TH1, D_TH2, D_TH3, D_TH4, D_TH5, D_TH6 = range(16, 22)
N_DESIGN = 22

#: Table 2 of the paper plus a rope geometry like the default scenario's, for tests and
#: examples (runs take the design from their scenario, ``scenario.design``).
TABLE2_DESIGN = {
    'piston_area_m2': 1.88e-3, 'moving_mass_kg': 110.0, 'damping_n_s_per_m': 25000.0,
    'leakage_m3_per_s_pa': 6.9e-13, 'total_volume_m3': 0.38e-3, 'bulk_modulus_pa': 6.9e8,
    'supply_pressure_pa': 15.0e6, 'rated_pressure_drop_pa': 21.0e6,
    'rated_flow_m3_per_s': 5.0e-4, 'max_voltage_v': 10.0, 'sin_gamma': 0.5,
    'rope_ea_n': 1.4e6, 'rope_free_length_m': 6.0, 'stroke_m': 0.16, 'gravity_mps2': 9.81,
    'nominal_drum_radius_m': 0.2,
}

#: Smallest valve pressure drop the map (7) divides by, as a share of the supply pressure.
MIN_DROP_SHARE = 0.01


#: Rules a design value can keep: name -> (test, text). Every value must also be finite.
DESIGN_RULES: Dict[str, Tuple[Callable[[float], bool], str]] = {
    'positive': (lambda v: v > 0.0, '> 0'),
    'nonnegative': (lambda v: v >= 0.0, '>= 0'),
    'unit_interval': (lambda v: 0.0 <= v < 1.0, 'in [0, 1)'),
}


def _key(unit: str, description: str, rule: str = 'positive') -> Dict[str, str]:
    """Return the metadata of a :class:`DesignModel` field: its SI unit, text and rule."""
    if rule not in DESIGN_RULES:
        raise ValueError(f'unknown design rule {rule!r}')
    return {'unit': unit, 'description': description, 'rule': rule}


@dataclass(frozen=True)
class DesignModel:
    r"""Nominal values of the design model (8), Table 2 and the rope geometry.

    Parameters
    ----------
    piston_area_m2 : float
        :math:`A_p`.
    moving_mass_kg : float
        :math:`m_i`, cylinder rod and head sheave.
    damping_n_s_per_m : float
        :math:`B_p`.
    leakage_m3_per_s_pa : float
        :math:`C_{tl}` (may be 0).
    total_volume_m3 : float
        :math:`V_t`.
    bulk_modulus_pa : float
        :math:`\beta_e`.
    supply_pressure_pa : float
        :math:`p_s`.
    rated_pressure_drop_pa : float
        :math:`\Delta p_r`.
    rated_flow_m3_per_s : float
        :math:`Q_r`.
    max_voltage_v : float
        :math:`u_{max}`.
    sin_gamma : float
        :math:`\sin\gamma`, in [0, 1).
    rope_ea_n : float
        Rope axial stiffness EA.
    rope_free_length_m : float
        :math:`L_0`, free rope length at sample 0.
    stroke_m : float
        Cylinder stroke (position 0 is mid-stroke).
    gravity_mps2 : float
        :math:`g`.
    nominal_drum_radius_m : float
        Drum radius the encoders assume.

    Every field carries its SI unit, description and rule in its dataclass metadata
    (``unit``, ``description``, ``rule`` of :data:`DESIGN_RULES`): the one table of the design
    keys, which the nodes' ``design.<key>`` parameters
    (:data:`hoist_observers.design_params.DESIGN_KEYS`) are read from.
    """

    piston_area_m2: float = field(metadata=_key('m^2', 'A_p, piston area (Table 2)'))
    moving_mass_kg: float = field(
        metadata=_key('kg', 'm_i, moving mass of cylinder and head sheave (Table 2)'))
    damping_n_s_per_m: float = field(metadata=_key('N s/m', 'B_p, viscous damping (Table 2)'))
    leakage_m3_per_s_pa: float = field(
        metadata=_key('m^3/(s Pa)', 'C_tl, total leakage coefficient (Table 2)', 'nonnegative'))
    total_volume_m3: float = field(metadata=_key('m^3', 'V_t, total chamber volume (Table 2)'))
    bulk_modulus_pa: float = field(metadata=_key('Pa', 'beta_e, effective bulk modulus (Table 2)'))
    supply_pressure_pa: float = field(metadata=_key('Pa', 'p_s, supply pressure (Table 2)'))
    rated_pressure_drop_pa: float = field(
        metadata=_key('Pa', 'Delta p_r, rated valve pressure drop (Table 2)'))
    rated_flow_m3_per_s: float = field(metadata=_key('m^3/s', 'Q_r, rated valve flow (Table 2)'))
    max_voltage_v: float = field(metadata=_key('V', 'u_max, valve voltage limit (Table 2)'))
    sin_gamma: float = field(
        metadata=_key('1', 'sin(gamma_i), rope angle at the head sheave', 'unit_interval'))
    rope_ea_n: float = field(metadata=_key('N', 'EA of the rope (stiffness k_f = EA / L)'))
    rope_free_length_m: float = field(
        metadata=_key('m', 'L, free rope length the design model assumes'))
    stroke_m: float = field(metadata=_key('m', 'cylinder stroke'))
    gravity_mps2: float = field(metadata=_key('m/s^2', 'g, gravitational acceleration'))
    nominal_drum_radius_m: float = field(
        metadata=_key('m', 'nominal drum radius (encoder to rope length)'))

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f'design parameter {f.name!r} must be a finite number '
                                 f'(got {value!r})')
            object.__setattr__(self, f.name, float(value))
            test, text = DESIGN_RULES[f.metadata['rule']]
            if not test(value):
                raise ValueError(f'design parameter {f.name!r} must be {text} (got {value})')

    @classmethod
    def from_scenario_dict(cls, d: Mapping[str, float]) -> 'DesignModel':
        """Build the model from ``scenario.design`` (keys as the field names).

        Raises
        ------
        ValueError
            If a key is missing or unknown, or a value breaks its rule.
        """
        names = [f.name for f in fields(cls)]
        missing = [n for n in names if n not in d]
        unknown = [k for k in d if k not in names]
        if missing:
            raise ValueError(f'design parameters missing: {", ".join(missing)}')
        if unknown:
            raise ValueError(f'unknown design parameters: {", ".join(unknown)}')
        return cls(**{n: d[n] for n in names})

    # --- coefficients of (8) ----------------------------------------------------------------
    @property
    def theta1(self) -> float:
        r""":math:`\theta_{i1} = A_p / m_i`, m^2/kg."""
        return self.piston_area_m2 / self.moving_mass_kg                # (8), below

    @property
    def theta2(self) -> float:
        r""":math:`\theta_{i2} = B_p / m_i`, 1/s."""
        return self.damping_n_s_per_m / self.moving_mass_kg             # (8), below

    @property
    def theta3(self) -> float:
        r""":math:`\theta_{i3} = (1 + \sin\gamma) / m_i`, 1/kg (NOTES: not 1/m_i)."""
        return (1.0 + self.sin_gamma) / self.moving_mass_kg             # (4), departs from (8)

    @property
    def theta4(self) -> float:
        r""":math:`\theta_{i4} = 4 A_p \beta_e / V_t`, Pa/m."""
        return 4.0 * self.piston_area_m2 * self.bulk_modulus_pa / self.total_volume_m3

    @property
    def theta5(self) -> float:
        r""":math:`\theta_{i5} = 4 C_{tl} \beta_e / V_t`, 1/s."""
        return 4.0 * self.leakage_m3_per_s_pa * self.bulk_modulus_pa / self.total_volume_m3

    @property
    def theta6(self) -> float:
        r""":math:`\theta_{i6} = 4 \beta_e / V_t`, Pa/m^3."""
        return 4.0 * self.bulk_modulus_pa / self.total_volume_m3

    @property
    def theta0(self) -> float:
        r""":math:`\theta_i` at the free length :math:`L_0` (sample 0), N/m."""
        return self.rope_ea_n / self.rope_free_length_m * (1.0 + self.sin_gamma)

    def as_array(self) -> np.ndarray:
        """Return the parameters and coefficients as the vector the kernels read (``D_*``)."""
        p = np.zeros(N_DESIGN)
        p[D_AP] = self.piston_area_m2
        p[D_M] = self.moving_mass_kg
        p[D_BP] = self.damping_n_s_per_m
        p[D_CTL] = self.leakage_m3_per_s_pa
        p[D_VT] = self.total_volume_m3
        p[D_BETA] = self.bulk_modulus_pa
        p[D_PS] = self.supply_pressure_pa
        p[D_DPR] = self.rated_pressure_drop_pa
        p[D_QR] = self.rated_flow_m3_per_s
        p[D_UMAX] = self.max_voltage_v
        p[D_SING] = self.sin_gamma
        p[D_EA] = self.rope_ea_n
        p[D_L0] = self.rope_free_length_m
        p[D_STROKE] = self.stroke_m
        p[D_G] = self.gravity_mps2
        p[D_RDRUM] = self.nominal_drum_radius_m
        p[D_TH1] = self.theta1
        p[D_TH2] = self.theta2
        p[D_TH3] = self.theta3
        p[D_TH4] = self.theta4
        p[D_TH5] = self.theta5
        p[D_TH6] = self.theta6
        return p

    # --- measurement-dependent terms (the kernels below, called from Python) --------------
    def theta(self, y: np.ndarray) -> np.ndarray:
        r"""Return :math:`\theta_1, \theta_2` (N/m) for measurement ``y``."""
        p = self.as_array()
        y = _as_y(y)
        return np.array([theta_i(p, y, 0), theta_i(p, y, 1)])

    def sheave_velocity(self, y: np.ndarray) -> np.ndarray:
        r"""Return the design head-sheave velocities :math:`\dot x_{pf1}, \dot x_{pf2}` (m/s)."""
        p = self.as_array()
        y = _as_y(y)
        return np.array([sheave_velocity_i(p, y, 0), sheave_velocity_i(p, y, 1)])

    def flow_to_voltage(self, q_m3_per_s: float, p_load_pa: float) -> float:
        """Return the valve voltage (7) for flow ``Q_L`` at load pressure ``P_L`` (unclamped)."""
        return flow_to_voltage(self.as_array(), float(q_m3_per_s), float(p_load_pa))

    def voltage_to_flow(self, u_v: float, p_load_pa: float) -> float:
        """Return the load flow of voltage ``u`` at load pressure ``P_L``, the inverse of (7)."""
        return voltage_to_flow(self.as_array(), float(u_v), float(p_load_pa))


def _as_y(y: np.ndarray) -> np.ndarray:
    y = np.asarray(y, dtype=np.float64)
    if y.shape != (N_Y,):
        raise ValueError(f'measurement must have shape ({N_Y},) in RIG_MEASUREMENT order, '
                         f'got {y.shape}')
    return y


@nb.njit(cache=True, inline='always')
def theta_i(p: np.ndarray, y: np.ndarray, i: int) -> float:
    r"""Return :math:`\theta_i = EA (1 + \sin\gamma) / (L_0 - s_{di})` from measurement ``y``."""
    s_d = y[Y_SD1] if i == 0 else y[Y_SD2]
    length = p[D_L0] - s_d                                # free rope length L_i
    if length < 0.05 * p[D_L0]:
        length = 0.05 * p[D_L0]                           # guard: never divide by ~0
    return p[D_EA] / length * (1.0 + p[D_SING])           # (8) theta_i = k_i (1 + sin gamma)


@nb.njit(cache=True, inline='always')
def sheave_velocity_i(p: np.ndarray, y: np.ndarray, i: int) -> float:
    r"""Return :math:`\dot x_{pfi} = -(v_{di} - \bar v_d) / (1 + \sin\gamma)`."""
    v_mean = 0.5 * (y[Y_VD1] + y[Y_VD2])
    v_d = y[Y_VD1] if i == 0 else y[Y_VD2]
    return -(v_d - v_mean) / (1.0 + p[D_SING])            # design xdot_pf,i (NOTES: x_fpi)


@nb.njit(cache=True, inline='always')
def theta_rate_i(p: np.ndarray, y: np.ndarray, i: int) -> float:
    r"""Return :math:`\dot\theta_i = \theta_i v_{di} / L_i` (winding in shortens the rope)."""
    s_d = y[Y_SD1] if i == 0 else y[Y_SD2]
    v_d = y[Y_VD1] if i == 0 else y[Y_VD2]
    length = p[D_L0] - s_d
    if length < 0.05 * p[D_L0]:
        length = 0.05 * p[D_L0]
    return p[D_EA] * (1.0 + p[D_SING]) * v_d / (length * length)


@nb.njit(cache=True, inline='always')
def flow_to_voltage(p: np.ndarray, q: float, p_load: float) -> float:
    r"""Return :math:`u = \sqrt{\Delta p_r / (p_s - \mathrm{sign}(Q) P_L)}\, u_{max} Q / Q_r` (7).

    The drop :math:`p_s - \mathrm{sign}(Q) P_L` is floored at ``MIN_DROP_SHARE * p_s`` so that
    the map stays finite when the load pressure reaches the supply (departure: (7) is singular
    there); the result is not clamped.
    """
    sgn = 1.0 if q >= 0.0 else -1.0
    drop = p[D_PS] - sgn * p_load
    if drop < MIN_DROP_SHARE * p[D_PS]:
        drop = MIN_DROP_SHARE * p[D_PS]
    return math.sqrt(p[D_DPR] / drop) * p[D_UMAX] * q / p[D_QR]      # (7)


@nb.njit(cache=True, inline='always')
def voltage_to_flow(p: np.ndarray, u: float, p_load: float) -> float:
    r"""Return :math:`Q_L = u\, Q_r / u_{max} \sqrt{(p_s - \mathrm{sign}(u) P_L)/\Delta p_r}`."""
    sgn = 1.0 if u >= 0.0 else -1.0
    drop = p[D_PS] - sgn * p_load
    if drop < MIN_DROP_SHARE * p[D_PS]:
        drop = MIN_DROP_SHARE * p[D_PS]
    return u * p[D_QR] / p[D_UMAX] * math.sqrt(drop / p[D_DPR])      # (7) inverted


# --- a simulation of the design model itself (tests, gain procedure) ------------------------
# plant state: per cylinder i the block [F, v, P, x_p, x_v, dx_v/dt] at 6 i, the drum rope
# positions at 12, 13; then (not integrated) the sample counter, the measured (filtered)
# velocities and the previous measured positions
N_PLANT_ODE = 14
X_K, X_VM1, X_VM2, X_XM1, X_XM2 = 14, 15, 16, 17, 18
N_PLANT = 19
# plant parameters after the design vector
Q_WV, Q_ZV, Q_DT, Q_NSUB, Q_VF = 0, 1, 2, 3, 4          # spool w (rad/s), zeta, T, substeps,
Q_DL, Q_DH, Q_VD = 5, 7, 9                              # velocity-filter gain; inputs (pairs)
N_PLANT_P = 11
#: Truth signals of the design plant, in truth_buffer order.
PLANT_TRUTH = ('tension_1', 'tension_2', 'delta_1', 'delta_2', 'd_h1', 'd_h2')


@nb.njit(cache=True)
def _plant_rhs(x: np.ndarray, p: np.ndarray, q: np.ndarray, u: np.ndarray,
               dx: np.ndarray) -> None:
    v_mean = 0.5 * (q[Q_VD] + q[Q_VD + 1])
    w_v = q[Q_WV]
    for i in range(2):
        j = 6 * i
        f, v, p_l, x_v, x_vd = x[j], x[j + 1], x[j + 2], x[j + 4], x[j + 5]
        theta = p[D_EA] / (p[D_L0] - x[12 + i]) * (1.0 + p[D_SING])
        x_pf_dot = -(q[Q_VD + i] - v_mean) / (1.0 + p[D_SING])
        if w_v > 0.0:
            flow = voltage_to_flow(p, x_v, p_l)                 # (6) through the spool
            dx[j + 4] = x_vd                                    # second-order spool
            dx[j + 5] = w_v * w_v * (u[i] - x_v) - 2.0 * q[Q_ZV] * w_v * x_vd
        else:
            flow = voltage_to_flow(p, u[i], p_l)
            dx[j + 4] = 0.0
            dx[j + 5] = 0.0
        dx[j] = theta * v - theta * x_pf_dot + q[Q_DL + i]                       # (8) row 1
        dx[j + 1] = p[D_TH1] * p_l - p[D_TH2] * v - p[D_TH3] * f + q[Q_DH + i]  # (8) row 2
        dx[j + 2] = -p[D_TH4] * v - p[D_TH5] * p_l + p[D_TH6] * flow           # (8) row 3
        dx[j + 3] = v
        dx[12 + i] = q[Q_VD + i]


@nb.njit(cache=True)
def _plant_measure(x: np.ndarray, p: np.ndarray, q: np.ndarray, y: np.ndarray,
                   truth: np.ndarray) -> None:
    ps = p[D_PS]
    y[Y_F1] = x[0]
    y[Y_F2] = x[6]
    y[Y_XP1] = x[3]
    y[Y_XP2] = x[9]
    y[Y_V1] = x[X_VM1]
    y[Y_V2] = x[X_VM2]
    y[Y_PL1] = x[2]
    y[Y_PL2] = x[8]
    y[Y_PA1] = 0.5 * (ps + x[2])
    y[Y_PB1] = 0.5 * (ps - x[2])
    y[Y_PA2] = 0.5 * (ps + x[8])
    y[Y_PB2] = 0.5 * (ps - x[8])
    y[Y_SD1] = x[12]
    y[Y_SD2] = x[13]
    y[Y_VD1] = q[Q_VD]
    y[Y_VD2] = q[Q_VD + 1]
    y[Y_VREF] = 0.5 * (q[Q_VD] + q[Q_VD + 1])
    y[Y_PHASE] = 0.0
    y[Y_K] = x[X_K]
    truth[0] = x[0]
    truth[1] = x[6]
    truth[2] = q[Q_DL]
    truth[3] = q[Q_DL + 1]
    truth[4] = q[Q_DH]
    truth[5] = q[Q_DH + 1]


@nb.njit(cache=True)
def design_plant_kernel(state: np.ndarray, params: np.ndarray, noise_row: np.ndarray,
                        u_v: np.ndarray, y_out: np.ndarray, truth_out: np.ndarray) -> None:
    """Advance the design-model plant by one sample (the rig kernel's signature).

    RK4 with substeps; ``u_v`` held; ``noise_row`` unused (the plant is noise-free). The
    measured velocity is the exact one, or with ``Q_VF`` > 0 the rig's filtered backward
    difference of the position.
    """
    p = params[:N_DESIGN]
    q = params[N_DESIGN:]
    n_sub = int(q[Q_NSUB])
    h = q[Q_DT] / n_sub
    u = np.empty(2)
    for i in range(2):
        u[i] = min(max(u_v[i], -p[D_UMAX]), p[D_UMAX])
    x = state
    k1 = np.empty(N_PLANT_ODE)
    k2 = np.empty(N_PLANT_ODE)
    k3 = np.empty(N_PLANT_ODE)
    k4 = np.empty(N_PLANT_ODE)
    xs = state.copy()
    for _ in range(n_sub):
        _plant_rhs(x, p, q, u, k1)
        for n in range(N_PLANT_ODE):
            xs[n] = x[n] + 0.5 * h * k1[n]
        _plant_rhs(xs, p, q, u, k2)
        for n in range(N_PLANT_ODE):
            xs[n] = x[n] + 0.5 * h * k2[n]
        _plant_rhs(xs, p, q, u, k3)
        for n in range(N_PLANT_ODE):
            xs[n] = x[n] + h * k3[n]
        _plant_rhs(xs, p, q, u, k4)
        for n in range(N_PLANT_ODE):
            x[n] += h / 6.0 * (k1[n] + 2.0 * k2[n] + 2.0 * k3[n] + k4[n])
    x[X_K] += 1.0
    for i in range(2):
        if q[Q_VF] > 0.0:
            raw = (x[6 * i + 3] - x[X_XM1 + i]) / q[Q_DT]
            x[X_VM1 + i] += q[Q_VF] * (raw - x[X_VM1 + i])
        else:
            x[X_VM1 + i] = x[6 * i + 1]
        x[X_XM1 + i] = x[6 * i + 3]
    _plant_measure(x, p, q, y_out, truth_out)


class DesignPlant:
    """The design model (8) of both cylinders as a plant, with injected disturbances.

    It is the model the observers and controllers are designed on, not the rig: the tests use
    it to check that the observers converge without bias, and the gain procedure
    (``hoist_control.gains``) to find the stable gains. It offers the rig model's interface
    (``reset``, ``step``, ``state``, ``params``, ``noise``, ``truth_buffer``, ``n_steps``,
    ``dt_s`` and :func:`design_plant_kernel` as the step kernel), so the offline runner can
    close the loop around it. Measurements are in RIG_MEASUREMENT order, noise-free, with the
    chamber pressures split symmetrically about :math:`p_s/2`.

    Parameters
    ----------
    design : DesignModel
        The model.
    dt_s : float
        Sample period, s.
    valve_bandwidth_hz : float
        Natural frequency of a second-order spool (0: the valve follows the voltage at once).
    valve_damping : float
        Damping ratio of the spool.
    velocity_filter_hz : float
        Cut-off of the rig-side filter of the velocity derived from the position (0: exact
        velocity).
    n_sub : int
        RK4 substeps per sample.
    n_steps : int
        Samples of a run (for the offline runner).
    tension_n : float
        Initial tension of both ropes (static equilibrium with :math:`d_h = -g`).
    """

    def __init__(self, design: DesignModel, dt_s: float = 1e-3, valve_bandwidth_hz: float = 0.0,
                 valve_damping: float = 0.7, velocity_filter_hz: float = 0.0, n_sub: int = 10,
                 n_steps: int = 1000, tension_n: float = 1000.0) -> None:
        self.design = design
        self.dt_s = float(dt_s)
        self.n_steps = int(n_steps)
        self.tension_n = float(tension_n)
        q = np.zeros(N_PLANT_P)
        q[Q_WV] = 2.0 * math.pi * valve_bandwidth_hz
        q[Q_ZV] = valve_damping
        q[Q_DT] = self.dt_s
        q[Q_NSUB] = n_sub
        q[Q_VF] = 0.0 if velocity_filter_hz <= 0.0 else \
            1.0 - math.exp(-2.0 * math.pi * velocity_filter_hz * self.dt_s)
        q[Q_DH:Q_DH + 2] = -design.gravity_mps2
        self.params = np.concatenate([design.as_array(), q])
        self.state = np.zeros(N_PLANT)
        self.noise = np.zeros((self.n_steps + 1, 0))
        self.truth_buffer = np.zeros(len(PLANT_TRUTH))
        self.truth_names = PLANT_TRUTH
        self._y = np.zeros(N_Y)

    def set_disturbance(self, delta: np.ndarray = (0.0, 0.0), d_h: np.ndarray = None,
                        v_d: np.ndarray = (0.0, 0.0)) -> None:
        r"""Set the disturbances held from now on.

        :math:`\Delta_i` in N/s, :math:`d_{hi}` in m/s^2 (default :math:`-g`), drum speeds in m/s.
        """
        q = self.params[N_DESIGN:]
        q[Q_DL:Q_DL + 2] = delta
        q[Q_DH:Q_DH + 2] = (-self.design.gravity_mps2,) * 2 if d_h is None else d_h
        q[Q_VD:Q_VD + 2] = v_d

    def reset(self) -> np.ndarray:
        """Start at rest with both tensions at ``tension_n`` in static equilibrium; return y[0].

        The load pressures are the static ones for the current :math:`d_h`.
        """
        q = self.params[N_DESIGN:]
        x = self.state
        x[:] = 0.0
        for i in range(2):
            x[6 * i] = self.tension_n
            x[6 * i + 2] = (self.design.theta3 * self.tension_n - q[Q_DH + i]) \
                / self.design.theta1
        _plant_measure(x, self.params[:N_DESIGN], q, self._y, self.truth_buffer)
        return self._y.copy()

    def step(self, u_v: np.ndarray) -> np.ndarray:
        """Apply ``u_v`` (V) over one sample; return the next measurement."""
        design_plant_kernel(self.state, self.params, self.noise[0],
                            np.asarray(u_v, dtype=np.float64), self._y, self.truth_buffer)
        return self._y.copy()

    def measure(self) -> np.ndarray:
        """Return the measurement of the current state."""
        _plant_measure(self.state, self.params[:N_DESIGN], self.params[N_DESIGN:], self._y,
                       self.truth_buffer)
        return self._y.copy()

    def truth(self) -> dict:
        """Return the true tensions and injected disturbances of the current sample."""
        return dict(zip(PLANT_TRUTH, self.truth_buffer.tolist()))
