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

import rclpy
import yaml
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.exceptions import InvalidParameterTypeException
from rclpy.executors import ExternalShutdownException

from hoist_msgs_py import dds_transport
from hoist_msgs_py.process import refuse_and_exit
from hoist_plant.backend import SimBackend
from hoist_plant.rig_node import EXIT_BAD_PARAMETER, RigNode, RigParameterError, quiet_sigint


def _declare(node: RigNode, name: str, default: Any, description: str) -> Any:
    try:
        node.declare_parameter(name, default, ParameterDescriptor(description=description,
                                                                  read_only=True))
    except InvalidParameterTypeException as exc:
        raise RigParameterError(f'parameter {name!r}: {exc} (expected a '
                                f'{type(default).__name__})') from None
    return node.get_parameter(name).value


def parse_overrides(text: str) -> dict:
    """Parse the ``overrides`` parameter (YAML mapping of dotted keys; '' for none).

    Raises
    ------
    RigParameterError
        If the text is not a YAML mapping.
    """
    if not text.strip():
        return {}
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise RigParameterError(f"parameter 'overrides' is not valid YAML: {exc}") from None
    if not isinstance(data, dict):
        raise RigParameterError("parameter 'overrides' must be a mapping of dotted scenario "
                                f'keys to values, got {text!r}')
    return data


def build_sim_backend(node: RigNode) -> SimBackend:
    """Declare ``scenario``, ``seed`` and ``overrides`` on ``node`` and build the simulated rig.

    Raises
    ------
    RigParameterError
        If a parameter is invalid or the scenario refuses it (the message names it).
    """
    from hoist_plant.scenario import ScenarioError, load_scenario

    path = _declare(node, 'scenario', '', "scenario YAML file; '' loads the paper rig")
    seed = _declare(node, 'seed', -1, "random seed of the run; -1 takes the scenario's sim.seed")
    text = _declare(node, 'overrides', '', 'YAML mapping of dotted scenario keys, e.g. '
                    '{profile.hoist_height_m: 0.3}; empty for none')
    if seed < -1:
        raise RigParameterError(f"parameter 'seed' must be >= 0 or -1, got {seed}")
    overrides = parse_overrides(text)
    try:
        scenario = load_scenario(path or None, overrides or None)
    except ScenarioError as exc:
        raise RigParameterError(f"parameter 'scenario'/'overrides': {exc}") from None
    return SimBackend(scenario, seed=None if seed < 0 else seed)


def main(args: Optional[List[str]] = None) -> None:
    """Run the simulated rig (the Jazzy talker idiom); exit with the rig's exit code."""
    quiet_sigint()                      # SIGINT: exit 0 at the next spin, no traceback
    dds_transport.configure()           # UDP, never shared memory (a dead reader stalls it)
    rclpy.init(args=args)
    node: Optional[RigNode] = None
    rc = 0
    try:
        node = RigNode(build_sim_backend)
        rc = node.run()
    except RigParameterError as exc:
        refuse_and_exit('rig_sim', str(exc), EXIT_BAD_PARAMETER)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    sys.exit(rc)


if __name__ == '__main__':
    main()
