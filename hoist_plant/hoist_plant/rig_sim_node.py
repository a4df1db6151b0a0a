"""The ``rig_sim`` node: the simulated rig (:class:`hoist_plant.backend.SimBackend`) as node 'rig'.

Parameters of its own (the rest are :class:`hoist_plant.rig_node.RigNode`'s):

- ``scenario`` (string): scenario YAML file, ``''`` for the packaged paper rig;
- ``seed`` (int): random seed, ``-1`` for the scenario's ``sim.seed``;
- ``overrides`` (string): a YAML/JSON mapping of dotted scenario keys, for example
  ``'{profile.hoist_height_m: 0.3}'``; ``''`` for none.

Example::

    rig_sim --ros-args -r __ns:=/hoist --params-file hoist_plant/config/rig_sim.yaml
"""

from __future__ import annotations

import sys
from typing import Any, List, Optional

import yaml

from hoist_msgs_py.node_runtime import ParameterRuleError, declare, int_rule, run_node
from hoist_plant.backend import SimBackend
from hoist_plant.rig_node import RigNode


def parse_overrides(text: str) -> dict:
    """Parse the ``overrides`` parameter (YAML mapping of dotted keys; '' for none).

    Raises
    ------
    ParameterRuleError
        If the text is not a YAML mapping.
    """
    if not text.strip():
        return {}
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ParameterRuleError(f"parameter 'overrides' is not valid YAML: {exc}") from None
    if not isinstance(data, dict):
        raise ParameterRuleError("parameter 'overrides' must be a mapping of dotted scenario "
                                 f'keys to values, got {text!r}')
    return data


def build_sim_backend(node: Any) -> SimBackend:
    """Declare ``scenario``, ``seed`` and ``overrides`` on ``node`` and build the simulated rig.

    Raises
    ------
    ParameterRuleError
        If a parameter is invalid or the scenario refuses it (the message names it).
    """
    from hoist_msgs_py.scenario import ScenarioError, load_scenario

    path = declare(node, 'scenario', '', "scenario YAML file; '' loads the paper rig",
                   read_only=True)
    seed = declare(node, 'seed', -1, "random seed of the run; -1 takes the scenario's sim.seed",
                   rule=int_rule(-1), read_only=True)
    text = declare(node, 'overrides', '', 'YAML mapping of dotted scenario keys, e.g. '
                   '{profile.hoist_height_m: 0.3}; empty for none', read_only=True)
    overrides = parse_overrides(text)
    try:
        scenario = load_scenario(path or None, overrides or None)
    except ScenarioError as exc:
        raise ParameterRuleError(f"parameter 'scenario'/'overrides': {exc}") from None
    return SimBackend(scenario, seed=None if seed < 0 else seed)


def make_node(**kwargs: Any) -> RigNode:
    """Return the simulated rig node (``kwargs`` go to :class:`rclpy.node.Node`).

    The factory ``hoist_container`` calls for ``--node rig_sim``.
    """
    return RigNode(build_sim_backend, **kwargs)


def main(args: Optional[List[str]] = None) -> None:
    """Run the simulated rig (the node runtime's talker idiom); exit with the rig's exit code."""
    sys.exit(run_node('rig_sim', make_node, args))


if __name__ == '__main__':
    main()
