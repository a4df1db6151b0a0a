"""The design parameters ``design.<key>`` the ``tdo``, ``cdo`` and ``controller`` nodes share.

The three nodes build the same design model (8) from the same ``design.<key>`` parameters;
:func:`declare_design` declares them, each described and checked by its rule, through the one
node runtime :mod:`hoist_msgs_py.node_runtime`, and builds the
:class:`~hoist_observers.design_model.DesignModel`. Everything else a node needs (parameters of
its own, sample intake, status, ``main``) is in the runtime.
No rclpy import at module level: the science cores stay importable without ROS.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any, Dict, Mapping, Optional, Tuple

from hoist_msgs_py.node_runtime import ParameterRuleError, declare, finite_rule
from hoist_msgs_py.rclpy_internals import parameter_overrides
from hoist_observers.design_model import DesignModel


@dataclass(frozen=True)
class DesignKey:
    """One coefficient of the design model, declared as ``design.<key>``.

    Parameters
    ----------
    key : str
        Key of ``DesignModel.from_scenario_dict`` (a field of :class:`DesignModel`).
    unit : str
        SI unit.
    description : str
        What the value is, in the paper's symbols.
    rule : str
        ``'positive'`` (> 0), ``'nonnegative'`` (>= 0) or ``'unit_interval'`` (0 <= x < 1).
    """

    key: str
    unit: str
    description: str
    rule: str = 'positive'


#: The design-model keys, in the order of the :class:`DesignModel` fields: read from the
#: fields' metadata (the one table of unit, description and rule).
DESIGN_KEYS: Tuple[DesignKey, ...] = tuple(
    DesignKey(f.name, f.metadata['unit'], f.metadata['description'], f.metadata['rule'])
    for f in fields(DesignModel))


def default_design(scenario_file: Optional[str] = None) -> Dict[str, float]:
    """Return the design-model values of a scenario (default: the paper's rig).

    They come from ``hoist_msgs_py.scenario.load_scenario(scenario_file).design``, the same source
    the offline runner uses, so a node started without a params file runs the default
    scenario's design.
    """
    from hoist_msgs_py.scenario import load_scenario

    design = load_scenario(scenario_file).design
    return {k.key: float(design[k.key]) for k in DESIGN_KEYS}


def declare_design(node: Any, defaults: Optional[Mapping[str, float]] = None) -> Any:
    """Declare every ``design.<key>`` parameter and build the design model.

    Parameters
    ----------
    node : rclpy.node.Node
        The node.
    defaults : mapping, optional
        Default values by key; :func:`default_design` if omitted.

    Returns
    -------
    hoist_observers.design_model.DesignModel

    Raises
    ------
    ParameterRuleError
        If a value breaks its rule or the design model refuses the set.
    """
    if defaults is None:
        scenario_file = declare(
            node, 'scenario_file', '',
            'Scenario YAML whose design section gives the defaults of the design.* parameters '
            '(empty: the packaged paper rig); a design.* parameter given explicitly wins.',
            read_only=True)
        overrides = parameter_overrides(node)
        given = {k.key: overrides[f'design.{k.key}'].value for k in DESIGN_KEYS
                 if f'design.{k.key}' in overrides}
        if len(given) == len(DESIGN_KEYS) and not scenario_file:
            defaults = given        # every value given: no scenario needed
        else:
            try:
                defaults = default_design(scenario_file or None)
            except (OSError, ValueError) as exc:
                raise ParameterRuleError(f"parameter 'scenario_file' refused: {exc}") from None
    defaults = dict(defaults)
    values: Dict[str, float] = {}
    for k in DESIGN_KEYS:
        name = f'design.{k.key}'
        values[k.key] = declare(node, name, float(defaults[k.key]),
                                f'{k.description}, {k.unit}', rule=finite_rule(k.rule),
                                read_only=True)
    try:
        return DesignModel.from_scenario_dict(values)
    except (ValueError, TypeError) as exc:
        raise ParameterRuleError(f'design.* parameters refused by the design model: {exc}') \
            from None
