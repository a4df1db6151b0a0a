"""A synthetic run (no ROS, no rig model) for the bag tests, benchmarks and the fixture bag."""

import numpy as np

from hoist_bags.run_record import RunRecord, record_from_arrays
from hoist_msgs_py import contract as c

__all__ = ['synthetic_run']


def synthetic_run(n: int, controller: str = 'synthetic', seed: int = 0) -> RunRecord:
    """Return a RunRecord of n samples whose channels look like a hoisting run."""
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    t = k * c.SAMPLE_PERIOD_S
    third = max(n // 3, 1)
    phase = np.where(k < third, c.HoistPhase.HOIST,
                     np.where(k < 2 * third, c.HoistPhase.STOP, c.HoistPhase.LOWER))
    diff = 80.0 * np.sin(2 * np.pi * t / max(t[-1], 1e-3)) + rng.normal(0, 5.0, n)
    meas = np.zeros((n, len(c.RIG_MEASUREMENT.channels)))
    col = c.RIG_MEASUREMENT.index
    meas[:, col('tension_1')] = 1000.0 + diff / 2
    meas[:, col('tension_2')] = 1000.0 - diff / 2
    meas[:, col('cylinder_position_1')] = 2e-3 * np.sin(t)
    meas[:, col('cylinder_position_2')] = -2e-3 * np.sin(t)
    meas[:, col('hoist_phase')] = phase
    meas[:, col('sample_index')] = k
    applied = np.zeros((n, len(c.RIG_APPLIED.channels)))
    applied[:, 0] = np.clip(diff / 50, -10, 10)
    applied[:, 1] = -applied[:, 0]
    arrays = {c.RIG_MEASUREMENT.name: meas, c.RIG_APPLIED.name: applied,
              c.TDO_ESTIMATE.name: np.column_stack((diff, -diff)),
              c.CDO_ESTIMATE.name: np.column_stack((np.cos(t), -np.cos(t))) * 0.01,
              c.VALVE_COMMAND.name: applied[:, :2].copy()}
    stamps = np.array([c.stamp_to_ns(i) for i in k], dtype=np.int64)
    return record_from_arrays(controller, arrays, stamps)
