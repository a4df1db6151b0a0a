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
from std_msgs.msg import Bool

from hoist_control.registry import BACKSTEPPING, CONTROLLERS, OBSERVERS_USED
from hoist_msgs_py import contract
from hoist_msgs_py.contract import (CDO_ESTIMATE, DEFAULT_NAMESPACE, DIAGNOSTICS, RIG_MEASUREMENT,
                                    TDO_ESTIMATE, VALVE_COMMAND)
from hoist_control.step_sync import StepSync
from hoist_msgs_py.node_runtime import (ParameterRuleError, SampleIntake, StatusSlot, declare,
                                        declare_dt, declare_executor, diagnostic_array,
                                        finite_rule, one_of, run_node, sample_publisher,
                                        sample_subscription, status, warn_unknown_overrides)
from hoist_msgs_py.ros_qos import qos_profile
from hoist_observers.design_params import declare_design

#: Seconds between two throttled warnings of the same kind.
WARN_THROTTLE_S = 1.0
#: Period of the node's own /diagnostics status, wall-clock seconds.
DIAGNOSTICS_PERIOD_S = contract.DIAGNOSTIC_PERIOD_S
#: Wall-clock period of the connection check behind the ``ready`` diagnostic, s.
READY_POLL_S = 0.1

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
        :func:`hoist_msgs_py.node_runtime.run_node`).
    """

    def __init__(self, **kwargs: Any) -> None:
        kwargs.setdefault('namespace', DEFAULT_NAMESPACE)
        super().__init__('controller', **kwargs)
        # A ParameterRuleError leaves the node to the caller: see run_node.
        self.dt_s = declare_dt(self)
        self.design = declare_design(self)
        self.executor_name = declare_executor(self)
        self.controller_name = declare(
            self, 'controller', 'mdobc',
            'Controller: ' + ', '.join(CONTROLLERS) + ' (paper Section 4.2).',
            rule=one_of(CONTROLLERS))
        self.gain_values = declare_gains(self)
        self.estimate_timeout_s = declare(
            self, 'estimate_timeout_s', 0.05,
            "Wall time the controller waits for an observer's estimate of sample k-1 before "
            'it marks the observer silent and uses zero estimates for it, s.',
            rule=finite_rule('positive'))
        self.restart_ramp_s = declare(
            self, 'restart_ramp_s', 0.05,
            'Bumpless start after a mid-run start or a run-time change: the output moves by '
            'at most max_voltage_v * dt_s / restart_ramp_s per sample until it meets the '
            "core's output (0 disables the ramp), s.",
            rule=finite_rule('nonnegative'))
        core = build_controller(self.controller_name, self.design, self.gain_values, self.dt_s)
        warn_unknown_overrides(self)
        # Compile or load the kernel now, not at the first sample (docs/timing.md).
        core.warm_up()
        log = self.get_logger()
        self._intake = SampleIntake(RIG_MEASUREMENT, self.dt_s, log, 'measurement',
                                    throttle_s=WARN_THROTTLE_S)
        self._order = self._intake.order
        self._estimate_intake = {
            name: SampleIntake(topic, self.dt_s, log, f'{name} estimate', ordered=False,
                               throttle_s=WARN_THROTTLE_S)
            for name, topic in (('tdo', TDO_ESTIMATE), ('cdo', CDO_ESTIMATE))}
        self.sync = StepSync(core, OBSERVERS_USED[self.controller_name], self.dt_s,
                             self.design.max_voltage_v, self.restart_ramp_s, self._publish,
                             clock=time.monotonic, log=log, throttle_s=WARN_THROTTLE_S)
        self._pub = sample_publisher(self, VALVE_COMMAND)     # serialized records both ways
        self._diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS.name,
                                               qos_profile(DIAGNOSTICS.qos))
        self._subs = [
            sample_subscription(self, RIG_MEASUREMENT, self._on_measurement),
            sample_subscription(self, TDO_ESTIMATE, lambda m: self._on_estimate('tdo', m)),
            sample_subscription(self, CDO_ESTIMATE, lambda m: self._on_estimate('cdo', m)),
        ]
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._wait_timer = self.create_timer(self.estimate_timeout_s, self._on_wait_timeout,
                                             clock=steady, autostart=False)
        self.sync.timer = self._wait_timer
        # The status goes out right after a command (node_runtime.StatusSlot), not mid-sample.
        self._status_slot = StatusSlot(self._publish_diagnostics)
        self._diag_timer = self.create_timer(DIAGNOSTICS_PERIOD_S, self._status_slot.due,
                                             clock=steady)
        self._ready = False
        self._ready_pub = self.create_publisher(Bool, contract.CONTROLLER_READY.name,
                                                qos_profile(contract.CONTROLLER_READY.qos))
        self._ready_sent = False
        self._ready_pub.publish(Bool(data=False))
        self._ready_timer = self.create_timer(READY_POLL_S, self._check_ready, clock=steady)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._after_set_parameters)
        self.get_logger().info(
            f'controller up: {self.controller_name}, uses '
            f'{", ".join(ln.name for ln in self.sync.used) or "no observer"}, '
            f'dt_s={self.dt_s}, executor={self.executor_name}')

    def _publishers_seen(self) -> Dict[str, int]:
        return {'measurement': self.count_publishers(RIG_MEASUREMENT.name),
                'tdo': self.count_publishers(TDO_ESTIMATE.name),
                'cdo': self.count_publishers(CDO_ESTIMATE.name)}

    def _check_ready(self) -> None:
        """Poll until the rig and the used observers are discovered; then say so at once.

        A graph runner that starts the rig only once ``controller/ready``
        (:data:`hoist_msgs_py.contract.CONTROLLER_READY`) is true cannot lose the first
        estimates to a connection still being made; the status shows it as ``ready``.
        """
        seen = self._publishers_seen()
        used = self.sync.used
        ready = seen['measurement'] > 0 and all(seen[ln.name] > 0 for ln in used)
        if ready and not self._ready:
            self.get_logger().info('graph connected: the rig and '
                                   f'{", ".join(ln.name for ln in used) or "no observer"}'
                                   ' seen')
            self._ready = True
            self._publish_diagnostics()
        if ready != self._ready_sent:                    # the typed fact, latched
            self._ready_sent = ready
            self._ready_pub.publish(Bool(data=ready))
        self._ready = ready

    @property
    def core(self) -> Any:
        """The controller core the step synchronisation calls."""
        return self.sync.core

    # ------------------------------------------------------------------ intake
    def _on_measurement(self, msg: bytes) -> None:
        sample = self._intake.take(msg)
        if sample is not None:
            k, y, verdict = sample
            self.sync.measurement(k, self._intake.stamp_ns, y, verdict)

    def _on_estimate(self, name: str, msg: bytes) -> None:
        sample = self._estimate_intake[name].take(msg)
        if sample is not None:
            self.sync.estimate(name, sample[0], sample[1])

    def _on_wait_timeout(self) -> None:
        if self.sync.wait_timeout():
            self._publish_diagnostics()

    def _publish(self, k: int, stamp_ns: int, u: np.ndarray) -> None:
        self._pub.publish(stamp_ns, u)
        self._status_slot.after_output(k)

    def _rebuild(self, ramp: bool) -> None:
        core = build_controller(self.controller_name, self.design, self.gain_values,
                                self.dt_s)
        self.sync.rebuild(core, OBSERVERS_USED[self.controller_name], ramp)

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
                self.sync.restart_ramp_s = float(p.value)
        if rebuild:
            self.get_logger().info(f'controller rebuilt at run time: {self.controller_name} '
                                   f'with gains {self.gain_values}; bumpless ramp started')
            self._rebuild(ramp=self._order.last is not None)

    # ------------------------------------------------------------------ diagnostics
    def diagnostic_values(self) -> Dict[str, Any]:
        """Return the counters and timing figures the node reports."""
        values: Dict[str, Any] = {'controller': self.controller_name, 'ready': self._ready}
        values.update({f'{k}.publishers': v for k, v in self._publishers_seen().items()})
        values.update(self._intake.as_dict())
        values.update(self.sync.diagnostic_values())
        values['executor'] = self.executor_name
        for name, intake in self._estimate_intake.items():
            values[f'{name}.malformed'] = intake.malformed
            values[f'{name}.future'] = intake.future
        return values

    def _publish_diagnostics(self) -> None:
        silent = self.sync.silent
        problems = []
        if silent:
            problems.append(f'{" and ".join(silent)} silent: zero estimates used (plain BC)')
        if self._intake.malformed:
            problems.append(f'{self._intake.malformed} malformed measurements')
        if self._intake.future:
            problems.append(f'{self._intake.future} measurements stamped far ahead')
        refused = sum(i.malformed + i.future for i in self._estimate_intake.values())
        if refused:
            problems.append(f'{refused} estimates refused')
        if self._order.missed:
            problems.append(f'{self._order.missed} samples missed')
        level = 'warn' if problems else 'ok'
        message = '; '.join(problems) if problems else \
            f'{self.controller_name}: {self.sync.commands} commands'
        st = status(self.get_name(), contract.CONTROLLER_STATUS.task, level, message,
                    self.diagnostic_values(), hardware_id=self.get_name())
        self._diag_pub.publish(diagnostic_array(self.get_clock().now().nanoseconds, [st]))


def main(args: Optional[Sequence[str]] = None) -> int:
    """Entry point of the ``controller`` console script (the Jazzy talker idiom)."""
    return run_node('controller', ControllerNode, args)


if __name__ == '__main__':
    sys.exit(main())
