"""The tuning procedure of the backstepping gains (docs/controllers.md, section *Gains*).

:func:`stable_gain_scale` finds the largest common scale of the paper's gains for which BC is
stable on the design model (8) in the sampled loop; :func:`bc_is_stable` is one trial of it.
``hoist_control.gains.STABLE_SCALE_LIMIT`` is its result for the default scenario (the test
suite re-runs it). It sits apart from :mod:`hoist_control.gains` because it runs a controller:
``gains`` is the data the controllers read, this module is a user of both, and neither of
them imports it.
"""

from __future__ import annotations

import math
from typing import Optional, Tuple

import numpy as np

from hoist_control.controllers import make_controller
from hoist_control.gains import Gains
from hoist_observers.design_model import DesignModel, DesignPlant

__all__ = ['is_stable', 'bc_is_stable', 'stable_gain_scale']


def is_stable(controller: str, design: DesignModel, gains: Gains, valve_bandwidth_hz: float,
              valve_damping: float, velocity_filter_hz: float, dt_s: float = 1e-3,
              rope_wound_m: float = 0.0, loop_gain: float = 1.0, n_steps: int = 1500,
              initial_difference_n: float = 10.0) -> bool:
    """Return whether ``controller`` with ``gains`` is stable on the design model.

    The design model (8) of both cylinders (:class:`~hoist_observers.design_model.DesignPlant`)
    with a second-order spool and the rig-side velocity filter, sampled and held at ``dt_s``,
    starts at rest with a tension difference ``initial_difference_n`` and ``rope_wound_m`` of
    rope wound in (shorter rope, stiffer loop). The controller's voltages are multiplied by
    ``loop_gain`` before the valves (a gain perturbation at the plant input: stable with
    ``loop_gain = 2`` means a gain margin of at least 6 dB). Stable means: every sample finite
    and the difference over the last third of ``n_steps`` below 5 % of the initial one. The
    observers are not run (zero estimates): the test is of the gains of the loop itself.
    """
    plant = DesignPlant(design, dt_s, valve_bandwidth_hz, valve_damping, velocity_filter_hz)
    plant.reset()
    plant.state[12:14] = rope_wound_m
    plant.state[0] += initial_difference_n
    y = plant.measure()
    ctrl = make_controller(controller, design, gains, dt_s)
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


def bc_is_stable(design: DesignModel, scale: float, valve_bandwidth_hz: float,
                 valve_damping: float, velocity_filter_hz: float, dt_s: float = 1e-3,
                 rope_wound_m: float = 0.0, loop_gain: float = 1.0, n_steps: int = 1500,
                 initial_difference_n: float = 10.0) -> bool:
    """Return whether BC with the paper's gains times ``scale`` is stable (:func:`is_stable`)."""
    return is_stable('bc', design, Gains().scaled(scale), valve_bandwidth_hz, valve_damping,
                     velocity_filter_hz, dt_s, rope_wound_m, loop_gain, n_steps,
                     initial_difference_n)


def stable_gain_scale(design: DesignModel, valve_bandwidth_hz: float, valve_damping: float,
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
