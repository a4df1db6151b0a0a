r"""Six-stage hoisting velocity profile (the paper's Figure 4, which is lost).

Stages: idle, hoist (accelerate, constant speed, decelerate), stop, lower (accelerate,
constant speed, decelerate), idle. Each acceleration stage is a raised cosine of duration
:math:`T_a`, so velocity *and* acceleration are continuous (a drive's jerk-limited ramp):

.. math::

    v(\tau) = \tfrac{V}{2}\,(1 - \cos(\pi \tau / T_a)), \quad 0 \le \tau \le T_a,

with peak acceleration :math:`a = \pi V / (2 T_a)`; each ramp covers :math:`V T_a / 2`, so
the constant-speed stage lasts :math:`(H - V T_a) / V`. Up is positive. If the height is too
short for the ramps (:math:`H < V T_a`), the peak speed is lowered to :math:`H / T_a` and the
constant-speed stage vanishes.

The same arithmetic is compiled (:func:`profile_velocity`, :func:`profile_phase`) for the rig
kernel, so the drums and :class:`HoistProfile` agree to the last bit.
"""

from __future__ import annotations

import math
from typing import List, Tuple

import numba
import numpy as np

from hoist_msgs_py.contract import HoistPhase

from hoist_msgs_py.scenario import ProfileParams

__all__ = ['HoistProfile', 'profile_velocity', 'profile_phase', 'profile_pack',
           'N_PROFILE']

#: Length of the packed profile parameter vector.
N_PROFILE = 6
_IDLE0, _H, _V, _TA, _STOP, _IDLE1 = range(N_PROFILE)


def profile_pack(p: ProfileParams) -> np.ndarray:
    """Pack profile parameters into the float64 vector the compiled functions read."""
    return np.array([p.idle_start_s, p.hoist_height_m, p.peak_speed_mps, p.accel_time_s,
                     p.stop_s, p.idle_end_s], dtype=np.float64)


@numba.njit(cache=True, error_model='numpy')
def _travel_velocity(tau: float, v: float, ta: float, tc: float) -> float:
    """Speed magnitude ``tau`` seconds into one travel (accelerate, cruise, decelerate)."""
    if tau <= 0.0:
        return 0.0
    if tau < ta:
        return 0.5 * v * (1.0 - math.cos(math.pi * tau / ta))
    if tau <= ta + tc:
        return v
    tau2 = tau - ta - tc
    if tau2 < ta:
        return 0.5 * v * (1.0 + math.cos(math.pi * tau2 / ta))
    return 0.0


@numba.njit(cache=True, error_model='numpy')
def profile_velocity(t_s: float, prof: np.ndarray) -> float:
    """Return the hoisting velocity reference (m/s, up positive) at time ``t_s``.

    Parameters
    ----------
    t_s : float
        Time since the start of the profile.
    prof : numpy.ndarray
        Packed parameters (:func:`profile_pack`).
    """
    ta = prof[_TA]
    v = min(prof[_V], prof[_H] / ta)
    tc = (prof[_H] - v * ta) / v
    travel = 2.0 * ta + tc
    t_hoist = prof[_IDLE0]
    t_lower = t_hoist + travel + prof[_STOP]
    if t_s < t_lower:
        return _travel_velocity(t_s - t_hoist, v, ta, tc)
    return -_travel_velocity(t_s - t_lower, v, ta, tc)


@numba.njit(cache=True, error_model='numpy')
def profile_phase(t_s: float, prof: np.ndarray) -> int:
    """Return the :class:`HoistPhase` code at ``t_s`` (0 idle, 1 hoist, 2 stop, 3 lower)."""
    ta = prof[_TA]
    v = min(prof[_V], prof[_H] / ta)
    travel = 2.0 * ta + (prof[_H] - v * ta) / v
    t1 = prof[_IDLE0]
    t2 = t1 + travel
    t3 = t2 + prof[_STOP]
    t4 = t3 + travel
    if t_s < t1:
        return 0
    if t_s < t2:
        return 1
    if t_s < t3:
        return 2
    if t_s < t4:
        return 3
    return 0


class HoistProfile:
    """The six-stage hoisting velocity profile.

    Parameters
    ----------
    params : ProfileParams
        Stage durations, height and peak speed (validated by the scenario loader).
    """

    def __init__(self, params: ProfileParams) -> None:
        self.params = params
        self._packed = profile_pack(params)
        p = params
        #: Speed of the constant-speed stage (peak_speed_mps unless the height is too short).
        self.peak_speed_mps = min(p.peak_speed_mps, p.hoist_height_m / p.accel_time_s)
        v = self.peak_speed_mps
        self.constant_speed_s = (p.hoist_height_m - v * p.accel_time_s) / v
        self.travel_s = 2.0 * p.accel_time_s + self.constant_speed_s
        #: Peak acceleration of the raised-cosine ramps, m/s^2.
        self.peak_acceleration_mps2 = math.pi * v / (2.0 * p.accel_time_s)

    @property
    def packed(self) -> np.ndarray:
        """The float64 parameter vector of the compiled profile functions (a copy)."""
        return self._packed.copy()

    @property
    def duration_s(self) -> float:
        """Total duration of the six stages, seconds."""
        p = self.params
        return p.idle_start_s + 2.0 * self.travel_s + p.stop_s + p.idle_end_s

    def n_steps(self, dt_s: float) -> int:
        """Return the number of samples (steps) that cover the profile at period ``dt_s``."""
        return int(math.ceil(self.duration_s / dt_s - 1e-9))

    def velocity_mps(self, t_s: float) -> float:
        """Return the velocity reference at ``t_s`` (0 outside the profile)."""
        return float(profile_velocity(float(t_s), self._packed))

    def phase(self, t_s: float) -> HoistPhase:
        """Return the hoisting phase at ``t_s``."""
        return HoistPhase(int(profile_phase(float(t_s), self._packed)))

    def position_m(self, t_s: float) -> float:
        """Return the reference height above the start (integral of the velocity)."""
        p = self.params
        v, ta, tc = self.peak_speed_mps, p.accel_time_s, self.constant_speed_s

        def travelled(tau: float) -> float:
            if tau <= 0.0:
                return 0.0
            if tau < ta:
                return 0.5 * v * (tau - ta / math.pi * math.sin(math.pi * tau / ta))
            if tau <= ta + tc:
                return 0.5 * v * ta + v * (tau - ta)
            tau2 = min(tau - ta - tc, ta)
            return 0.5 * v * ta + v * tc + 0.5 * v * (tau2 + ta / math.pi
                                                      * math.sin(math.pi * tau2 / ta))

        t_lower = p.idle_start_s + self.travel_s + p.stop_s
        return travelled(t_s - p.idle_start_s) - travelled(t_s - t_lower)

    def phase_intervals(self) -> List[Tuple[HoistPhase, float, float]]:
        """Return ``(phase, t_start_s, t_end_s)`` for the six stages, in order."""
        p = self.params
        t1 = p.idle_start_s
        t2 = t1 + self.travel_s
        t3 = t2 + p.stop_s
        t4 = t3 + self.travel_s
        t5 = t4 + p.idle_end_s
        return [(HoistPhase.IDLE, 0.0, t1), (HoistPhase.HOIST, t1, t2),
                (HoistPhase.STOP, t2, t3), (HoistPhase.LOWER, t3, t4),
                (HoistPhase.IDLE, t4, t5)]
