r"""The ``controller`` node: one of the six tension controllers, lock-step safe.

On ``RIG_MEASUREMENT`` y[k] it computes

.. math:: u[k] = \\mathrm{ctrl.update}(y[k], \\hat\\Delta[k-1], \\hat d_h[k-1])

and publishes ``VALVE_COMMAND`` stamped k (the step protocol of ``docs/architecture.md``): the
estimates used are those the observers stamped k-1 (zeros at k = 0). A controller that uses an
observer (``tdo_bc`` and ``mdobc`` the TDO, ``cdo_bc`` and ``mdobc`` the CDO) waits for that
observer's estimate of k-1 when y[k] comes first: y[k] is buffered and the command computed when
the estimate arrives, so that the graph computes exactly what the offline runner computes.

Faults (``docs/nodes.md``):

- an observer that stays silent for ``estimate_timeout_s`` of wall time is marked silent; the
  controller then uses zero estimates for it (plain BC for that part), never stale ones, warns,
  and reports it on ``/diagnostics``; the first fresh estimate brings it back;
- the first sample of a controller started mid-run (k > 0), or of a core rebuilt after a run-time
  parameter change, starts a bumpless ramp: the output is rate-limited, from 0 V (what the rig's
  watchdog left) or from the last command, until it meets the core's output;
- run-time changes of ``controller``, ``gains.*``, ``estimate_timeout_s`` and
  ``restart_ramp_s`` are checked by an on-set callback; an unstable gain set is refused with the
  broken condition in ``SetParametersResult.reason``.
"""

from __future__ import annotations

import collections
import re
import sys
import time
from typing import Any, Dict, List, Optional, Sequence

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from hoist_control.registry import BACKSTEPPING, CONTROLLERS, OBSERVERS_USED
from hoist_msgs_py.contract import (CDO_ESTIMATE, DEFAULT_NAMESPACE, DIAGNOSTICS, RIG_MEASUREMENT,
                                    TDO_ESTIMATE, VALVE_COMMAND, Topic)
from hoist_msgs_py.records import RecordError, to_msg
from hoist_msgs_py.ros_qos import qos_profile
from hoist_observers.design_params import (ParameterRuleError, SampleOrder,
                                           declare, declare_design, declare_dt, declare_executor,
                                           finite_rule, log_irregular_sample, read_record,
                                           run_node,
                                           status,
                                           warn_unknown_overrides)

#: Seconds between two throttled warnings of the same kind.
WARN_THROTTLE_S = 1.0
#: Period of the node's own /diagnostics status, wall-clock seconds.
DIAGNOSTICS_PERIOD_S = 1.0
#: Wall-clock period of the connection check behind the ``ready`` diagnostic, s.
READY_POLL_S = 0.1
#: Measurements buffered at most while waiting for estimates (older ones are dropped).
MAX_PENDING = 1000
#: Estimates kept per observer: those stamped more than this many samples before the newest
#: one are dropped (only the estimate of k-1 is ever used).
MAX_ESTIMATES = 64

#: Prefix of the gain parameters: ``gains.<field of hoist_control.gains.Gains>``.
GAIN_PREFIX = 'gains.'

_GAIN_TEXT = {
    'k1': 'backstepping gains k_11, k_21 of (18), 1/s (> 0)',
    'k2': 'backstepping gains k_12, k_22 of (18), 1/s (> 0)',
    'k3': 'backstepping gains k_13, k_23 of (18), 1/s (> 0)',
    'kp_v_per_n': 'PI proportional gain K_p, V/N (>= 0)',
    'ki_v_per_n_s': 'PI integral gain K_I, V/(N s) (>= 0)',
    'centring_rate_per_s': 'rate of the common-mode centring loop, 1/s (> 0)',
    'accel_filter_s': 'time constant of the head-sheave acceleration filter, s (> 0)',
    'lambda_s': 'TDO lambda_1, lambda_2, s: only for the condition 1/lambda_i > 1/(4 k_i1); '
                'give the tdo node the same values',
    'cdo_gain_matrix': 'CDO A = [k_d11, k_d12, k_d21, k_d22] row-major, 1/s: only for the '
                       'condition k_dii > 1/(4 k_i2); give the cdo node the same values',
}


