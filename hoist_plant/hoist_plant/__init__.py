"""Simulated double-rope winding hoist and the real-rig driver.

Two electro-hydraulic cylinders move the head sheaves to equalise the two rope tensions. The
public API below imports without rclpy; the rig model (numba) loads on first use.
"""

from hoist_msgs_py.exports import lazy_exports

#: Public name -> module that defines it (imported on first use: see
#: :mod:`hoist_msgs_py.exports`).
_EXPORTS = {
    'HoistProfile': 'hoist_plant.profile',
    'RigModel': 'hoist_plant.rig',
    'rig_step_kernel': 'hoist_plant.rig',
    'rig_reset_kernel': 'hoist_plant.rig',
    'SafetyConfigError': 'hoist_plant.safety',
    'SafetyLimits': 'hoist_plant.safety',
    'SafetySupervisor': 'hoist_plant.safety',
    'clamp_command': 'hoist_plant.safety',
    'limit_violation': 'hoist_plant.safety',
    'RigBackend': 'hoist_plant.backend',
    'RigBackendError': 'hoist_plant.backend',
    'SimBackend': 'hoist_plant.backend',
}

__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
