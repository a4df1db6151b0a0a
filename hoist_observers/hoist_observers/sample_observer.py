"""What the TDO and the CDO share: a compiled step over (state, parameters, y, out) (pure).

:class:`SampleObserver` holds an observer's state and parameter vector and feeds it one
measurement a sample; :class:`hoist_observers.tdo.Tdo` and :class:`hoist_observers.cdo.Cdo`
give it their kernel and parameter vector.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from hoist_msgs_py.channels import N_Y

__all__ = ['SampleObserver']


class SampleObserver:
    """An observer of both ropes or both cylinders, one measurement a sample.

    A subclass sets :attr:`label`, :attr:`n_state`, :meth:`kernel` (compiled,
    ``kernel(state, params, y, out)``, writing the two estimates into ``out``) and
    :meth:`params_array` (the parameter vector of the design model, the observer's
    parameters and the sample period).

    Parameters
    ----------
    design : DesignModel
        The design model (8).
    params : dataclass
        The observer's parameters.
    dt_s : float
        Sample period, s.
    """

    #: The observer's name in error messages.
    label: ClassVar[str] = 'observer'
    #: Length of the state vector of :meth:`kernel`.
    n_state: ClassVar[int] = 0

    def __init__(self, design: Any, params: Any, dt_s: float = 1e-3) -> None:
        self.design = design
        self.params = params
        self.dt_s = float(dt_s)
        self.kernel_params = self.params_array(design, params, self.dt_s)
        self.state = np.zeros(self.n_state)
        self._out = np.zeros(2)

    @staticmethod
    def kernel(state: np.ndarray, params: np.ndarray, y: np.ndarray,
               out: np.ndarray) -> None:  # pragma: no cover - set by the subclass
        """Advance ``state`` by measurement ``y``; write the two estimates into ``out``."""
        raise NotImplementedError

    @staticmethod
    def params_array(design: Any, params: Any,
                     dt_s: float) -> np.ndarray:  # pragma: no cover - set by the subclass
        """Return the parameter vector of :meth:`kernel`."""
        raise NotImplementedError

    def reset(self) -> None:
        """Forget the past: the next sample starts the observer again at zero."""
        self.state[:] = 0.0

    def warm_up(self) -> None:
        """Compile (or load from numba's cache) the kernel :meth:`update` calls.

        One call on scratch arrays of the types :meth:`update` passes (a measurement of
        zeros); the observer's state is left as it was.
        """
        self.kernel(np.zeros_like(self.state), self.kernel_params, np.zeros(N_Y), np.zeros(2))

    def update(self, y: np.ndarray) -> np.ndarray:
        """Feed measurement ``y`` of the next sample; return the two estimates (2,)."""
        y = np.asarray(y, dtype=np.float64)
        if y.shape != (N_Y,):
            raise ValueError(f'{self.label}: measurement must have shape ({N_Y},), '
                             f'got {y.shape}')
        self.kernel(self.state, self.kernel_params, y, self._out)
        return self._out.copy()
