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

The driver is a managed node (:class:`~hoist_plant.rig_node.RigNode`) that does **not**
autostart by default: it comes up *unconfigured*, with no session with the target; configure
opens the socket and does the RESET / INFO handshake (a target that does not answer, or whose
INFO disagrees with the graph, is a FAILURE naming the cause, and the driver stays
unconfigured), activate applies the commands. ``-p autostart:=true`` configures and activates
at start, and a failed configure then exits with code 4.

Example::

    fake_rig_target --port 25000 &
    rig_driver --ros-args --params-file hoist_plant/config/rig_driver.yaml
    hoist-lifecycle rig configure && hoist-lifecycle rig activate
"""

from __future__ import annotations

import sys
from typing import Any, List, Optional

from hoist_msgs_py import contract
from hoist_msgs_py.node_runtime import ParameterRuleError, declare, finite_rule, int_rule, run_node
from hoist_plant.rig_node import RigNode
from hoist_plant.udp_backend import UdpBackend, UdpBackendConfig, UdpBackendConfigError

#: name, default, rule, description of the driver's own parameters.
DRIVER_PARAMS = (
    ('target_host', '127.0.0.1', None, 'address of the real-time target (loopback unless the '
     'rig is on another machine)'),
    ('target_port', 25000, int_rule(1, 65535), 'UDP port of the real-time target, 1..65535'),
    ('local_host', '127.0.0.1', None, 'local address to bind (loopback unless configured '
     'otherwise)'),
    ('local_port', 0, int_rule(0, 65535), 'local UDP port, 0..65535 (0: any free port)'),
    ('timeout_s', 0.05, finite_rule('positive'), 'longest wait for the measurement answering '
     'one command, s; then the rig node reports a backend error and exits'),
    ('open_timeout_s', 2.0, finite_rule('positive'), 'longest wait for the target to answer '
     'RESET at start-up, s'),
    ('resend_after_s', 0.01, finite_rule('nonnegative'), 'resend an unanswered command (or '
     'RESET) after this long, s (0: never)'),
)


def build_udp_backend(node: Any) -> UdpBackend:
    """Declare the driver parameters on ``node`` and build the (unopened) backend.

    The rig node opens it at the lifecycle transition configure (one RESET handshake) and
    reads the target's sample period and profile length from it then.

    Raises
    ------
    ParameterRuleError
        If a parameter is invalid (the message names it).
    """
    values = {name: declare(node, name, default, description, rule=rule, read_only=True)
              for name, default, rule, description in DRIVER_PARAMS}
    try:
        config = UdpBackendConfig(expected_dt_s=contract.SAMPLE_PERIOD_S, **values)
    except UdpBackendConfigError as exc:
        raise ParameterRuleError(f'parameter {exc}') from None
    node.get_logger().info(f'target {config.target_host}:{config.target_port}')
    return UdpBackend(config)


class RigDriverNode(RigNode):
    """The rig node over a UDP target (the link counters are in the rig's ``/diagnostics``).

    Parameters
    ----------
    **kwargs
        Passed to :class:`hoist_plant.rig_node.RigNode` (``autostart`` defaults to False).
    """

    def __init__(self, **kwargs: Any) -> None:
        kwargs.setdefault('autostart', False)
        super().__init__(build_udp_backend, **kwargs)


def main(args: Optional[List[str]] = None) -> None:
    """Run the real-rig driver (the node runtime's talker idiom); exit with the rig's code."""
    sys.exit(run_node('rig_driver', RigDriverNode, args))


if __name__ == '__main__':
    main()
