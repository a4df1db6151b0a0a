"""The rig node shared by ``rig_sim`` and ``rig_driver``: parameters, topics, services.

The node is handed a :class:`hoist_plant.backend.RigBackend` (or a factory that builds one from
the node's own parameters) and wires a :class:`hoist_plant.rig_loop.RigLoop` to the topic
contract (the control_toolbox ``PidROS`` half; the loop is the ``Pid`` half):

- the ``VALVE_COMMAND`` subscription feeds :meth:`RigLoop.command` (in lock-step the command
  stamped k steps the rig from inside the callback);
- a steady-clock timer calls :meth:`RigLoop.tick` (period dt in real time, at most 5 ms in
  lock-step);
- the loop publishes ``RIG_MEASUREMENT`` y[k], ``/clock`` = k dt, ``RIG_APPLIED`` and the
  ``/diagnostics`` status through the callables this node gives it; with each status the node
  publishes the same facts typed, for programs: ``RIG_STATISTICS`` (progress, counters,
  timing statistics as numbers) and, when it changes, ``RIG_ERROR`` (why the rig is in error,
  empty while it is not); both latched (transient local), never per sample;
- ``RESET_FAULT_SERVICE`` and ``ESTOP_SERVICE`` call :meth:`RigLoop.reset_fault` and
  :meth:`RigLoop.estop`; ``START_SERVICE`` calls :meth:`RigLoop.release_start` (a rig started
  with ``start.hold`` waits for it before sample 0).

The timing modes, the safety layer and the exit codes are the loop's (``docs/timing.md``). The
node never spins: the process that holds it owns the executor
(:func:`hoist_msgs_py.node_runtime.run_node`), and the node sets :attr:`RigNode.exit_code` when
the process should end (``exit_at_end``, ``exit_on_fault``, a backend error, a start timeout).

The node is a managed (lifecycle) node, ``rclpy.lifecycle.LifecycleNode``, with the standard
services ``rig/change_state``, ``rig/get_state``, ``rig/get_available_states``,
``rig/get_available_transitions`` and ``rig/get_transition_graph`` (lifecycle_msgs):

- *unconfigured*: the backend is closed (no session with a target), valves at 0 V;
- **configure**: a fresh :class:`RigLoop` opens the backend (``rig_driver``: socket and the
  RESET / INFO handshake; ``rig_sim``: the model reset to sample 0, its kernels loaded). A
  failure (target unreachable, handshake refused) logs an error naming the cause, reports it
  on ``/diagnostics`` (ERROR) and returns FAILURE: the node stays *unconfigured*;
- *inactive*: no sample is stepped or published (no measurement, ``/clock`` or applied
  record), valve commands are ignored (counted, ``commands_while_inactive``), 0 V;
- **activate**: commands are applied (the loop waits for the graph before sample 0 the first
  time, and carries on at the sample it stood at after a deactivation);
- **deactivate**: back to 0 V (one last backend step at 0 V if a command was applied, its
  ``RIG_APPLIED`` record in the safe state), then *inactive*;
- **cleanup** closes the backend (*unconfigured*); **shutdown** closes it from any state.

Each lifecycle state holds the loop in the loop states
:data:`hoist_plant.rig_states.LIFECYCLE_STATES` gives it (``docs/architecture.md``, "The rig
loop's states"): the timer ticks the loop unless it is ``OPEN`` or ``CLOSED`` (unconfigured,
finalized), and configure builds a fresh loop unless it is ``OPEN``.

A transition the current state does not have (configure while active, an unknown id) is
answered ``success = false`` and the node stays where it is, as rclcpp does
(:class:`hoist_msgs_py.managed_node.ManagedNode`; rclpy's own node raises there and the
process died).

``/diagnostics`` (status ``rig: safety``) is published in every state, with the lifecycle
state in ``lifecycle_state``. With the parameter ``autostart`` the node configures and
activates itself at its first timer tick (from whatever state a request already took it to),
and a failed configure then ends the process with
:data:`EXIT_BACKEND_ERROR` (4), as before the node was managed: the graph runner and the tests
start the rig that way. ``rig_sim`` autostarts by default, ``rig_driver`` does not (a real rig
is brought up step by step, ``docs/real-rig.md``; ``hoist-lifecycle`` drives the transitions).
"""

