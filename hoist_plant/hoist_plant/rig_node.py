"""The rig node shared by ``rig_sim`` and ``rig_driver``: parameters, topics, services.

The node is handed a :class:`hoist_plant.backend.RigBackend` (or a factory that builds one from
the node's own parameters) and wires a :class:`hoist_plant.rig_loop.RigLoop` to the topic
contract (the control_toolbox ``PidROS`` half; the loop is the ``Pid`` half):

- the ``VALVE_COMMAND`` subscription feeds :meth:`RigLoop.command` (in lock-step the command
  stamped k steps the rig from inside the callback);
- a steady-clock timer calls :meth:`RigLoop.tick` (period dt in real time, at most 5 ms in
  lock-step);
- the loop publishes ``RIG_MEASUREMENT`` y[k], ``/clock`` = k dt, ``RIG_APPLIED`` and the
  ``/diagnostics`` status through the callables this node gives it;
- ``RESET_FAULT_SERVICE`` and ``ESTOP_SERVICE`` call :meth:`RigLoop.reset_fault` and
  :meth:`RigLoop.estop`; ``START_SERVICE`` calls :meth:`RigLoop.release_start` (a rig started
  with ``start.hold`` waits for it before sample 0).

The timing modes, the safety layer and the exit codes are the loop's (``docs/timing.md``). The
node never spins: the process that holds it owns the executor
(:func:`hoist_msgs_py.node_runtime.run_node`), and the node sets :attr:`RigNode.exit_code` when
the process should end (``exit_at_end``, ``exit_on_fault``, a backend error, a start timeout).
"""

from __future__ import annotations

import time
from typing import Any, Callable, Dict, Optional, Sequence, Union

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock as RclpyClock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from std_srvs.srv import Trigger

from hoist_msgs_py import contract
from hoist_msgs_py.cdr import encode_clock
from hoist_msgs_py.contract import CLOCK, DIAGNOSTICS, RIG_APPLIED, RIG_MEASUREMENT, VALVE_COMMAND
from hoist_msgs_py.node_runtime import (ParameterRuleError, declare, declare_executor,
                                        diagnostic_array, finite_rule, int_rule, one_of,
                                        quiet_at_shutdown, sample_publisher,
                                        sample_subscription, status)
from hoist_msgs_py.records import RecordCodec, RecordError, stamp_text
from hoist_msgs_py.ros_qos import qos_profile
from hoist_plant.backend import RigBackend
from hoist_plant.rig_loop import (EXIT_BACKEND_ERROR, EXIT_FAULT, EXIT_OK,  # noqa: F401
                                  EXIT_START_TIMEOUT, TIMING_MODES, RigLoop, RigLoopParams)
from hoist_plant.safety import SafetyConfigError, SafetyLimits

# name, default, rule, description (the descriptions are what `ros2 param describe` shows).
_PARAMS = (
    ('timing', 'lockstep', one_of(TIMING_MODES),
     "'lockstep': step when the command stamped k arrives (sim time); "
     "'realtime': step on a wall-clock tick of dt and apply the newest command"),
    ('command_timeout_s', 0.020, finite_rule('positive'),
     'watchdog, s of wall time without a fresh valve command '
     'before both valves go to 0 V and a fault latches (both timing modes)'),
    ('limits.voltage_max_v', 10.0, finite_rule('positive'),
     'valve command saturation, V (commands are clamped)'),
    ('limits.tension_max_n', 5000.0, finite_rule('positive'),
     'largest admissible rope tension |F_zi|, N'),
    ('limits.tension_difference_max_n', 2500.0, finite_rule('positive'),
     'largest admissible |F_z1 - F_z2|, N'),
    ('limits.pressure_max_pa', 16.0e6, finite_rule('positive'),
     'largest admissible chamber pressure and |load pressure|, Pa'),
    ('limits.stroke_max_m', 0.075, finite_rule('positive'),
     'largest admissible |cylinder position| from mid-stroke, m '
     '(the paper rig model: end stops at +-0.08 m)'),
    ('publish_clock', True, None, 'publish /clock = k * dt_s with every measurement'),
    ('clock_period_samples', 1, int_rule(1),
     'publish /clock with every n-th measurement only (1: every '
     'sample, as the contract has it; more saves transport work, bench/graph_lockstep.py)'),
    ('exit_at_end', False, None, 'exit 0 after the profile ends (else keep spinning idle)'),
    ('exit_on_fault', False, None,
     'exit with code 3 once a fault has latched and been reported '
     '(else hold the safe state until rig/reset_fault)'),
    ('max_steps', 0, int_rule(0),
     "stop the profile after this many samples (0: the backend's n_steps)"),
    ('diagnostics_period_s', 0.5, finite_rule('positive'),
     'period of the /diagnostics status, s of wall time'),
    ('start.measurement_subscribers', 0, int_rule(0),
     'before sample 0, wait until the measurement has this many matched subscriptions'),
    ('start.command_publishers', 0, int_rule(0),
     'before sample 0, wait until the valve command has this many matched publishers'),
    ('start.settle_s', 0.0, finite_rule('nonnegative'),
     'once the counts above are met, wait this long before sample 0, s'),
    ('start.timeout_s', 0.0, finite_rule('nonnegative'),
     'give up (exit 5) if the start counts are not met in this time, s (0: wait for ever)'),
    ('start.hold', False, None,
     'before sample 0, wait also for a call of rig/start (the graph runner calls it once the '
     'recorder has matched a publisher on every topic it records); start.timeout_s bounds it'),
    ('first_command_timeout_s', 0.0, finite_rule('nonnegative'),
     'lock-step: fault if the first command has not come this '
     'long after sample 0, s (0: wait for ever; the watchdog arms with the first command)'),
    ('realtime_warmup_samples', 0, int_rule(0),
     'real time: run the first samples lock-step so every node '
     'has run (and compiled) its core before the wall-clock tick starts; the rig is idle then'),
    ('exit_linger_s', 0.3, finite_rule('nonnegative'),
     'before exiting (exit_at_end, exit_on_fault) keep the node up this '
     'long so the last messages are delivered, s'),
)


