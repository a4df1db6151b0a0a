"""Traditional (TDO) and coupled (CDO) disturbance observers of Zang, Chen and Zhao (2022).

The public API below (design model, observer cores) imports without rclpy; the numba kernels
load on first use.
"""

from hoist_msgs_py.exports import lazy_exports

#: Public name -> module that defines it (imported on first use: see
#: :mod:`hoist_msgs_py.exports`).
_EXPORTS = {
    'DesignModel': 'hoist_observers.design_model',
    'DesignPlant': 'hoist_observers.design_model',
    'TABLE2_DESIGN': 'hoist_observers.design_model',
    'Tdo': 'hoist_observers.tdo',
    'TdoParams': 'hoist_observers.tdo',
    'tdo_step_kernel': 'hoist_observers.tdo',
    'Cdo': 'hoist_observers.cdo',
    'CdoParams': 'hoist_observers.cdo',
    'cdo_step_kernel': 'hoist_observers.cdo',
    'hurwitz_violation': 'hoist_observers.cdo',
}

__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
