"""The list of controllers: name, labels, the observers each uses (one table).

Everything that names a controller reads this table: the kernel modes of
:mod:`hoist_control.controllers`, the observers the ``controller`` node waits for, the graph
runner, the labels of ``table3.md`` and of the figures. It imports neither numba nor rclpy, so
that the bag analysis (:mod:`hoist_experiments.metrics`, :mod:`hoist_experiments.results`,
:mod:`hoist_experiments.figures`, ``hoist-analyze``) runs on a machine without the control stack.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, Tuple

__all__ = ['ControllerSpec', 'CONTROLLER_SPECS', 'CONTROLLERS', 'LABELS', 'DISPLAY_NAMES',
           'OBSERVERS_USED', 'BACKSTEPPING', 'OBSERVERS', 'controller_spec', 'label',
           'display_name']

#: The observer nodes a controller can use.
OBSERVERS: Tuple[str, ...] = ('tdo', 'cdo')


@dataclass(frozen=True)
class ControllerSpec:
    """One controller of Section 4.2.

    Parameters
    ----------
    name : str
        The name every tool uses (``controller`` parameter, ``--controllers``, bag label).
    label : str
        As the paper's Table 3 names it (``table3.md``, summaries).
    display_name : str
        As the paper's figures name it (figure titles).
    observers : tuple of str
        The observers whose estimates it uses (of :data:`OBSERVERS`).
    backstepping : bool
        Whether it is of the backstepping family (18), to which the stability conditions
        after (19) apply.
    """

    name: str
    label: str
    display_name: str
    observers: Tuple[str, ...] = ()
    backstepping: bool = False

    def __post_init__(self) -> None:
        unknown = [o for o in self.observers if o not in OBSERVERS]
        if unknown:
            raise ValueError(f'controller {self.name!r}: unknown observers {unknown}')


#: The controllers, in the order of the paper's Table 3 (the index is the kernel mode).
CONTROLLER_SPECS: Tuple[ControllerSpec, ...] = (
    ControllerSpec('none', 'none', 'No controller'),
    ControllerSpec('pi', 'PI', 'PI controller'),
    ControllerSpec('bc', 'BC', 'BC', (), True),
    ControllerSpec('tdo_bc', 'TDO-based BC', 'TDO-based BC', ('tdo',), True),
    ControllerSpec('cdo_bc', 'CDO-based BC', 'CDO-based BC', ('cdo',), True),
    ControllerSpec('mdobc', 'MDOBC', 'MDOBC', ('tdo', 'cdo'), True),
)

#: Controller names, in the order of the paper's Table 3.
CONTROLLERS: Tuple[str, ...] = tuple(s.name for s in CONTROLLER_SPECS)
#: Labels as the paper's Table 3 names the controllers.
LABELS: Dict[str, str] = {s.name: s.label for s in CONTROLLER_SPECS}
#: Names as the paper's figures call the controllers.
DISPLAY_NAMES: Dict[str, str] = {s.name: s.display_name for s in CONTROLLER_SPECS}
#: The observers whose estimates each controller uses.
OBSERVERS_USED: Dict[str, Tuple[str, ...]] = {s.name: s.observers for s in CONTROLLER_SPECS}
#: Controllers the stability conditions after (19) apply to.
BACKSTEPPING: Tuple[str, ...] = tuple(s.name for s in CONTROLLER_SPECS if s.backstepping)

_BY_NAME: Dict[str, ControllerSpec] = {s.name: s for s in CONTROLLER_SPECS}


def controller_spec(name: str) -> ControllerSpec:
    """Return the entry of controller ``name``.

    Raises
    ------
    ValueError
        If the name is not one of :data:`CONTROLLERS` (the message lists them).
    """
    try:
        return _BY_NAME[name]
    except KeyError:
        raise ValueError(f'unknown controller {name!r}; choose from '
                         f'{", ".join(CONTROLLERS)}') from None


def label(name: str) -> str:
    """Return the Table 3 label of a controller (or ``name`` itself for another run label)."""
    spec = _BY_NAME.get(name)
    return spec.label if spec is not None else name


def display_name(name: str) -> str:
    """Return the paper's figure name of a controller (or ``name`` itself for another label)."""
    spec = _BY_NAME.get(name)
    return spec.display_name if spec is not None else name