from __future__ import annotations

import math
import time
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple, Union

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock as RclpyClock, ClockType
from rclpy.lifecycle import LifecycleState, TransitionCallbackReturn
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger

from hoist_msgs_py import contract
from hoist_msgs_py.cdr import encode_clock
from hoist_msgs_py.contract import (CLOCK, DIAGNOSTICS, RIG_APPLIED, RIG_BACKEND, RIG_ERROR,
                                    RIG_MEASUREMENT, RIG_STATISTICS, VALVE_COMMAND)
from hoist_msgs_py.managed_node import ManagedNode
from hoist_msgs_py.node_runtime import (ParameterRuleError, declare, declare_executor,
                                        diagnostic_array, finite_rule, freeze_start_up,
                                        int_rule, memory_locked, one_of, quiet_at_shutdown,
                                        sample_publisher, sample_subscription, status,
                                        thread_rt_priority)
from hoist_msgs_py.records import RecordCodec, RecordError, stamp_text
from hoist_msgs_py.ros_qos import qos_profile
from hoist_plant.backend import RigBackend, RigBackendError
from hoist_plant.rig_loop import (EXIT_BACKEND_ERROR, EXIT_FAULT, EXIT_OK,  # noqa: F401
                                  EXIT_START_TIMEOUT, TIMING_MODES, RigLoop, RigLoopParams)
from hoist_plant.rig_states import RigState
from hoist_plant.safety import SafetyConfigError, SafetyLimits

# The loop states of an unconfigured or finalized node (rig_states.LIFECYCLE_STATES); module
# globals, compared in every tick.
_OPEN, _CLOSED = RigState.OPEN, RigState.CLOSED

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
    ('diagnostics_period_s', contract.DIAGNOSTIC_PERIOD_S, finite_rule('positive'),
     'period of the /diagnostics status, s of wall time (a fault, a reset and every '
     'lifecycle transition are reported at once)'),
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


#: ``RIG_STATISTICS`` channels taken from a status value of another name, times a scale (the
#: status shows ms and us, the typed record carries SI).
_STATISTIC_OF = {'latency_p50_s': ('latency_p50_ms', 1e-3),
                 'latency_p99_s': ('latency_p99_ms', 1e-3),
                 'latency_max_s': ('latency_max_ms', 1e-3),
                 'step_publish_s': ('step_publish_us', 1e-6),
                 'step_wait_command_s': ('step_wait_command_us', 1e-6),
                 'step_apply_s': ('step_apply_us', 1e-6),
                 'step_backend_s': ('step_backend_us', 1e-6)}


def statistics_record(values: Dict[str, Any]) -> List[float]:
    """Return the ``RIG_STATISTICS`` values, in contract order, of the rig's status values.

    ``values`` are the typed values the status is built from (numbers, booleans, None, before
    any formatting); a channel they lack, or hold None or text for, is NaN.
    """
    out = []
    for name in RIG_STATISTICS.channel_names:
        key, scale = _STATISTIC_OF.get(name, (name, 1.0))
        v = values.get(key)
        out.append(float(v) * scale if isinstance(v, (int, float, np.number)) else math.nan)
    return out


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