def controller_rule(value: str) -> Optional[str]:
    """Rule of the ``controller`` parameter."""
    return None if value in CONTROLLERS else f'must be one of {", ".join(CONTROLLERS)}'


def _gain_defaults() -> Dict[str, Any]:
    """Return the default gains as ROS parameter values (tuples flattened to double arrays)."""
    from hoist_control.gains import Gains, gains_to_parameters

    return gains_to_parameters(Gains())


def declare_gains(node: Any) -> Dict[str, Any]:
    """Declare every ``gains.<field>`` parameter; return the values by field name."""
    values = {}
    for name, default in _gain_defaults().items():
        text = _GAIN_TEXT.get(name, f'gain {name} of hoist_control.gains.Gains')
        values[name] = _plain(declare(node, GAIN_PREFIX + name, default, text))
    return values


def _plain(value: Any) -> Any:
    """Return a parameter value as a float or a list of floats (rclpy gives array.array)."""
    return float(value) if isinstance(value, (int, float)) else [float(x) for x in value]


def gains_from_values(controller: str, values: Dict[str, Any]) -> Any:
    """Build the ``Gains`` of ROS parameter values; check (19) for the backstepping family.

    Raises
    ------
    ParameterRuleError
        If a value breaks a rule or (for bc, tdo_bc, cdo_bc, mdobc) a stability condition after
        (19); the message names the parameter or the condition.
    """
    from hoist_control.gains import GainError, check_stability_conditions, gains_from_parameters

    defaults = _gain_defaults()
    kwargs: Dict[str, Any] = {}
    for name, v in values.items():
        if isinstance(defaults[name], list):
            n = len(defaults[name])
            if len(v) != n:
                raise ParameterRuleError(f'parameter {GAIN_PREFIX + name!r} must have {n} '
                                         f'elements (got {len(v)})')
            v = tuple(float(x) for x in v)
            if name == 'cdo_gain_matrix':
                v = (v[:2], v[2:])
        kwargs[name] = v
    try:
        g = gains_from_parameters(kwargs)
        if controller in BACKSTEPPING:
            check_stability_conditions(g)
    except GainError as exc:
        text = re.sub(r'\bgain (\w+)', lambda m: f"parameter '{GAIN_PREFIX}{m.group(1)}'",
                      str(exc))
        raise ParameterRuleError(f'gains refused for {controller}: {text}') from None
    return g


def build_controller(controller: str, design: Any, values: Dict[str, Any], dt_s: float) -> Any:
    """Return the controller core ``make_controller(controller, design, gains, dt_s)``.

    Raises
    ------
    ParameterRuleError
        If the name is unknown, a gain breaks its rule or the set is unstable.
    """
    from hoist_control.controllers import make_controller

    broken = controller_rule(controller)
    if broken:
        raise ParameterRuleError(f"parameter 'controller' {broken} (got {controller!r})")
    gains = gains_from_values(controller, values)
    try:
        return make_controller(controller, design, gains, dt_s)
    except ValueError as exc:
        raise ParameterRuleError(f'controller {controller!r} refused its parameters: {exc}') \
            from None


class _Link:
    """The controller's side of one observer: its estimates by sample and its health."""

    __slots__ = ('name', 'topic', 'used', 'silent', 'estimates', 'received', 'malformed',
                 'fallbacks', 'fallback_samples', 'last_k', 'last_error')

    def __init__(self, name: str, topic: Topic) -> None:
        self.name = name
        self.topic = topic
        self.used = False
        self.silent = False
        self.estimates: Dict[int, np.ndarray] = {}
        self.received = 0
        self.malformed = 0
        self.fallbacks = 0
        self.fallback_samples = 0
        self.last_k = -1
        self.last_error = ''


