"""Gains of the six controllers and the stability conditions after (19).

The paper's backstepping gains :math:`k_{i1} = 3000, k_{i2} = 1000, k_{i3} = 1200` (1/s) are
not stable in the 1 ms loop (``docs/controllers.md``, section *Gains*): the closed loop they
ask for has poles near 1000-3000 rad/s, beyond what a 1 kHz sampled loop with a servo-valve
lag can hold. ``Gains()`` is the one gain set shared by BC, TDO-BC, CDO-BC and MDOBC, found
by the procedure of :func:`stable_gain_scale`: the paper's gains times the largest common scale
(0.1411) for which BC on the design model (8) in the 1 ms loop, with the scenario's valve
dynamics (80 Hz, damping 0.7) and velocity filter (50 Hz), is stable at both ends of the rope,
then halved (a margin of 2 on the common scale): k_i1 = 211.7, k_i2 = 70.6, k_i3 = 84.7 1/s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Optional, Tuple

import numpy as np

#: The paper's backstepping gains (Section 4.2), 1/s.
PAPER_K = (3000.0, 1000.0, 1200.0)

#: Margin divided into the largest stable common scale.
GAIN_MARGIN = 2.0

#: Result of :func:`stable_gain_scale` for the default scenario (see docs/controllers.md);
#: the test suite re-runs the procedure and checks it.
STABLE_SCALE_LIMIT = 0.14113000256571137

#: The common scale of the paper's gains the controllers use.
DEFAULT_SCALE = STABLE_SCALE_LIMIT / GAIN_MARGIN


class GainError(ValueError):
    """A gain set breaks a rule or a stability condition (the message names it)."""


def _pair(name: str, value) -> Tuple[float, float]:
    if isinstance(value, (int, float)):
        value = (value, value)
    vals = tuple(float(v) for v in value)
    if len(vals) != 2:
        raise GainError(f'gain {name} must have 2 elements, one per cylinder (got {len(vals)})')
    for i, v in enumerate(vals):
        if not math.isfinite(v):
            raise GainError(f'gain {name}[{i}] must be finite (got {v})')
    return vals


@dataclass(frozen=True)
class Gains:
    r"""Gains of every controller (one set; each controller reads the ones it uses).

    Parameters
    ----------
    k1, k2, k3 : tuple of float
        Backstepping gains :math:`k_{i1}, k_{i2}, k_{i3}` per cylinder, 1/s (> 0).
    kp_v_per_n : float
        PI proportional gain :math:`K_p`, V/N (the paper's 0.012).
    ki_v_per_n_s : float
        PI integral gain :math:`K_I`, V/(N s) (the paper's 0.05, read as a gain on the time
        integral of the error; as a gain on the raw sample sum it would be 50 V/(N s) and the
        loop unstable, see docs/controllers.md).
    centring_rate_per_s : float
        :math:`\omega_c`, rate of the common-mode centring loop, 1/s (> 0): the cylinders'
        mean position returns to mid-stroke with the time constant :math:`1/\omega_c`.
    accel_filter_s : float
        Time constant of the first-order filter on the difference quotient of the head-sheave
        velocity (the only derivative not taken analytically), s (> 0).
    lambda_s : tuple of float
        TDO :math:`\lambda_i`, s; only for the condition :math:`1/\lambda_i > 1/(4 k_{i1})`.
    cdo_gain_matrix : tuple
        CDO :math:`\mathbf A`, 1/s; only for the condition :math:`k_{dii} > 1/(4 k_{i2})`.
    """

    k1: Tuple[float, float] = (PAPER_K[0] * DEFAULT_SCALE,) * 2
    k2: Tuple[float, float] = (PAPER_K[1] * DEFAULT_SCALE,) * 2
    k3: Tuple[float, float] = (PAPER_K[2] * DEFAULT_SCALE,) * 2
    kp_v_per_n: float = 0.012
    ki_v_per_n_s: float = 0.05
    centring_rate_per_s: float = 0.5
    accel_filter_s: float = 0.01
    lambda_s: Tuple[float, float] = (0.1, 0.1)
    cdo_gain_matrix: Tuple[Tuple[float, float], Tuple[float, float]] = (
        (20.0, 0.1), (0.1, 20.0))

    def __post_init__(self) -> None:
        for name in ('k1', 'k2', 'k3', 'lambda_s'):
            object.__setattr__(self, name, _pair(name, getattr(self, name)))
        for name in ('kp_v_per_n', 'ki_v_per_n_s', 'centring_rate_per_s', 'accel_filter_s'):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise GainError(f'gain {name} must be a finite number (got {v!r})')
            object.__setattr__(self, name, float(v))
        for name in ('kp_v_per_n', 'ki_v_per_n_s'):
            if getattr(self, name) < 0.0:
                raise GainError(f'gain {name} must be >= 0 (got {getattr(self, name)})')
        for name in ('centring_rate_per_s', 'accel_filter_s'):
            if getattr(self, name) <= 0.0:
                raise GainError(f'gain {name} must be > 0 (got {getattr(self, name)})')
        a = np.asarray(self.cdo_gain_matrix, dtype=np.float64)
        if a.size != 4 or not np.all(np.isfinite(a)):
            raise GainError(f'gain cdo_gain_matrix must be a finite 2x2 matrix '
                            f'(got {self.cdo_gain_matrix!r})')
        a = a.reshape(2, 2)
        object.__setattr__(self, 'cdo_gain_matrix', tuple(tuple(float(v) for v in r) for r in a))

    def scaled(self, scale: float) -> 'Gains':
        """Return these gains with the paper's backstepping gains times ``scale``."""
        return replace(self, k1=(PAPER_K[0] * scale,) * 2, k2=(PAPER_K[1] * scale,) * 2,
                       k3=(PAPER_K[2] * scale,) * 2)


def paper_gains() -> Gains:
    """Return the paper's gains of Section 4.2 (unstable in the 1 ms loop, see module doc)."""
    return Gains().scaled(1.0)


def check_stability_conditions(g: Gains) -> None:
    r"""Check the conditions after (19); raise :class:`GainError` naming the broken one.

    With the weights of docs/controllers.md the conditions keep the paper's form:
    :math:`k_{ij} > 0`; :math:`k_{dii} > 1/(4 k_{i2})` and, because :math:`k_{d12} \ne -k_{d21}`
    in the experiment (NOTES), the same for the smallest eigenvalue of the symmetric part of
    :math:`\mathbf A`, which is what the cross term :math:`\tilde d^T \mathbf A \tilde d` needs;
    :math:`1/\lambda_i > 1/(4 k_{i1})`.
    """
    for name in ('k1', 'k2', 'k3'):
        for i, v in enumerate(getattr(g, name)):
            if not v > 0.0:
                raise GainError(f'stability condition k_{i + 1}{name[1]} > 0 broken '
                                f'({name}[{i}] = {v})')
    a = np.array(g.cdo_gain_matrix)
    sym_min = float(np.linalg.eigvalsh(0.5 * (a + a.T)).min())
    for i in range(2):
        bound = 1.0 / (4.0 * g.k2[i])
        if not a[i, i] > bound:
            raise GainError(f'stability condition k_d{i + 1}{i + 1} > 1/(4 k_{i + 1}2) broken '
                            f'({a[i, i]} <= {bound})')
    for i in range(2):
        bound = 1.0 / (4.0 * g.k2[i])
        if not sym_min > bound:
            raise GainError(f'stability condition lambda_min((A + A^T)/2) > 1/(4 k_{i + 1}2) '
                            f'broken ({sym_min} <= {bound})')
    for i in range(2):
        lam = g.lambda_s[i]
        if not lam > 0.0:
            raise GainError(f'stability condition lambda_{i + 1} > 0 broken ({lam})')
        if not 1.0 / lam > 1.0 / (4.0 * g.k1[i]):
            raise GainError(f'stability condition 1/lambda_{i + 1} > 1/(4 k_{i + 1}1) broken '
                            f'({1.0 / lam} <= {1.0 / (4.0 * g.k1[i])})')


def bc_is_stable(design, scale: float, valve_bandwidth_hz: float, valve_damping: float,
                 velocity_filter_hz: float, dt_s: float = 1e-3, rope_wound_m: float = 0.0,
                 loop_gain: float = 1.0, n_steps: int = 1500,
                 initial_difference_n: float = 10.0) -> bool:
    """Return whether BC with the paper's gains times ``scale`` is stable on the design model.

    The design model (8) of both cylinders (:class:`~hoist_observers.design_model.DesignPlant`)
    with a second-order spool and the rig-side velocity filter, sampled and held at ``dt_s``,
    starts at rest with a tension difference ``initial_difference_n`` and ``rope_wound_m`` of
    rope wound in (shorter rope, stiffer loop). The controller's voltages are multiplied by
    ``loop_gain`` before the valves (a gain perturbation at the plant input: stable with
    ``loop_gain = 2`` means a gain margin of at least 6 dB). Stable means: every sample finite
    and the difference over the last third of ``n_steps`` below 5 % of the initial one.
    """
    from hoist_control.controllers import make_controller
    from hoist_observers.design_model import DesignPlant

    plant = DesignPlant(design, dt_s, valve_bandwidth_hz, valve_damping, velocity_filter_hz)
    plant.reset()
    plant.state[12:14] = rope_wound_m
    plant.state[0] += initial_difference_n
    y = plant.measure()
    ctrl = make_controller('bc', design, Gains().scaled(scale), dt_s)
    zero = np.zeros(2)
    tail = 0.0
    for k in range(n_steps):
        y = plant.step(loop_gain * ctrl.update(y, zero, zero))
        diff = y[0] - y[1]
        if not math.isfinite(diff) or abs(diff) > 1e4:
            return False
        if k >= 2 * n_steps // 3:
            tail = max(tail, abs(diff))
    return tail < 0.05 * initial_difference_n


def stable_gain_scale(design, valve_bandwidth_hz: float, valve_damping: float,
                      velocity_filter_hz: float, dt_s: float = 1e-3,
                      rope_wound_m: Tuple[float, ...] = (0.0,), loop_gain: float = 1.0,
                      grid: Optional[np.ndarray] = None) -> float:
    """Return the largest common scale of the paper's gains for which BC is stable.

    The procedure of docs/controllers.md: on a geometric grid of scales from 1 (the paper's
    gains) down to 0.005, the first scale (from the top) at which :func:`bc_is_stable` holds
    (with the voltages times ``loop_gain``) for every rope length in ``rope_wound_m`` and for
    the next two grid scales below it. Returns 0.0 if no such scale is found.
    """
    grid = np.geomspace(1.0, 0.005, 47) if grid is None else np.asarray(grid)

    def ok(s: float) -> bool:
        return all(bc_is_stable(design, s, valve_bandwidth_hz, valve_damping,
                                velocity_filter_hz, dt_s, w, loop_gain) for w in rope_wound_m)

    for j, s in enumerate(grid):
        if ok(s) and all(ok(t) for t in grid[j + 1:j + 3]):
            return float(s)
    return 0.0