class RigNode(ManagedNode):
    """The rig: a backend behind the topic contract, with timing, safety and a lifecycle.

    Parameters
    ----------
    backend : RigBackend or callable
        The backend, or ``factory(node) -> RigBackend`` called after the rig parameters are
        declared (so it can declare and read its own parameters on the node). It is opened at
        the lifecycle transition *configure*, not here.
    clock : callable
        Wall clock for the watchdog and timing statistics (``time.monotonic``).
    autostart : bool
        Default of the ``autostart`` parameter (configure and activate at the first tick).
    **kwargs
        Passed to :class:`rclpy.lifecycle.LifecycleNode` (``context``,
        ``parameter_overrides`` ...).

    Raises
    ------
    ParameterRuleError
        If a parameter is invalid (the message names it); the node is left to the caller
        (see :func:`hoist_msgs_py.node_runtime.run_node`).
    """

    def __init__(self, backend: Union[RigBackend, Callable[['RigNode'], RigBackend]],
                 clock: Callable[[], float] = time.monotonic, autostart: bool = True,
                 **kwargs: Any) -> None:
        kwargs.setdefault('namespace', contract.DEFAULT_NAMESPACE)
        super().__init__('rig', **kwargs)
        self.params = declare_rig_parameters(self)
        self.autostart: bool = declare(
            self, 'autostart', bool(autostart),
            'configure and activate at start (a failed configure then exits 4); false: stay '
            'unconfigured until a lifecycle transition is requested (rig/change_state)',
            read_only=True)
        self.backend: RigBackend = backend if isinstance(backend, RigBackend) else backend(self)
        self._clock = clock
        self._pub_y = sample_publisher(self, RIG_MEASUREMENT)      # serialized records
        self._pub_applied = sample_publisher(self, RIG_APPLIED)
        self._pub_clock = self.create_publisher(Clock, CLOCK.name, qos_profile(CLOCK.qos))
        self._pub_diag = self.create_publisher(DiagnosticArray, DIAGNOSTICS.name,
                                               qos_profile(DIAGNOSTICS.qos))
        self._pub_stats = sample_publisher(self, RIG_STATISTICS)       # latched, typed facts
        self._pub_error = self.create_publisher(String, RIG_ERROR.name, qos_profile(RIG_ERROR.qos))
        self._pub_backend = self.create_publisher(JointState, RIG_BACKEND.name,
                                                  qos_profile(RIG_BACKEND.qos))
        self._error_sent: Optional[str] = None
        self._sub_cmd = sample_subscription(self, VALVE_COMMAND,
                                            quiet_at_shutdown(self, self._on_command))
        self._cmd_codec = RecordCodec(VALVE_COMMAND)
        self.loop = self._new_loop()
        self.loop.warm_up()                # compiled now, not in the first tick
        self._exit_code: Optional[int] = None
        self._autostart_pending = self.autostart
        self._configure_error = ''
        self._ignored_inactive = 0
        self._t_idle_diag = -float('inf')
        self.create_service(Trigger, contract.RESET_FAULT_SERVICE,
                            quiet_at_shutdown(self, self._on_reset))
        self.create_service(Trigger, contract.ESTOP_SERVICE,
                            quiet_at_shutdown(self, self._on_estop))
        self.create_service(Trigger, contract.START_SERVICE,
                            quiet_at_shutdown(self, self._on_start))
        self._timer = self.create_timer(self.loop.tick_period_s,
                                        quiet_at_shutdown(self, self._on_tick),
                                        clock=RclpyClock(clock_type=ClockType.STEADY_TIME))

    def _new_loop(self) -> RigLoop:
        try:
            return RigLoop(self.backend, self.params, self._clock, self._publish_sample,
                           self._publish_applied, self._report, self._connections,
                           log=self.get_logger())
        except ValueError as exc:
            raise ParameterRuleError(str(exc)) from None

    # ------------------------------------------------------------ what the loop holds
    @property
    def exit_code(self) -> Optional[int]:
        """The process's exit code once the rig is done (None while it runs)."""
        return self._exit_code if self._exit_code is not None else self.loop.exit_code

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
    def state(self) -> RigState:
        """The loop's :class:`~hoist_plant.rig_states.RigState` (one of the lifecycle state's).

        :data:`hoist_plant.rig_states.LIFECYCLE_STATES` lists the loop states of each lifecycle
        state.
        """
        return self.loop.state

    @property
    def lifecycle_state(self) -> str:
        """The lifecycle state's label (``unconfigured``, ``inactive``, ``active`` ...)."""
        return str(self._state_machine.current_state[1])

    def destroy_node(self) -> None:
        """Release the backend, then the node."""
        self.loop.close()
        super().destroy_node()

    # ------------------------------------------------------------- lifecycle
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Open the backend in a fresh loop; FAILURE (still unconfigured) if it cannot."""
        if self.loop.state is not _OPEN:     # a loop is opened once
            self.loop = self._new_loop()
        try:
            self.loop.open()
        except RigBackendError as exc:
            self.loop.close()
            self._configure_error = f'configure failed: {exc}'
            self.get_logger().error(f'{self._configure_error}; the rig stays unconfigured, '
                                    'valves at 0 V')
            self._error_sent = None             # every refusal is sent, the same text or not
            self._publish_idle_status(force=True)
            return TransitionCallbackReturn.FAILURE
        self._configure_error = ''
        # The backend was opened now (autostart: in the first tick, after the process froze
        # its start-up): its objects join the frozen ones, as the process froze its own.
        freeze_start_up(only_if_frozen=True)
        n = self.loop.n_steps
        self.get_logger().info(f'configured ({self.backend.hardware_id}, dt = '
                               f'{self.loop.dt_s * 1e3:g} ms, '
                               f'{n if n is not None else "endless"} samples): inactive, '
                               'valves at 0 V')
        self.loop.publish_status(force=True)
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Apply commands from now on."""
        self.loop.activate()
        self.get_logger().info('activated: valve commands are applied')
        self.loop.publish_status(force=True)
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Back to 0 V (one last 0 V step if a command was applied); ERROR if that fails."""
        try:
            self.loop.deactivate()
        except RigBackendError as exc:
            self.get_logger().error(f'deactivate: the 0 V step failed ({exc}); closing the '
                                    "backend, the valves are the target's watchdog's")
            return TransitionCallbackReturn.ERROR
        self.get_logger().info(f'deactivated at sample {self.loop.k}: valves at 0 V')
        self.loop.publish_status(force=True)
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Close the backend (a driver: STOP and the socket)."""
        self.loop.close()
        self.get_logger().info('cleaned up: backend closed, unconfigured')
        self._publish_idle_status(force=True)
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Go to 0 V if active, close the backend."""
        if state.label == 'active':
            try:
                self.loop.deactivate()
            except RigBackendError as exc:
                self.get_logger().error(f'shutdown: the 0 V step failed ({exc})')
        self.loop.close()
        self.get_logger().info('shut down: backend closed')
        self._publish_idle_status(force=True)
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Close the backend; the node goes to unconfigured."""
        self.loop.close()
        return TransitionCallbackReturn.SUCCESS

    def _on_tick(self) -> None:
        if self._autostart_pending:
            self._autostart_pending = False
            self._autostart()
            return
        state = self.loop.state
        if state is not _OPEN and state is not _CLOSED:    # inactive or active
            self.loop.tick()
        else:
            self._publish_idle_status()

    def _autostart(self) -> None:
        """Configure and activate, from where a request may have taken the node already.

        A failed configure ends the process with 4.
        """
        if self.lifecycle_state == 'unconfigured':
            if self.trigger_configure() != TransitionCallbackReturn.SUCCESS:
                self.get_logger().error(f'backend error: {self._configure_error} (autostart)')
                self._exit_code = EXIT_BACKEND_ERROR
                return
        if self.lifecycle_state == 'inactive':
            self.trigger_activate()
        elif self.lifecycle_state != 'active':
            self.get_logger().warning(f'autostart: left {self.lifecycle_state!r} alone')

    # ------------------------------------------------------------- callbacks
    def _on_command(self, msg: bytes) -> None:
        # Not node_runtime.SampleIntake: a non-finite command is the safety layer's to refuse
        # and count (rejected_nonfinite), and commands carry no order of their own to keep.
        if self.lifecycle_state != 'active':
            self._ignored_inactive += 1
            return
        try:
            stamp_ns, u = self._cmd_codec.decode(msg)
        except RecordError as exc:
            self.loop.reject_malformed(f'{exc} ({stamp_text(msg)})')
            return
        self.loop.command(u, contract.ns_to_sample(stamp_ns, self.loop.dt_s))

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response
                  ) -> Trigger.Response:
        return self._answer(response, self.loop.reset_fault,
                            ('unconfigured', 'shuttingdown', 'finalized'), 'nothing to reset')

    def _on_start(self, request: Trigger.Request, response: Trigger.Response
                  ) -> Trigger.Response:
        return self._answer(response, self.loop.release_start, ('shuttingdown', 'finalized'),
                            'the rig runs no more samples')

    def _answer(self, response: Trigger.Response, action: Any, refused_in: Tuple[str, ...],
                why: str) -> Trigger.Response:
        """Answer a Trigger: ``why`` in the states ``refused_in``, else what ``action()`` says."""
        state = self.lifecycle_state
        if state in refused_in:
            response.success, response.message = False, f'{state}: {why}'
        else:
            response.success, response.message = action()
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

    def _publish_idle_status(self, force: bool = False) -> None:
        """Report the status while unconfigured or finalized (else the loop reports it)."""
        now = self._clock()
        if not force and now - self._t_idle_diag < self.params.diagnostics_period_s:
            return
        self._t_idle_diag = now
        state = ('finalized' if self.lifecycle_state in ('shuttingdown', 'finalized')
                 else 'unconfigured')
        if self._configure_error and state == 'unconfigured':
            self._report('error', self._configure_error, {'state': state}, self.k)
        else:
            self._report('ok', f'{state}: backend closed, valves at 0 V', {'state': state},
                         self.k)

    def _report(self, level: str, message: str, values: Dict[str, Any], k: int) -> None:
        values = dict(values, lifecycle_state=self.lifecycle_state,
                      commands_while_inactive=self._ignored_inactive,
                      rt_priority=thread_rt_priority(), memory_locked=memory_locked())
        st = status(self.get_name(), contract.RIG_STATUS.task, level, message, values,
                    hardware_id=self.backend.hardware_id)
        stamp_ns = contract.stamp_to_ns(k, self.loop.dt_s)
        self._pub_diag.publish(diagnostic_array(stamp_ns, [st]))
        self._publish_facts(level, message, values, k, stamp_ns)

    def _publish_facts(self, level: str, message: str, values: Dict[str, Any], k: int,
                       stamp_ns: int) -> None:
        """Publish the status's facts typed: statistics, backend counters, error if changed."""
        c = self.loop.safety.counters
        facts = dict(values, sample_index=k, n_steps=self.loop.n_steps,
                     profile_complete=int(self.loop.status_text == 'profile complete'),
                     safe_state=int(self.loop.safety.faulted), faults=sum(c.faults.values()),
                     commands=c.commands, rejected_nonfinite=c.rejected_nonfinite,
                     rejected_malformed=self.loop.malformed, clamped=c.clamped, stale=c.stale,
                     future=c.future, memory_locked=int(bool(values.get('memory_locked'))))
        self._pub_stats.publish(stamp_ns, statistics_record(facts))
        counters = {key: float(v) for key, v in self.backend.diagnostics().items()
                    if isinstance(v, (int, float, np.number))}
        if counters:
            msg = JointState(name=list(counters), position=list(counters.values()))
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
            self._pub_backend.publish(msg)
        error = message if level == 'error' else ''
        if error != self._error_sent:
            self._error_sent = error
            self._pub_error.publish(String(data=error))
