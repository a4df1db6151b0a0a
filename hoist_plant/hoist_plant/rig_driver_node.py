"""The ``rig_driver`` node: the real rig, through a UDP real-time target, as node 'rig'.

It builds a :class:`hoist_plant.udp_backend.UdpBackend` from its parameters and hands it to
:class:`hoist_plant.rig_node.RigNode`, which owns timing, safety and publishing exactly as for
``rig_sim``: same topics, same services, same watchdog, limits and diagnostics. On top, every
``/diagnostics`` status of the rig is followed by a ``rig: udp link`` status with the link
counters (packets, rejected datagrams by reason, resends, timeouts, round-trip times).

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
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.exceptions import InvalidParameterTypeException
from rclpy.executors import ExternalShutdownException

from hoist_msgs_py import contract
from hoist_plant.backend import RigBackendError
from hoist_plant.rig_node import (EXIT_BACKEND_ERROR, EXIT_BAD_PARAMETER, RigNode,
                                  RigParameterError)
from hoist_plant.udp_backend import UdpBackend, UdpBackendConfig, UdpBackendConfigError

#: Realtime: ready callbacks (commands, service calls) taken after each published sample.
REALTIME_CALLBACKS_PER_TICK = 1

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
    """Declare the driver parameters on ``node``, build the backend and learn the profile.

    The backend is connected here (RESET and INFO) so that the rig node reads the target's
    sample period and profile length; :meth:`RigNode.run` opens it again for the run.

    Raises
    ------
    RigParameterError
        If a parameter is invalid (the message names it).
    RigBackendError
        If the target does not answer.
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
    backend = UdpBackend(config)
    backend.connect()
    node.get_logger().info(
        f'target {config.target_host}:{config.target_port} answered: dt = '
        f'{backend.dt_s * 1e3:g} ms, '
        f'{backend.n_steps if backend.n_steps is not None else "endless"} samples')
    return backend


class RigDriverNode(RigNode):
    """The rig node over a UDP target, with the link status added to ``/diagnostics``.

    Parameters
    ----------
    **kwargs
        Passed to :class:`hoist_plant.rig_node.RigNode`.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(build_udp_backend, **kwargs)

    def _publish_sample(self, k: int, y: Any) -> None:
        super()._publish_sample(k, y)
        if self.params.timing == 'realtime' and self.executor_ is not None:
            # HOOK (H6, to move into RigNode): the realtime loop spins only while it is ahead
            # of its tick, and a UDP round trip makes a tick cost ~0.5-1 ms on a loaded
            # machine, so commands and service calls would wait while the loop catches up and
            # the watchdog trips. Take what is ready now, without waiting.
            for _ in range(REALTIME_CALLBACKS_PER_TICK):
                if not rclpy.ok(context=self.context):
                    return                      # shutting down: the rig loop ends itself
                try:
                    self.executor_.spin_once(timeout_sec=0.0)
                except RuntimeError:
                    if rclpy.ok(context=self.context):
                        raise
                    return

    def _publish_diagnostics(self, force: bool = False, message: Optional[str] = None) -> None:
        before = self._t_last_diag
        super()._publish_diagnostics(force, message)
        if self._t_last_diag != before:             # the rig status went out: the link's too
            self._publish_link_status()

    def link_status(self) -> DiagnosticStatus:
        """Return the ``rig: udp link`` status (WARN after rejected datagrams or resends)."""
        d = self.backend.diagnostics()
        st = DiagnosticStatus()
        st.name = f'{self.get_fully_qualified_name()}: udp link'
        c = self.backend.config
        st.hardware_id = f'udp://{c.target_host}:{c.target_port}'
        if d['timeouts']:
            st.level, st.message = DiagnosticStatus.ERROR, 'target timed out'
        elif d['rx_rejected'] or d['resends'] or d['rx_lost']:
            st.level = DiagnosticStatus.WARN
            st.message = (f"{d['rx_rejected']} malformed datagrams rejected, {d['resends']} "
                          f"resends, {d['rx_lost']} lost")
        else:
            st.level, st.message = DiagnosticStatus.OK, 'link ok'
        st.values = [KeyValue(key=k, value=(f'{v:.6g}' if isinstance(v, float) else str(v)))
                     for k, v in d.items()]
        return st

    def _publish_link_status(self) -> None:
        arr = DiagnosticArray()
        arr.header.stamp.sec, arr.header.stamp.nanosec = divmod(
            contract.stamp_to_ns(self.k, self.dt_s), 1_000_000_000)
        arr.status = [self.link_status()]
        self._pub_diag.publish(arr)


def main(args: Optional[List[str]] = None) -> None:
    """Run the real-rig driver (the Jazzy talker idiom); exit with the rig's exit code."""
    rclpy.init(args=args)
    node: Optional[RigDriverNode] = None
    rc = 0
    try:
        node = RigDriverNode()
        rc = node.run()
    except RigParameterError as exc:
        print(f'rig_driver: {exc}', file=sys.stderr)
        rc = EXIT_BAD_PARAMETER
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
