"""The rig node shared by ``rig_sim`` and ``rig_driver``: timing, safety, diagnostics, topics.

The node is handed a :class:`hoist_plant.backend.RigBackend` (or a factory that builds one from
the node's own parameters) and owns everything else:

- **Lock-step** (``timing: lockstep``): publish ``RIG_MEASUREMENT`` y[k] and ``/clock`` = k dt,
  wait until the ``VALVE_COMMAND`` stamped k arrives, apply it, step to k + 1. Sim time only
  advances when the loop closes, so a scenario and seed give the same numbers at any load.
- **Real time** (``timing: realtime``): step on a wall-clock tick of dt, apply the newest
  command, and track the age of the applied command and the sample-to-command latency.
- ``RIG_APPLIED`` is published for every sample in both modes.
- Safety through :class:`hoist_plant.safety.SafetySupervisor`: clamp, NaN/inf rejection,
  watchdog on wall time in both modes, limits, e-stop and reset services, latched faults.
  In lock-step a latched fault **stops** the rig at sample k (valves 0 V, no further samples,
  sim time frozen) until ``RESET_FAULT_SERVICE`` is called, after which y[k] is published
  again; with ``exit_on_fault`` the process exits with code 3 instead. In real time the rig
  keeps ticking with 0 V. See ``docs/timing.md``.
- Status, faults and timing statistics on ``/diagnostics``.

The node runs its own loop over ``executor.spin_once(timeout_sec=...)`` (see :meth:`run`), so
that a step never waits on a timer: the loop wakes on the command and steps at once.
"""

from __future__ import annotations

import math
import signal
import time
from dataclasses import dataclass
from typing import Any, Callable, List, Optional, Tuple, Union

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.exceptions import InvalidParameterTypeException, ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from hoist_msgs_py import contract
from hoist_msgs_py.contract import CLOCK, DIAGNOSTICS, RIG_APPLIED, RIG_MEASUREMENT, VALVE_COMMAND
from hoist_msgs_py.records import RecordError, from_msg, sample_of, to_msg
from hoist_msgs_py.ros_qos import qos_profile
from hoist_plant.backend import RigBackend, RigBackendError
from hoist_plant.safety import SafetyConfigError, SafetyLimits, SafetySupervisor

#: Exit codes of a rig process.
EXIT_OK = 0
EXIT_BAD_PARAMETER = 2
EXIT_FAULT = 3
EXIT_BACKEND_ERROR = 4
EXIT_START_TIMEOUT = 5

TIMING_MODES = ('lockstep', 'realtime')
#: Watchdog time during the lock-step warm-up of a real-time run, s (sim time is frozen then).
WARMUP_WATCHDOG_S = 2.0
EXECUTORS = ('events', 'single_threaded')


def quiet_sigint() -> None:
    """Make SIGINT end the rig loop at its next spin instead of raising in a callback.

    Call before ``rclpy.init``. rclpy's own handler (installed by ``init``) shuts the context
    down and then chains to the Python handler installed here, which does nothing: the
    default one raises KeyboardInterrupt wherever Python happens to be, often inside a
    subscription callback, where the executor logs it as a FATAL error with a traceback. The
    loop instead sees the shut-down context in :meth:`RigNode._spin` and the process exits 0.
    """
    signal.signal(signal.SIGINT, _on_sigint)


def _on_sigint(signum: int, frame: Any) -> None:
    """Python-level SIGINT handler of the rig: rclpy has already shut the context down."""


class RigParameterError(ValueError):
    """A rig parameter is invalid; the message names it."""


@dataclass(frozen=True)
class RigNodeParams:
    """The rig node's validated parameters (see :meth:`RigNode.declare_rig_parameters`)."""

    timing: str
    limits: SafetyLimits
    publish_clock: bool
    exit_at_end: bool
    exit_on_fault: bool
    max_steps: int
    diagnostics_period_s: float
    start_measurement_subscribers: int
    start_command_publishers: int
    start_settle_s: float
    start_timeout_s: float
    first_command_timeout_s: float
    exit_linger_s: float
    executor: str
    realtime_warmup_samples: int
    clock_period_samples: int


