"""The rig backend interface, and the simulated backend over :class:`hoist_plant.rig.RigModel`.

A backend is the rig's I/O and nothing else: it applies two valve voltages over one sample and
returns the next measurement. Timing, safety, diagnostics and publishing belong to the rig node
(:mod:`hoist_plant.rig_node`), so the simulated rig and a real-rig driver behave alike.
Pure Python, no rclpy.
"""

from __future__ import annotations

import abc
from typing import Any, Dict, Optional, Union

import numpy as np

from hoist_msgs_py.contract import RIG_MEASUREMENT, SAMPLE_PERIOD_S


class RigBackendError(RuntimeError):
    """An I/O fault of a rig backend (timeout, lost link, malformed reply)."""


class RigBackend(abc.ABC):
    """The rig's I/O: apply a valve command over one sample, return the next measurement.

    Attributes
    ----------
    dt_s : float
        Sample period, s.
    n_steps : int or None
        Samples in the profile, None if endless.
    hardware_id : str
        What the backend drives, the ``hardware_id`` of the rig's ``/diagnostics`` status.
    sample : int or None
        Sample index of the measurement the last :meth:`step` returned, if the backend knows
        it; None: one sample per step. A target on its own clock (the UDP target in real
        time) runs on while a step is late, so its measurement can be several samples ahead.
    """

    dt_s: float = SAMPLE_PERIOD_S
    n_steps: Optional[int] = None
    hardware_id: str = 'rig'
    sample: Optional[int] = None

    @abc.abstractmethod
    def open(self) -> np.ndarray:
        """Connect or reset, and return y[0] in RIG_MEASUREMENT order."""

    @abc.abstractmethod
    def step(self, u_v: np.ndarray) -> np.ndarray:
        """Apply ``u_v`` (2,) V over one sample and return y[k+1].

        Raises
        ------
        RigBackendError
            On an I/O fault.
        """

    @abc.abstractmethod
    def close(self) -> None:
        """Release the I/O (idempotent)."""

    def warm_up(self) -> None:
        """Compile (or load) whatever :meth:`open` and :meth:`step` run, before sample 0.

        The rig node calls it when it is built, before the process freezes its start-up
        objects and the clock starts (docs/timing.md, "Before sample 0"); it must not touch
        the I/O. Default: nothing (a backend without compiled code).
        """

    def diagnostics(self) -> Dict[str, Union[int, float, str]]:
        """Return the backend's own counters for the rig's ``/diagnostics`` status.

        The rig node merges them into its status values (a key the node uses itself is
        prefixed ``backend.``). ``dt_s`` and ``n_steps`` are read after :meth:`open`, so a
        backend may learn them there. Default: nothing.
        """
        return {}


class SimBackend(RigBackend):
    """The simulated rig: :class:`hoist_plant.rig.RigModel` behind the backend interface.

    Parameters
    ----------
    scenario : Scenario
        A scenario from :func:`hoist_msgs_py.scenario.load_scenario`.
    seed : int, optional
        Random seed; None takes the scenario's.
    """

    def __init__(self, scenario: Any, seed: Optional[int] = None) -> None:
        from hoist_plant.rig import RigModel

        self.scenario = scenario
        self.rig = RigModel(scenario, seed=seed)
        self.dt_s = float(getattr(self.rig, 'dt_s', getattr(scenario, 'dt_s', SAMPLE_PERIOD_S)))
        n = getattr(self.rig, 'n_steps', None)
        self.n_steps = None if n is None else int(n)
        self._n_channels = len(RIG_MEASUREMENT.channels)
        self.hardware_id = f'simulation: {getattr(scenario, "name", "") or "scenario"}'

    def warm_up(self) -> None:
        """Compile or load the model's kernels (:meth:`hoist_plant.rig.RigModel.warm_up`)."""
        self.rig.warm_up()

    def open(self) -> np.ndarray:
        """Reset the model and return y[0], with the model's kernels loaded.

        The first call of a numba kernel loads it from numba's cache, or compiles it on a cold
        cache (seconds), which would trip a 20 ms watchdog at sample 1: :meth:`warm_up` has
        done it when the node was built, and is called again here (at no cost then) for a
        backend opened without it.
        """
        self.warm_up()
        return self._check(self.rig.reset())

    def step(self, u_v: np.ndarray) -> np.ndarray:
        """Integrate one sample with ``u_v`` held, return y[k+1]."""
        return self._check(self.rig.step(np.asarray(u_v, dtype=np.float64)))

    def close(self) -> None:
        """Nothing to release for a simulation."""

    def _check(self, y: np.ndarray) -> np.ndarray:
        y = np.asarray(y, dtype=np.float64)
        if y.shape != (self._n_channels,):
            raise RigBackendError(f'RigModel returned {y.shape} values, the contract has '
                                  f'{self._n_channels} measurement channels')
        return y
