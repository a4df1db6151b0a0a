"""The ``rig_driver`` node: the real rig, through a UDP real-time target, as node 'rig'.

It builds a :class:`hoist_plant.udp_backend.UdpBackend` from its parameters and hands it to
:class:`hoist_plant.rig_node.RigNode`, which owns timing, safety and publishing exactly as for
``rig_sim``: same topics, same services, same watchdog, limits and diagnostics. The rig's
``/diagnostics`` status carries, on top, the link counters of
:meth:`~hoist_plant.udp_backend.UdpBackend.diagnostics` (packets, rejected datagrams by reason,
resends, timeouts, round-trip times), merged in by the rig node's backend hook.

Parameters of its own (the rest are the rig node's, see ``docs/real-rig.md``):

- ``target_host`` (string, ``127.0.0.1``), ``target_port`` (int, 25000): the target;
- ``local_host`` (string, ``127.0.0.1``), ``local_port`` (int, 0 = any): the local socket;
- ``timeout_s`` (0.05): longest wait for the measurement answering one command;
- ``open_timeout_s`` (2.0): longest wait for the target to answer RESET;
- ``resend_after_s`` (0.01): resend an unanswered command after this long (0: never).

Example::

    fake_rig_target --port 25000 &
    rig_driver --ros-args --params-file hoist_plant/config/rig_driver.yaml
"""

from __future__ import annotations

import sys
from typing import Any, List, Optional

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.exceptions import InvalidParameterTypeException
from rclpy.executors import ExternalShutdownException

from hoist_msgs_py import contract, dds_transport
from hoist_msgs_py.process import refuse_and_exit
from hoist_plant.backend import RigBackendError
from hoist_plant.rig_node import (EXIT_BACKEND_ERROR, EXIT_BAD_PARAMETER, RigNode,
                                  RigParameterError, quiet_sigint)
from hoist_plant.udp_backend import UdpBackend, UdpBackendConfig, UdpBackendConfigError

#: name, default, description of the driver's own parameters.
DRIVER_PARAMS = (
    ('target_host', '127.0.0.1', 'address of the real-time target (loopback unless the rig '
     'is on another machine)'),
    ('target_port', 25000, 'UDP port of the real-time target, 1..65535'),
    ('local_host', '127.0.0.1', 'local address to bind (loopback unless configured otherwise)'),
    ('local_port', 0, 'local UDP port, 0..65535 (0: any free port)'),
    ('timeout_s', 0.05, 'longest wait for the measurement answering one command, s; then the '
     'rig node reports a backend error and exits'),
    ('open_timeout_s', 2.0, 'longest wait for the target to answer RESET at start-up, s'),
    ('resend_after_s', 0.01, 'resend an unanswered command (or RESET) after this long, s '
     '(0: never)'),
)


def build_udp_backend(node: RigNode) -> UdpBackend:
    """Declare the driver parameters on ``node`` and build the (unopened) backend.

    The rig node opens it in :meth:`RigNode.run` (one RESET handshake) and reads the target's
    sample period and profile length from it then.

    Raises
    ------
    RigParameterError
        If a parameter is invalid (the message names it).
    """
    values = {}
    for name, default, description in DRIVER_PARAMS:
        try:
            node.declare_parameter(name, default, ParameterDescriptor(
                description=description, read_only=True))
        except InvalidParameterTypeException as exc:
            raise RigParameterError(f'parameter {name!r}: {exc} (expected a '
                                    f'{type(default).__name__}, e.g. {default!r})') from None
        values[name] = node.get_parameter(name).value
    try:
        config = UdpBackendConfig(expected_dt_s=contract.SAMPLE_PERIOD_S, **values)
    except UdpBackendConfigError as exc:
        raise RigParameterError(f'parameter {exc}') from None
    node.get_logger().info(f'target {config.target_host}:{config.target_port}')
    return UdpBackend(config)


class RigDriverNode(RigNode):
    """The rig node over a UDP target (the link counters are in the rig's ``/diagnostics``).

    Parameters
    ----------
    **kwargs
        Passed to :class:`hoist_plant.rig_node.RigNode`.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(build_udp_backend, **kwargs)


def main(args: Optional[List[str]] = None) -> None:
    """Run the real-rig driver (the Jazzy talker idiom); exit with the rig's exit code."""
    quiet_sigint()                      # SIGINT: exit 0 at the next spin, no traceback
    dds_transport.configure()           # UDP, never shared memory (a dead reader stalls it)
    rclpy.init(args=args)
    node: Optional[RigDriverNode] = None
    rc = 0
    try:
        node = RigDriverNode()
        rc = node.run()
    except RigParameterError as exc:
        refuse_and_exit('rig_driver', str(exc), EXIT_BAD_PARAMETER)
    except RigBackendError as exc:
        print(f'rig_driver: {exc}', file=sys.stderr)
        rc = EXIT_BACKEND_ERROR
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    sys.exit(rc)


if __name__ == '__main__':
    main()