class ControllerNode(Node):
    """The ``controller`` node (see the module docstring and ``docs/nodes.md``).

    Parameters
    ----------
    **kwargs
        Passed to ``rclpy.node.Node`` (for example ``parameter_overrides``, ``context``).

    Raises
    ------
    ParameterRuleError
        If a parameter breaks its rule at start (the node is left to the caller: see
        ``hoist_msgs_py.process.refuse_and_exit``).
    """

    def __init__(self, **kwargs: Any) -> None:
        kwargs.setdefault('namespace', DEFAULT_NAMESPACE)
        super().__init__('controller', **kwargs)
        try:
            self.dt_s = declare_dt(self)
            self.design = declare_design(self)
            self.executor_name = declare_executor(self)
            self.controller_name = declare(
                self, 'controller', 'mdobc',
                'Controller: ' + ', '.join(CONTROLLERS) + ' (paper Section 4.2).',
                rule=controller_rule, constraints=' | '.join(CONTROLLERS))
            self.gain_values = declare_gains(self)
            self.estimate_timeout_s = declare(
                self, 'estimate_timeout_s', 0.05,
                "Wall time the controller waits for an observer's estimate of sample k-1 before "
                'it marks the observer silent and uses zero estimates for it, s.',
                rule=finite_rule('positive'), constraints='> 0')
            self.restart_ramp_s = declare(
                self, 'restart_ramp_s', 0.05,
                'Bumpless start after a mid-run start or a run-time change: the output moves by '
                'at most max_voltage_v * dt_s / restart_ramp_s per sample until it meets the '
                "core's output (0 disables the ramp), s.",
                rule=finite_rule('nonnegative'), constraints='>= 0')
            self.core = build_controller(self.controller_name, self.design, self.gain_values,
                                         self.dt_s)
            warn_unknown_overrides(self)
            # Load the compiled kernel now, not at the first sample (about 0.8 s here).
            self.core.update(np.zeros(len(RIG_MEASUREMENT.channels)), np.zeros(2), np.zeros(2))
            self.core.reset()
        except ParameterRuleError:
            # Not destroyed here: see hoist_msgs_py.process.refuse_and_exit.
            raise
        self._tdo = _Link('tdo', TDO_ESTIMATE)
        self._cdo = _Link('cdo', CDO_ESTIMATE)
        self._set_links()
        self._order = SampleOrder()
        self._pending: collections.deque = collections.deque()
        self._k_done: Optional[int] = None      # the last sample computed (gap length)
        self._zeros = np.zeros(2)
        self._u_last = np.zeros(2)
        self._ramp_step_v = 0.0
        self._ramp_left = 0
        self._waiting = False
        self._wait_t0 = 0.0
        self._malformed = 0
        self._dropped = 0
        self._nonfinite = 0
        self._commands = 0
        self._ramps = 0
        self._last_error = ''
        self._cost_ns_sum = 0
        self._cost_ns_max = 0
        self._cost_n = 0
        self._stamp_scale = 1.0 / (self.dt_s * 1e9)
        self._out = to_msg(VALVE_COMMAND, 0, np.zeros(len(VALVE_COMMAND.channels)))
        self._pub = self.create_publisher(JointState, VALVE_COMMAND.name,
                                          qos_profile(VALVE_COMMAND.qos))
        self._diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS.name,
                                               qos_profile(DIAGNOSTICS.qos))
        self._subs = [
            self.create_subscription(JointState, RIG_MEASUREMENT.name, self._on_measurement,
                                     qos_profile(RIG_MEASUREMENT.qos)),
            self.create_subscription(JointState, TDO_ESTIMATE.name,
                                     lambda m: self._on_estimate(self._tdo, m),
                                     qos_profile(TDO_ESTIMATE.qos)),
            self.create_subscription(JointState, CDO_ESTIMATE.name,
                                     lambda m: self._on_estimate(self._cdo, m),
                                     qos_profile(CDO_ESTIMATE.qos)),
        ]
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._wait_timer = self.create_timer(self.estimate_timeout_s, self._on_wait_timeout,
                                             clock=steady, autostart=False)
        self._diag_timer = self.create_timer(DIAGNOSTICS_PERIOD_S, self._publish_diagnostics,
                                             clock=steady)
        self._ready = False
        self._ready_timer = self.create_timer(READY_POLL_S, self._check_ready, clock=steady)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._after_set_parameters)
        self.get_logger().info(
            f'controller up: {self.controller_name}, uses '
            f'{", ".join(ln.name for ln in self._links) or "no observer"}, '
            f'dt_s={self.dt_s}, executor={self.executor_name}')

    def _publishers_seen(self) -> Dict[str, int]:
        return {'measurement': self.count_publishers(RIG_MEASUREMENT.name),
                'tdo': self.count_publishers(TDO_ESTIMATE.name),
                'cdo': self.count_publishers(CDO_ESTIMATE.name)}

    def _check_ready(self) -> None:
        """Poll until the rig and the used observers are discovered; then say so at once.

        A graph runner that starts the rig only when every controller status says
        ``ready = True`` cannot lose the first estimates to a connection still being made.
        """
        seen = self._publishers_seen()
        ready = seen['measurement'] > 0 and all(seen[ln.name] > 0 for ln in self._links)
        if ready and not self._ready:
            self.get_logger().info('graph connected: the rig and '
                                   f'{", ".join(ln.name for ln in self._links) or "no observer"}'
                                   ' seen')
            self._ready = True
            self._publish_diagnostics()
        self._ready = ready

    def _set_links(self) -> None:
        uses = OBSERVERS_USED[self.controller_name]
        self._tdo.used = 'tdo' in uses
        self._cdo.used = 'cdo' in uses
        self._links = tuple(ln for ln in (self._tdo, self._cdo) if ln.used)

    # ------------------------------------------------------------------ intake
    def _on_measurement(self, msg: JointState) -> None:
        try:
            stamp_ns, y = read_record(RIG_MEASUREMENT, msg)
        except RecordError as exc:
            self._malformed += 1
            self._last_error = str(exc)
            self.get_logger().warning(f'rejected measurement ({self._malformed} so far): {exc}',
                                      throttle_duration_sec=WARN_THROTTLE_S)
            return
        k = int(round(stamp_ns * self._stamp_scale))
        verdict = self._order.accept(k)
        if verdict != 'ok' and not self._book(verdict, k):
            return
        if len(self._pending) >= MAX_PENDING:
            self._pending.popleft()
            self._dropped += 1
        # (k, stamp, y, first): 'first' = no estimate of k-1 can be expected for this sample.
        self._pending.append((k, msg.header.stamp, y, verdict in ('first', 'restart')))
        self._process()

    def _book(self, verdict: str, k: int) -> bool:
        """Handle a sample that is not the successor of the last; return True to use it."""
        log = self.get_logger()
        if not log_irregular_sample(log, self._order, verdict, k, WARN_THROTTLE_S):
            return False
        if verdict == 'restart':
            log.info('sample 0 after later samples: new run, controller state reset')
            self._pending.clear()
            self._rebuild(ramp=False)
            self._u_last[:] = 0.0
            for ln in (self._tdo, self._cdo):
                # Keep an estimate of the new run's sample 0 if it came first; drop the old run's.
                e0 = ln.estimates.get(0)
                ln.estimates.clear()
                if e0 is not None:
                    ln.estimates[0] = e0
        elif verdict == 'first' and k != 0:
            log.info(f'first sample is {k}: joining a run in progress, bumpless start from 0 V')
            self._start_ramp()
        return True

    def _on_estimate(self, link: _Link, msg: JointState) -> None:
        try:
            stamp_ns, values = read_record(link.topic, msg)
        except RecordError as exc:
            link.malformed += 1
            link.last_error = str(exc)
            self.get_logger().warning(f'rejected {link.name} estimate ({link.malformed} so far): '
                                      f'{exc}', throttle_duration_sec=WARN_THROTTLE_S)
            return
        k = int(round(stamp_ns * self._stamp_scale))
        link.received += 1
        link.last_k = k
        est = link.estimates
        est[k] = values
        est.pop(k - MAX_ESTIMATES, None)            # older ones are never asked for again
        if len(est) > 2 * MAX_ESTIMATES:            # stamps far apart (gaps, a new run)
            for old in sorted(est)[:len(est) - MAX_ESTIMATES]:
                del est[old]
        if link.silent and self._order.last is not None and k >= self._order.last - 1:
            link.silent = False
            self.get_logger().info(f'{link.name} is back (estimate of sample {k}): using its '
                                   'estimates again', throttle_duration_sec=WARN_THROTTLE_S)
        if self._waiting and self._pending and self._pending[0][0] == k + 1:
            self._process()

    # ------------------------------------------------------------------ the step
    def _process(self) -> None:
        """Compute every buffered sample whose estimates are there (or given up on)."""
        pending = self._pending
        while pending:
            t0 = time.perf_counter_ns()
            k, stamp, y, first = pending[0]
            prev = (self._zeros, self._zeros)
            if self._links and not first:
                prev = self._previous_estimates(k)
                if prev is None:
                    if not self._waiting:
                        self._waiting = True
                        self._wait_t0 = time.monotonic()
                        self._wait_timer.reset()
                    return
            if self._waiting:
                self._waiting = False
                self._wait_timer.cancel()
            pending.popleft()
            gap = 1 if first or self._k_done is None or k <= self._k_done else k - self._k_done
            u = self.core.update(y, prev[0], prev[1], samples=gap)
            self._k_done = k
            self._publish(k, stamp, u)
            cost = time.perf_counter_ns() - t0
            self._cost_ns_sum += cost
            self._cost_n += 1
            if cost > self._cost_ns_max:
                self._cost_ns_max = cost

    def _previous_estimates(self, k: int) -> Optional[tuple]:
        """Return (delta_hat[k-1], d_hat[k-1]), zeros for unused or silent observers.

        None if a live observer's estimate of k-1 has not arrived yet (nothing is consumed).
        """
        links = self._links
        for ln in links:
            if not ln.silent and (k - 1) not in ln.estimates:
                return None                     # keep waiting (the caller starts the timeout)
        out = [self._zeros, self._zeros]
        for ln in links:
            e = ln.estimates.pop(k - 1, None)
            if e is not None:
                out[0 if ln is self._tdo else 1] = e
                if ln.silent:
                    ln.silent = False
                    self.get_logger().info(f'{ln.name} is back: using its estimates again',
                                           throttle_duration_sec=WARN_THROTTLE_S)
            else:
                ln.fallback_samples += 1        # silent: zeros, never a stale value
        return out[0], out[1]

    def _on_wait_timeout(self) -> None:
        self._wait_timer.cancel()
        if not (self._waiting and self._pending):
            return
        k = self._pending[0][0]
        waited = time.monotonic() - self._wait_t0
        for ln in self._links:
            if not ln.silent and (k - 1) not in ln.estimates:
                ln.silent = True
                ln.fallbacks += 1
                self.get_logger().warning(
                    f'{ln.name} silent: no estimate of sample {k - 1} within '
                    f'{waited * 1e3:.0f} ms; using zero estimates for it (plain BC) until it '
                    f'is back ({ln.fallbacks} fallbacks so far)',
                    throttle_duration_sec=WARN_THROTTLE_S)
                self._publish_diagnostics()
        self._waiting = False
        self._process()

    def _publish(self, k: int, stamp: Any, u: np.ndarray) -> None:
        if not np.all(np.isfinite(u)):
            self._nonfinite += 1
            self.get_logger().error(f'controller core returned {u} at sample {k}: not '
                                    'published (the rig watchdog takes over)',
                                    throttle_duration_sec=WARN_THROTTLE_S)
            return
        if self._ramp_left > 0:
            u = self._ramp(u)
        self._u_last[:] = u
        out = self._out
        out.header.stamp = stamp
        out.position = u.tolist()
        self._pub.publish(out)
        self._commands += 1

    # ------------------------------------------------------------------ bumpless start
    def _start_ramp(self) -> None:
        if self.restart_ramp_s <= 0.0:
            self._ramp_left = 0
            return
        self._ramp_step_v = self.design.max_voltage_v * self.dt_s / self.restart_ramp_s
        # At most 4 ramp lengths, then the core's output passes unchanged whatever it does.
        self._ramp_left = int(4 * self.restart_ramp_s / self.dt_s) + 1
        self._ramps += 1

    def _ramp(self, u: np.ndarray) -> np.ndarray:
        """Rate-limit ``u`` around the last command; end the ramp when it meets the core."""
        step = self._ramp_step_v
        lo = self._u_last - step
        hi = self._u_last + step
        limited = np.minimum(np.maximum(u, lo), hi)
        self._ramp_left -= 1
        if np.array_equal(limited, u):
            self._ramp_left = 0
        return limited

    def _rebuild(self, ramp: bool) -> None:
        self.core = build_controller(self.controller_name, self.design, self.gain_values,
                                     self.dt_s)
        self._set_links()
        if ramp:
            self._start_ramp()
        else:
            self._ramp_left = 0

    # ------------------------------------------------------------------ parameters at run time
    def _on_set_parameters(self, params: List[Parameter]) -> SetParametersResult:
        """Refuse a change that would give an invalid or unstable controller (with the reason)."""
        name = self.controller_name
        gains = dict(self.gain_values)
        for p in params:
            if p.name == 'controller':
                broken = controller_rule(p.value)
                if broken:
                    return SetParametersResult(successful=False,
                                               reason=f"parameter 'controller' {broken}")
                name = p.value
            elif p.name.startswith(GAIN_PREFIX):
                gains[p.name[len(GAIN_PREFIX):]] = p.value
            elif p.name in ('estimate_timeout_s', 'restart_ramp_s'):
                rule = 'positive' if p.name == 'estimate_timeout_s' else 'nonnegative'
                broken = finite_rule(rule)(p.value)
                if broken:
                    return SetParametersResult(successful=False,
                                               reason=f'parameter {p.name!r} {broken}')
        try:
            build_controller(name, self.design, gains, self.dt_s)
        except ParameterRuleError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _after_set_parameters(self, params: List[Parameter]) -> None:
        rebuild = False
        for p in params:
            if p.name == 'controller':
                self.controller_name = p.value
                rebuild = True
            elif p.name.startswith(GAIN_PREFIX):
                self.gain_values[p.name[len(GAIN_PREFIX):]] = _plain(p.value)
                rebuild = True
            elif p.name == 'estimate_timeout_s':
                self.estimate_timeout_s = p.value
                self._wait_timer.timer_period_ns = int(p.value * 1e9)
            elif p.name == 'restart_ramp_s':
                self.restart_ramp_s = p.value
        if rebuild:
            self._rebuild(ramp=self._order.last is not None)
            self.get_logger().info(f'controller rebuilt at run time: {self.controller_name} '
                                   f'with gains {self.gain_values}; bumpless ramp started')
            if self._pending:
                self._process()         # a sample may have waited for an observer now unused

    # ------------------------------------------------------------------ diagnostics
    def diagnostic_values(self) -> Dict[str, Any]:
        """Return the counters and timing figures the node reports."""
        n = self._cost_n
        values: Dict[str, Any] = {'controller': self.controller_name, 'ready': self._ready}
        values.update({f'{k}.publishers': v for k, v in self._publishers_seen().items()})
        values.update(self._order.as_dict())
        values.update({
            'commands_published': self._commands,
            'malformed_rejected': self._malformed,
            'measurements_dropped': self._dropped,
            'nonfinite_commands': self._nonfinite,
            'bumpless_ramps': self._ramps,
            'waiting_for_estimates': self._waiting,
            'last_error': self._last_error,
            'step_mean_us': f'{self._cost_ns_sum / n / 1e3:.1f}' if n else 'nan',
            'step_max_us': f'{self._cost_ns_max / 1e3:.1f}' if n else 'nan',
            'executor': self.executor_name,
        })
        for ln in (self._tdo, self._cdo):
            values.update({
                f'{ln.name}.used': ln.used, f'{ln.name}.silent': ln.silent,
                f'{ln.name}.received': ln.received, f'{ln.name}.malformed': ln.malformed,
                f'{ln.name}.fallbacks': ln.fallbacks,
                f'{ln.name}.fallback_samples': ln.fallback_samples,
                f'{ln.name}.last_sample': ln.last_k})
        return values

    def _publish_diagnostics(self) -> None:
        silent = [ln.name for ln in self._links if ln.silent]
        problems = []
        if silent:
            problems.append(f'{" and ".join(silent)} silent: zero estimates used (plain BC)')
        if self._malformed:
            problems.append(f'{self._malformed} malformed measurements')
        if self._order.missed:
            problems.append(f'{self._order.missed} samples missed')
        level = 'warn' if problems else 'ok'
        message = '; '.join(problems) if problems else \
            f'{self.controller_name}: {self._commands} commands'
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status = [status(self.get_fully_qualified_name(), level, message,
                             self.diagnostic_values())]
        self._diag_pub.publish(arr)


def main(args: Optional[Sequence[str]] = None) -> int:
    """Entry point of the ``controller`` console script (the Jazzy talker idiom)."""
    return run_node('controller', ControllerNode, args)


if __name__ == '__main__':
    sys.exit(main())
