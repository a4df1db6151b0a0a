"""Inputs the controller tests share: a design set and a measurement stream (no rclpy)."""

import numpy as np

from hoist_msgs_py.contract import RIG_MEASUREMENT

DESIGN = dict(piston_area_m2=1.88e-3, moving_mass_kg=110.0, damping_n_s_per_m=25000.0,
              leakage_m3_per_s_pa=6.9e-13, total_volume_m3=0.38e-3, bulk_modulus_pa=6.9e8,
              supply_pressure_pa=15e6, rated_pressure_drop_pa=21e6, rated_flow_m3_per_s=5e-4,
              max_voltage_v=10.0, sin_gamma=0.5, rope_ea_n=1.4e6, rope_free_length_m=4.8,
              stroke_m=0.2, gravity_mps2=9.81, nominal_drum_radius_m=0.2)


def measurements(n, seed=1):
    """Return n plausible measurement rows at 1 kHz (tensions, velocities, pressures)."""
    rng = np.random.default_rng(seed)
    ys = np.zeros((n, len(RIG_MEASUREMENT.channels)))
    t = np.arange(n) * 1e-3
    idx = RIG_MEASUREMENT.index
    ys[:, idx('tension_1')] = 1000.0 + 30.0 * np.sin(7 * t) + rng.normal(0, 2, n)
    ys[:, idx('tension_2')] = 1000.0 - 30.0 * np.sin(7 * t) + rng.normal(0, 2, n)
    ys[:, idx('cylinder_velocity_1')] = 1e-3 * np.cos(5 * t)
    ys[:, idx('cylinder_velocity_2')] = -1e-3 * np.cos(5 * t)
    ys[:, idx('load_pressure_1')] = 1.3e6 + rng.normal(0, 1e4, n)
    ys[:, idx('load_pressure_2')] = 1.3e6 + rng.normal(0, 1e4, n)
    ys[:, idx('drum_rope_velocity_1')] = 0.5
    ys[:, idx('drum_rope_velocity_2')] = 0.5 + 1e-3
    ys[:, idx('sample_index')] = np.arange(n)
    return ys