# name, default, description (the descriptions are what `ros2 param describe` shows).
_PARAMS = (
    ('timing', 'lockstep', "'lockstep': step when the command stamped k arrives (sim time); "
     "'realtime': step on a wall-clock tick of dt and apply the newest command"),
    ('command_timeout_s', 0.020, 'watchdog, s of wall time without a fresh valve command '
     'before both valves go to 0 V and a fault latches (both timing modes)'),
    ('limits.voltage_max_v', 10.0, 'valve command saturation, V (commands are clamped)'),
    ('limits.tension_max_n', 5000.0, 'largest admissible rope tension |F_zi|, N'),
    ('limits.tension_difference_max_n', 2500.0, 'largest admissible |F_z1 - F_z2|, N'),
    ('limits.pressure_max_pa', 16.0e6, 'largest admissible chamber pressure and |load '
     'pressure|, Pa'),
    ('limits.stroke_max_m', 0.075, 'largest admissible |cylinder position| from mid-stroke, m '
     '(the paper rig model: end stops at +-0.08 m)'),
    ('publish_clock', True, 'publish /clock = k * dt_s with every measurement'),
    ('clock_period_samples', 1, 'publish /clock with every n-th measurement only (1: every '
     'sample, as the contract has it; more saves transport work, bench/graph_lockstep.py)'),
    ('exit_at_end', False, 'exit 0 after the profile ends (else keep spinning idle)'),
    ('exit_on_fault', False, 'exit with code 3 once a fault has latched and been reported '
     '(else hold the safe state until rig/reset_fault)'),
    ('max_steps', 0, "stop the profile after this many samples (0: the backend's n_steps)"),
    ('diagnostics_period_s', 0.5, 'period of the /diagnostics status, s of wall time'),
    ('start.measurement_subscribers', 0, 'before sample 0, wait until the measurement has this '
     'many matched subscriptions'),
    ('start.command_publishers', 0, 'before sample 0, wait until the valve command has this '
     'many matched publishers'),
    ('start.settle_s', 0.0, 'once the counts above are met, wait this long before sample 0, s'),
    ('start.timeout_s', 0.0, 'give up (exit 5) if the start counts are not met in this time, '
     's (0: wait for ever)'),
    ('first_command_timeout_s', 0.0, 'lock-step: fault if the first command has not come this '
     'long after sample 0, s (0: wait for ever; the watchdog arms with the first command)'),
    ('realtime_warmup_samples', 0, 'real time: run the first samples lock-step so every node '
     'has run (and compiled) its core before the wall-clock tick starts; the rig is idle then'),
    ('executor', 'events', "executor of the rig's loop: 'events' (rclpy.experimental."
     "EventsExecutor) or 'single_threaded'"),
    ('exit_linger_s', 0.3, 'before exiting (exit_at_end, exit_on_fault) keep the node up this '
     'long so the last messages are delivered, s'),
)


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
    RigParameterError
        If a parameter is invalid (the message names it).
    """

    def __init__(self, backend: Union[RigBackend, Callable[['RigNode'], RigBackend]],
                 clock: Callable[[], float] = time.monotonic, **kwargs: Any) -> None:
        kwargs.setdefault('namespace', contract.DEFAULT_NAMESPACE)
        super().__init__('rig', **kwargs)
        self._wall = clock
        try:
            self.params = self.declare_rig_parameters()
            self.backend: RigBackend = (backend if isinstance(backend, RigBackend)
                                        else backend(self))
            self.dt_s = float(self.backend.dt_s)
            if not (math.isfinite(self.dt_s) and self.dt_s > 0):
                raise RigParameterError(f'backend dt_s must be > 0, got {self.dt_s!r}')
        except RigParameterError:
            # Not destroyed here: see hoist_msgs_py.process.refuse_and_exit.
            raise
        # Provisional until run() has opened the backend (a driver learns both from its
        # target's handshake): see _read_backend_timing.
        self.n_steps: Optional[int] = self._profile_length()
        self.safety = SafetySupervisor(self.params.limits, clock, self._command_window())

        sample_qos = qos_profile(contract.SAMPLE_QOS)
        self._pub_y = self.create_publisher(JointState, RIG_MEASUREMENT.name, sample_qos)
        self._pub_applied = self.create_publisher(JointState, RIG_APPLIED.name, sample_qos)
        self._pub_clock = self.create_publisher(Clock, CLOCK.name, qos_profile(CLOCK.qos))
        self._pub_diag = self.create_publisher(DiagnosticArray, DIAGNOSTICS.name,
                                               qos_profile(DIAGNOSTICS.qos))
        self._sub_cmd = self.create_subscription(JointState, VALVE_COMMAND.name,
                                                 self._on_command, sample_qos)
        self.create_service(Trigger, contract.RESET_FAULT_SERVICE, self._on_reset)
        self.create_service(Trigger, contract.ESTOP_SERVICE, self._on_estop)

        # Message templates: names filled once by records.to_msg, values refreshed per sample.
        self._msg_y = to_msg(RIG_MEASUREMENT, 0, [0.0] * len(RIG_MEASUREMENT.channels))
        self._msg_applied = to_msg(RIG_APPLIED, 0, [0.0] * len(RIG_APPLIED.channels))
        self._msg_clock = Clock()

        self.k = 0
        self.state = 'starting'
        self.malformed = 0
        self._cmd_stamp: Optional[int] = None        # newest valid command's sample
        self._t_pub: dict = {}                      # k -> wall time y[k] was published
        self._latency_s: List[float] = []            # sample-to-command latencies received
        self._ages: List[int] = []                   # age of the applied command, per sample
        self._lat_of_k: dict = {}                   # k -> latency of the command stamped k
        self._overruns = 0
        self._t_last_diag = -math.inf
        self._t_run0: Optional[float] = None
        # Lock-step time per step, s summed: publish y+clock, wait for the command (k >= 1),
        # apply (safety + RIG_APPLIED), backend step + limit check.
        self._profile_s = [0.0, 0.0, 0.0, 0.0]
        self._rt_from = (0, 0)          # real time: statistics from the end of the warm-up
        self._reset_requested = False
        self.executor_: Optional[Any] = None

    def _profile_length(self) -> Optional[int]:
        n = self.backend.n_steps
        if self.params.max_steps > 0:
            n = self.params.max_steps if n is None else min(n, self.params.max_steps)
        return n

    def _read_backend_timing(self) -> None:
        """Take ``dt_s`` and ``n_steps`` from the backend once it is open.

        Raises
        ------
        RigBackendError
            If the opened backend's ``dt_s`` is not a finite number > 0.
        """
        dt_s = float(self.backend.dt_s)
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise RigBackendError(f'backend dt_s must be > 0 after open(), got {dt_s!r}')
        self.dt_s = dt_s
        self.n_steps = self._profile_length()
        self.safety.max_lag_samples = self._command_window()

    def _command_window(self) -> int:
        """Return how many samples old a command may be: the watchdog time, at least one."""
        return max(1, math.ceil(self.params.limits.command_timeout_s / self.dt_s))

    # ------------------------------------------------------------ parameters
    def declare_rig_parameters(self) -> RigNodeParams:
        """Declare, read and validate the rig parameters.

        Raises
        ------
        RigParameterError
            Naming the parameter and the rule it breaks.
        """
        v = {}
        for name, default, description in _PARAMS:
            try:
                self.declare_parameter(name, default, ParameterDescriptor(
                    description=description, read_only=True))
            except (InvalidParameterTypeException, ParameterException) as exc:
                raise RigParameterError(f'parameter {name!r}: {exc} (expected a '
                                        f'{type(default).__name__}, e.g. {default!r})') from None
            v[name] = self.get_parameter(name).value
        if v['timing'] not in TIMING_MODES:
            raise RigParameterError(f"parameter 'timing' must be one of {', '.join(TIMING_MODES)}"
                                    f", got {v['timing']!r}")
        if v['clock_period_samples'] < 1:
            raise RigParameterError("parameter 'clock_period_samples' must be >= 1, "
                                    f"got {v['clock_period_samples']!r}")
        if v['executor'] not in EXECUTORS:
            raise RigParameterError(f"parameter 'executor' must be one of {', '.join(EXECUTORS)}"
                                    f", got {v['executor']!r}")
        for name in ('max_steps', 'start.measurement_subscribers', 'start.command_publishers',
                     'realtime_warmup_samples'):
            if v[name] < 0:
                raise RigParameterError(f'parameter {name!r} must be >= 0, got {v[name]!r}')
        for name in ('start.settle_s', 'start.timeout_s', 'first_command_timeout_s',
                     'exit_linger_s'):
            if not (math.isfinite(v[name]) and v[name] >= 0):
                raise RigParameterError(f'parameter {name!r} must be finite and >= 0, '
                                        f'got {v[name]!r}')
        if not (math.isfinite(v['diagnostics_period_s']) and v['diagnostics_period_s'] > 0):
            raise RigParameterError("parameter 'diagnostics_period_s' must be > 0, "
                                    f"got {v['diagnostics_period_s']!r}")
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
            raise RigParameterError(f'parameter {pname!r}: {exc}') from None
        return RigNodeParams(
            timing=v['timing'], limits=limits, publish_clock=v['publish_clock'],
            exit_at_end=v['exit_at_end'], exit_on_fault=v['exit_on_fault'],
            max_steps=v['max_steps'], diagnostics_period_s=v['diagnostics_period_s'],
            start_measurement_subscribers=v['start.measurement_subscribers'],
            start_command_publishers=v['start.command_publishers'],
            start_settle_s=v['start.settle_s'], start_timeout_s=v['start.timeout_s'],
            first_command_timeout_s=v['first_command_timeout_s'],
            exit_linger_s=v['exit_linger_s'], executor=v['executor'],
            realtime_warmup_samples=v['realtime_warmup_samples'],
            clock_period_samples=v['clock_period_samples'])

    # ------------------------------------------------------------- callbacks
    def _on_command(self, msg: JointState) -> None:
        now = self._wall()
        try:
            _, u = from_msg(VALVE_COMMAND, msg)
        except RecordError as exc:
            self.malformed += 1
            if self.malformed <= 5:
                self.get_logger().warning(f'malformed valve command rejected: {exc}')
            return
        j = sample_of(msg, self.dt_s)
        if not self.safety.command(u, j, now_k=self.k):
            return
        self._cmd_stamp = j
        t_pub = self._t_pub.pop(j, None)
        if t_pub is not None:
            lat = now - t_pub
            self._latency_s.append(lat)
            self._lat_of_k[j] = lat

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response
                  ) -> Trigger.Response:
        ok, message = self.safety.reset()
        response.success, response.message = ok, message
        self.get_logger().info(f'reset_fault: {message}')
        if ok:
            self._reset_requested = True
        self._publish_diagnostics(force=True)
        return response

    def _on_estop(self, request: Trigger.Request, response: Trigger.Response
                  ) -> Trigger.Response:
        self.safety.estop()
        response.success, response.message = True, 'e-stop latched: valves at 0 V'
        self.get_logger().error('e-stop requested: valves at 0 V, fault latched')
        self._publish_diagnostics(force=True)
        return response

    # ------------------------------------------------------------ publishing
    def _publish_sample(self, k: int, y: np.ndarray) -> None:
        """Publish y[k], then /clock = k dt (the measurement first: the loop waits on it)."""
        stamp_ns = contract.stamp_to_ns(k, self.dt_s)
        sec, nsec = divmod(stamp_ns, 1_000_000_000)
        m = self._msg_y
        m.header.stamp.sec, m.header.stamp.nanosec = sec, nsec
        m.position = y.tolist()
        self._t_pub[k] = self._wall()
        self._pub_y.publish(m)
        if self.params.publish_clock and k % self.params.clock_period_samples == 0:
            c = self._msg_clock
            c.clock.sec, c.clock.nanosec = sec, nsec
            self._pub_clock.publish(c)
        if len(self._t_pub) > 4096:                   # commands that never came
            for old in sorted(self._t_pub)[:2048]:
                del self._t_pub[old]

    def _publish_applied(self, k: int, u: np.ndarray, lockstep: bool = False) -> None:
        """Publish RIG_APPLIED of sample k.

        ``command_latency_s`` is NaN for a sample stepped lock-step (the rig waited for the
        command, so the latency is a wall-clock fact of no meaning for the sample, and a bag of
        a lock-step run stays bit-identical run to run); the latency statistics are kept for
        ``/diagnostics`` in both modes.
        """
        age = -1 if self._cmd_stamp is None else k - self._cmd_stamp
        lat = self._lat_of_k.pop(k, math.nan)
        if lockstep:
            lat = math.nan
        self._ages.append(age)
        m = self._msg_applied
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(contract.stamp_to_ns(k, self.dt_s),
                                                            1_000_000_000)
        m.position = [float(u[0]), float(u[1]), float(age), lat,
                      1.0 if self.safety.faulted else 0.0]
        self._pub_applied.publish(m)
        if len(self._lat_of_k) > 4096:
            self._lat_of_k.clear()

    def timing_stats(self) -> dict:
        """Return the timing statistics so far (latency quantiles, command ages, overruns)."""
        i_age, i_lat = self._rt_from
        lat = np.asarray(self._latency_s[i_lat:])
        ages = np.asarray(self._ages[i_age:])
        valid = ages[ages >= 0] if ages.size else ages
        out = {'latency_n': int(lat.size), 'overruns': self._overruns,
               'ticks': int(ages.size)}
        if lat.size:
            out.update(latency_p50_ms=float(np.percentile(lat, 50) * 1e3),
                       latency_p99_ms=float(np.percentile(lat, 99) * 1e3),
                       latency_max_ms=float(lat.max() * 1e3))
        if valid.size:
            out.update(share_age_ge_1=float(np.mean(valid >= 1)),
                       share_age_ge_2=float(np.mean(valid >= 2)),
                       max_age_samples=int(valid.max()))
        if self._t_run0 is not None and self.k > 1:
            k0 = 1 if self.params.timing == 'lockstep' else self.params.realtime_warmup_samples
            out['steps_per_s'] = (self.k - k0) / max(self._wall() - self._t_run0, 1e-9)
        if self.params.timing == 'lockstep' and self.k > 1:
            n = self.k - 1
            p = self._profile_s
            out.update(step_publish_us=p[0] / n * 1e6, step_wait_command_us=p[1] / n * 1e6,
                       step_apply_us=p[2] / n * 1e6, step_backend_us=p[3] / n * 1e6)
        return out

    def _publish_diagnostics(self, force: bool = False, message: Optional[str] = None) -> None:
        now = self._wall()
        if not force and now - self._t_last_diag < self.params.diagnostics_period_s:
            return
        self._t_last_diag = now
        st = DiagnosticStatus()
        st.name = f'{self.get_fully_qualified_name()}: rig'
        st.hardware_id = type(self.backend).__name__
        if self.safety.faulted:
            st.level = DiagnosticStatus.ERROR
            st.message = f'fault: {self.safety.fault_reason}'
        else:
            st.level = DiagnosticStatus.OK
            st.message = message or self.state
        c = self.safety.counters
        values = {'state': self.state, 'timing': self.params.timing,
                  'sample_index': self.k, 'n_steps': self.n_steps,
                  'safe_state': int(self.safety.faulted),
                  'fault_kind': self.safety.fault_kind or '',
                  'commands': c.commands, 'rejected_nonfinite': c.rejected_nonfinite,
                  'rejected_malformed': self.malformed, 'clamped': c.clamped,
                  'stale': c.stale, 'future': c.future, 'faults': sum(c.faults.values())}
        values.update(self.timing_stats())
        for key, val in self.backend.diagnostics().items():   # the backend's own counters
            values[key if key not in values else f'backend.{key}'] = val
        st.values = [KeyValue(key=key, value=(f'{val:.6g}' if isinstance(val, float)
                                              else str(val))) for key, val in values.items()]
        arr = DiagnosticArray()
        arr.header.stamp.sec, arr.header.stamp.nanosec = divmod(
            contract.stamp_to_ns(self.k, self.dt_s), 1_000_000_000)
        arr.status = [st]
        self._pub_diag.publish(arr)

    # -------------------------------------------------------------- the loop
    def run(self, executor: Any = None) -> int:
        """Run the profile; return the process exit code.

        Parameters
        ----------
        executor : rclpy executor, optional
            Default: the one the ``executor`` parameter names.
        """
        if executor is None and self.params.executor == 'events':
            from rclpy.experimental import EventsExecutor
            executor = EventsExecutor(context=self.context)
        elif executor is None:
            from rclpy.executors import SingleThreadedExecutor
            executor = SingleThreadedExecutor(context=self.context)
        executor.add_node(self)
        self.executor_ = executor
        try:
            y = self.backend.open()
            self._read_backend_timing()
            if not self._wait_for_start():
                return EXIT_START_TIMEOUT
            self._t_run0 = self._wall()                     # lock-step: reset at k = 0's command
            self.state = 'running'
            self.get_logger().info(
                f'running {self.params.timing}, dt = {self.dt_s * 1e3:g} ms, '
                f'{self.n_steps if self.n_steps is not None else "endless"} samples')
            if self.params.timing == 'lockstep':
                rc = self._run_lockstep(y)
            else:
                rc = self._run_realtime(y)
        except RigBackendError as exc:
            self.get_logger().error(f'backend error: {exc}; valves released')
            self.state = 'backend error'
            self._publish_diagnostics(force=True, message=f'backend error: {exc}')
            return EXIT_BACKEND_ERROR
        except RuntimeError:
            if rclpy.ok(context=self.context):
                raise
            raise KeyboardInterrupt from None     # SIGINT shut the context down mid-call
        finally:
            self.backend.close()
        if rc != EXIT_OK or self.params.exit_at_end:
            return rc
        try:
            while True:                         # idle after the profile, until SIGINT
                self._spin(self.params.diagnostics_period_s)
                self._publish_diagnostics(message='profile complete')
        except RuntimeError:
            if rclpy.ok(context=self.context):
                raise
            raise KeyboardInterrupt from None

    def _spin(self, timeout_s: float) -> None:
        """Take one ready callback, waiting up to ``timeout_s``.

        Raises
        ------
        KeyboardInterrupt
            If the context is shut down (SIGINT, SIGTERM): the executor then raises
            RuntimeError ("Unable to convert call argument") or ExternalShutdownException,
            and the process must exit 0, as the talker idiom does.
        """
        if not rclpy.ok(context=self.context):
            raise KeyboardInterrupt
        try:
            self.executor_.spin_once(timeout_sec=max(timeout_s, 0.0))
        except (RuntimeError, ExternalShutdownException):
            if rclpy.ok(context=self.context):
                raise
            raise KeyboardInterrupt from None

    def _wait_for_start(self) -> bool:
        p = self.params
        self.state = 'waiting for graph'
        t0 = self._wall()
        t_met: Optional[float] = None
        while rclpy.ok(context=self.context):
            met = (self._pub_y.get_subscription_count() >= p.start_measurement_subscribers
                   and self._sub_cmd.get_publisher_count() >= p.start_command_publishers)
            now = self._wall()
            if met:
                t_met = now if t_met is None else t_met
                if now - t_met >= p.start_settle_s:
                    return True
            else:
                t_met = None
            if p.start_timeout_s > 0 and now - t0 > p.start_timeout_s:
                msg = (f'graph not connected after {p.start_timeout_s:g} s: measurement has '
                       f'{self._pub_y.get_subscription_count()} of '
                       f'{p.start_measurement_subscribers} subscriptions, valve command '
                       f'{self._sub_cmd.get_publisher_count()} of '
                       f'{p.start_command_publishers} publishers')
                self.get_logger().error(msg)
                self._publish_diagnostics(force=True, message=msg)
                return False
            self._publish_diagnostics()
            self._spin(0.01)
        raise KeyboardInterrupt

    def _profile_done(self, k: int) -> bool:
        return self.n_steps is not None and k >= self.n_steps

    def _finish(self) -> int:
        self.state = 'profile complete'
        st = self.timing_stats()
        self.get_logger().info(
            f'profile complete: {self.k} samples, '
            f'{st.get("steps_per_s", float("nan")):.0f} steps/s, '
            f'latency p50 {st.get("latency_p50_ms", float("nan")):.3f} ms '
            f'p99 {st.get("latency_p99_ms", float("nan")):.3f} ms')
        self._publish_diagnostics(force=True, message='profile complete')
        if self.params.exit_at_end:
            self._linger()
        return EXIT_OK

    def _linger(self) -> None:
        t_end = self._wall() + self.params.exit_linger_s
        while self._wall() < t_end and rclpy.ok(context=self.context):
            self._spin(t_end - self._wall())

    def _handle_fault(self) -> Optional[int]:
        """Report a latched fault; hold or exit. Return an exit code, or None after a reset."""
        self.state = 'fault'
        self.get_logger().error(f'rig fault at sample {self.k}: {self.safety.fault_reason}; '
                                'valves at 0 V')
        self._publish_diagnostics(force=True)
        if self.params.exit_on_fault:
            return self._linger_and_exit()
        while rclpy.ok(context=self.context):
            self._spin(self.params.diagnostics_period_s)
            self._publish_diagnostics()
            if not self.safety.faulted:
                self.state = 'running'
                self._reset_requested = False
                return None
        raise KeyboardInterrupt

    def _run_lockstep(self, y: np.ndarray) -> int:
        rc, _ = self._lockstep(y, None)
        return self._finish() if rc is None else rc

    def _lockstep(self, y: np.ndarray, k_stop: Optional[int]
                  ) -> Tuple[Optional[int], np.ndarray]:
        """Run lock-step samples from ``self.k`` up to ``k_stop`` (None: the profile's end).

        Per step, once the command stamped k is in: step the backend, publish y[k+1] and
        /clock (what the graph waits on) and only then RIG_APPLIED of k, so that the recording
        of sample k is off the loop's critical path.

        Returns (exit code or None to go on, the measurement of the next sample).
        """
        first_deadline = (self._wall() + self.params.first_command_timeout_s
                          if self.params.first_command_timeout_s > 0 else None)
        k = self.k
        perf = time.perf_counter
        prof = self._profile_s
        if self._profile_done(k) or (k_stop is not None and k >= k_stop):
            return None, y
        t1 = perf()
        self._publish_sample(k, y)
        prof[0] += perf() - t1
        self.safety.check_measurement(y)
        while True:
            t1 = perf()
            # Wait for the command stamped k (or a fault).
            while self._cmd_stamp != k or self.safety.faulted:
                if self.safety.faulted or self.safety.check_watchdog():
                    self._publish_applied(k, np.zeros(2), lockstep=True)
                    rc = self._handle_fault()
                    if rc is not None:
                        return rc, y
                    self._t_pub.pop(k, None)
                    self._cmd_stamp = None if self._cmd_stamp == k else self._cmd_stamp
                    self._publish_sample(k, y)              # after a reset: y[k] again
                    continue
                deadline = self.safety.watchdog_deadline()
                if deadline is None and first_deadline is not None and k == 0:
                    if self._wall() > first_deadline:
                        self.safety.latch('watchdog', 'no first command within '
                                          f'first_command_timeout_s = '
                                          f'{self.params.first_command_timeout_s:g} s')
                        continue
                    deadline = first_deadline
                if deadline is None:
                    wait = self.params.diagnostics_period_s
                else:
                    wait = deadline - self._wall() + 1e-4
                self._spin(min(wait, self.params.diagnostics_period_s))
                self._publish_diagnostics()
            t2 = perf()
            if k == 0:
                self._t_run0 = self._wall()                 # steps/s from the first command on
            else:
                prof[1] += t2 - t1
            u = self.safety.output()
            y = self.backend.step(u)
            t3 = perf()
            prof[3] += t3 - t2
            k += 1
            self.k = k
            done = self._profile_done(k) or (k_stop is not None and k >= k_stop)
            if not done:
                self._publish_sample(k, y)                  # y[N] is not published at the end
            t4 = perf()
            prof[0] += t4 - t3
            self._publish_applied(k - 1, u, lockstep=True)
            if not done:
                self.safety.check_measurement(y)            # a crossing faults sample k
            prof[2] += perf() - t4
            self._publish_diagnostics()
            if done:
                return None, y

    def _run_realtime(self, y: np.ndarray) -> int:
        dt = self.dt_s
        warm = self.params.realtime_warmup_samples
        if warm > 0:                   # lock-step until every node has done its first samples
            self.safety.set_timeout(max(self.params.limits.command_timeout_s,
                                        WARMUP_WATCHDOG_S))
            rc, y = self._lockstep(y, warm)
            self.safety.set_timeout(None)
            if rc is not None:
                return rc
            if self._profile_done(self.k):
                return self._finish()
        k = self.k
        self._rt_from = (len(self._ages), len(self._latency_s))
        self._t_run0 = self._wall()
        self._publish_sample(k, y)
        self.safety.check_measurement(y)
        t_next = self._wall() + dt
        while rclpy.ok(context=self.context):
            now = self._wall()
            if now < t_next:
                self._spin(t_next - now)
                continue
            # The tick of sample k -> k + 1.
            if now - t_next > dt:
                self._overruns += 1
            was_faulted = self.safety.faulted
            self.safety.check_watchdog()
            u = self.safety.output()
            y = self.backend.step(u)
            k += 1
            self.k = k
            t_next += dt
            done = self._profile_done(k)
            if not done:
                self._publish_sample(k, y)
            self._publish_applied(k - 1, u)
            if self.safety.faulted and not was_faulted:
                self.state = 'fault'
                self.get_logger().error(f'rig fault at sample {k - 1}: '
                                        f'{self.safety.fault_reason}; valves at 0 V')
                self._publish_diagnostics(force=True)
                if self.params.exit_on_fault:
                    return self._linger_and_exit()
            elif was_faulted and not self.safety.faulted:
                self.state = 'running'
            if done:
                return self._finish()
            self.safety.check_measurement(y)
            self._publish_diagnostics()
            if self._wall() >= t_next:
                # Behind schedule the loop above never waits, so take one ready callback
                # (command, service call) per tick; else a slow tick (a UDP round trip, a
                # loaded machine) starves them and the watchdog trips on commands that came.
                self._spin(0.0)
        raise KeyboardInterrupt

    def _linger_and_exit(self) -> int:
        self._linger()
        self._publish_diagnostics(force=True)
        return EXIT_FAULT
