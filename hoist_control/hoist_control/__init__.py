"""Tension controllers and the controller node.

Controllers: none, PI, BC, TDO-BC, CDO-BC and MDOBC of Zang, Chen and Zhao (2022). The public
API below loads its modules on first use, so that ``import hoist_control`` (the registry)
needs neither numba nor rclpy.
"""

from hoist_msgs_py.exports import lazy_exports

#: Public name -> module that defines it (imported on first use: see
#: :mod:`hoist_msgs_py.exports`).
_EXPORTS = {
    'CONTROLLERS': 'hoist_control.registry',
    'CONTROLLER_SPECS': 'hoist_control.registry',
    'ControllerSpec': 'hoist_control.registry',
    'LABELS': 'hoist_control.registry',
    'controller_spec': 'hoist_control.registry',
    'Gains': 'hoist_control.gains',
    'GainError': 'hoist_control.gains',
    'check_stability_conditions': 'hoist_control.gains',
    'paper_gains': 'hoist_control.gains',
    'stable_gain_scale': 'hoist_control.tuning',
    'Controller': 'hoist_control.controllers',
    'make_controller': 'hoist_control.controllers',
    'controller_step_kernel': 'hoist_control.controllers',
}

__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