def declare_rig_parameters(node: Any) -> RigLoopParams:
    """Declare, read and validate the rig parameters on ``node`` (plus ``executor``).

    Raises
    ------
    ParameterRuleError
        Naming the parameter and the rule it breaks.
    """
    v: Dict[str, Any] = {name: declare(node, name, default, description, rule=rule,
                                       read_only=True)
                         for name, default, rule, description in _PARAMS}
    node.executor_name = declare_executor(node)
    try:
        limits = SafetyLimits(
            voltage_max_v=v['limits.voltage_max_v'],
            command_timeout_s=v['command_timeout_s'],
            tension_max_n=v['limits.tension_max_n'],
            tension_difference_max_n=v['limits.tension_difference_max_n'],
            pressure_max_pa=v['limits.pressure_max_pa'],
            stroke_max_m=v['limits.stroke_max_m'])
    except SafetyConfigError as exc:
        name = str(exc).split(' ', 1)[0]
        pname = 'command_timeout_s' if name == 'command_timeout_s' else f'limits.{name}'
        raise ParameterRuleError(f'parameter {pname!r}: {exc}') from None
    return RigLoopParams(
        timing=v['timing'], limits=limits, publish_clock=v['publish_clock'],
        exit_at_end=v['exit_at_end'], exit_on_fault=v['exit_on_fault'],
        max_steps=v['max_steps'], diagnostics_period_s=v['diagnostics_period_s'],
        start_measurement_subscribers=v['start.measurement_subscribers'],
        start_command_publishers=v['start.command_publishers'],
        start_settle_s=v['start.settle_s'], start_timeout_s=v['start.timeout_s'],
        start_hold=v['start.hold'],
        first_command_timeout_s=v['first_command_timeout_s'],
        exit_linger_s=v['exit_linger_s'],
        realtime_warmup_samples=v['realtime_warmup_samples'],
        clock_period_samples=v['clock_period_samples'])


class RigNode(Node):
    """The rig: a backend behind the topic contract, with timing and safety.

    Parameters
    ----------
    backend : RigBackend or callable
        The backend, or ``factory(node) -> RigBackend`` called after the rig parameters are
        declared (so it can declare and read its own parameters on the node).
    clock : callable
        Wall clock for the watchdog and timing statistics (``time.monotonic``).
    **kwargs
        Passed to :class:`rclpy.node.Node` (``context``, ``parameter_overrides`` ...).

    Raises
    ------
    ParameterRuleError
        If a parameter is invalid (the message names it); the node is left to the caller
        (see :func:`hoist_msgs_py.node_runtime.run_node`).
    """

    def __init__(self, backend: Union[RigBackend, Callable[['RigNode'], RigBackend]],
                 clock: Callable[[], float] = time.monotonic, **kwargs: Any) -> None:
        kwargs.setdefault('namespace', contract.DEFAULT_NAMESPACE)
        super().__init__('rig', **kwargs)
        self.params = declare_rig_parameters(self)
        self.backend: RigBackend = backend if isinstance(backend, RigBackend) else backend(self)
        self._pub_y = sample_publisher(self, RIG_MEASUREMENT)      # serialized records
        self._pub_applied = sample_publisher(self, RIG_APPLIED)
        self._pub_clock = self.create_publisher(Clock, CLOCK.name, qos_profile(CLOCK.qos))
        self._pub_diag = self.create_publisher(DiagnosticArray, DIAGNOSTICS.name,
                                               qos_profile(DIAGNOSTICS.qos))
        self._sub_cmd = sample_subscription(self, VALVE_COMMAND,
                                            quiet_at_shutdown(self, self._on_command))
        self._cmd_codec = RecordCodec(VALVE_COMMAND)
        try:
            self.loop = RigLoop(self.backend, self.params, clock, self._publish_sample,
                                self._publish_applied, self._report, self._connections,
                                log=self.get_logger())
        except ValueError as exc:
            raise ParameterRuleError(str(exc)) from None
        self.create_service(Trigger, contract.RESET_FAULT_SERVICE,
                            quiet_at_shutdown(self, self._on_reset))
        self.create_service(Trigger, contract.ESTOP_SERVICE,
                            quiet_at_shutdown(self, self._on_estop))
        self.create_service(Trigger, contract.START_SERVICE,
                            quiet_at_shutdown(self, self._on_start))
        self._timer = self.create_timer(self.loop.tick_period_s,
                                        quiet_at_shutdown(self, self.loop.tick),
                                        clock=RclpyClock(clock_type=ClockType.STEADY_TIME))

    # ------------------------------------------------------------ what the loop holds
    @property
    def exit_code(self) -> Optional[int]:
        """The process's exit code once the rig is done (None while it runs)."""
        return self.loop.exit_code

    @property
    def k(self) -> int:
        """The current sample."""
        return self.loop.k

    @property
    def n_steps(self) -> Optional[int]:
        """Samples in the profile (known once the backend is open), None if endless."""
        return self.loop.n_steps

    @property
    def dt_s(self) -> float:
        """Sample period, s (the backend's, read again once it is open)."""
        return self.loop.dt_s

    @property
    def safety(self) -> Any:
        """The loop's :class:`hoist_plant.safety.SafetySupervisor`."""
        return self.loop.safety

    @property
    def state(self) -> str:
        """The loop's state (``starting``, ``running``, ``fault``, ``profile complete`` ...)."""
        return self.loop.state

    def destroy_node(self) -> None:
        """Release the backend, then the node."""
        self.loop.close()
        super().destroy_node()

    # ------------------------------------------------------------- callbacks
    def _on_command(self, msg: bytes) -> None:
        # Not node_runtime.SampleIntake: a non-finite command is the safety layer's to refuse
        # and count (rejected_nonfinite), and commands carry no order of their own to keep.
        try:
            stamp_ns, u = self._cmd_codec.decode(msg)
        except RecordError as exc:
            self.loop.reject_malformed(f'{exc} ({stamp_text(msg)})')
            return
        self.loop.command(u, contract.ns_to_sample(stamp_ns, self.loop.dt_s))

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response
                  ) -> Trigger.Response:
        response.success, response.message = self.loop.reset_fault()
        return response

    def _on_start(self, request: Trigger.Request, response: Trigger.Response
                  ) -> Trigger.Response:
        response.success, response.message = self.loop.release_start()
        return response

    def _on_estop(self, request: Trigger.Request, response: Trigger.Response
                  ) -> Trigger.Response:
        self.loop.estop()
        response.success, response.message = True, 'e-stop latched: valves at 0 V'
        return response

    # ------------------------------------------------------------ publishing
    def _connections(self) -> tuple:
        return self._pub_y.get_subscription_count(), self._sub_cmd.get_publisher_count()

    def _publish_sample(self, k: int, y: np.ndarray, with_clock: bool) -> None:
        """Publish y[k], then /clock = k dt (the measurement first: the graph waits on it)."""
        stamp_ns = contract.stamp_to_ns(k, self.loop.dt_s)
        self._pub_y.publish(stamp_ns, y)
        if with_clock:
            self._pub_clock.publish(encode_clock(stamp_ns))       # serialized, as the samples

    def _publish_applied(self, k: int, values: Sequence[float]) -> None:
        self._pub_applied.publish(contract.stamp_to_ns(k, self.loop.dt_s), values)

    def _report(self, level: str, message: str, values: Dict[str, Any], k: int) -> None:
        st = status(f'{self.get_fully_qualified_name()}: rig', level, message, values,
                    hardware_id=type(self.backend).__name__)
        self._pub_diag.publish(diagnostic_array(contract.stamp_to_ns(k, self.loop.dt_s),
                                                [st]))
