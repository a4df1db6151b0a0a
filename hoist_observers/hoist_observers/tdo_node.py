"""The ``tdo`` node: the traditional disturbance observer (9)-(12) on the rig's measurements.

On every ``RIG_MEASUREMENT`` sample y[k] it calls :meth:`hoist_observers.tdo.Tdo.update` and
publishes ``TDO_ESTIMATE`` (delta_hat_1, delta_hat_2) stamped with the measurement's stamp.
This module also holds :class:`ObserverNode`, the wrapper the ``cdo`` node shares: the
measurement intake (contract check, stamp order, gaps), the publication and the diagnostics.
See ``docs/nodes.md``.
"""

from __future__ import annotations

import sys
import time
from typing import Any, Optional, Sequence

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from hoist_msgs_py import contract
from hoist_msgs_py.contract import (DEFAULT_NAMESPACE, DIAGNOSTICS, RIG_MEASUREMENT, TDO_ESTIMATE,
                                    Topic)
from hoist_msgs_py.node_runtime import (ParameterRuleError, SampleIntake, StatusSlot,
                                        array_rule, declare, declare_dt, declare_executor,
                                        diagnostic_array, run_node, sample_publisher,
                                        sample_subscription, status, warn_unknown_overrides)
from hoist_msgs_py.ros_qos import qos_profile
from hoist_observers.design_params import declare_design

#: Seconds between two throttled warnings of the same kind.
WARN_THROTTLE_S = 1.0
#: Period of the node's own /diagnostics status, wall-clock seconds (the contract's default).
DIAGNOSTICS_PERIOD_S = contract.DIAGNOSTIC_PERIOD_S


class ObserverNode(Node):
    """A node that runs one observer core on the rig's measurement stream.

    Subclasses implement :meth:`build_core` (declare their own parameters, return an object
    with ``update(y) -> (2,)`` and ``reset()``).

    Parameters
    ----------
    node_name : str
        ``'tdo'`` or ``'cdo'``.
    out_topic : Topic
        The estimate topic of the contract.
    **kwargs
        Passed to ``rclpy.node.Node`` (for example ``parameter_overrides``, ``context``).

    Raises
    ------
    ParameterRuleError
        If a parameter breaks its rule (the node is left to the caller: see
        :func:`hoist_msgs_py.node_runtime.run_node`).
    """

    #: The node's /diagnostics status in the contract (a subclass sets its own).
    status_spec: contract.Status = contract.TDO_STATUS

    def __init__(self, node_name: str, out_topic: Topic, **kwargs: Any) -> None:
        kwargs.setdefault('namespace', DEFAULT_NAMESPACE)
        super().__init__(node_name, **kwargs)
        # A ParameterRuleError leaves the node to the caller: see run_node.
        self.dt_s = declare_dt(self)
        self.design = declare_design(self)
        self.executor_name = declare_executor(self)
        self.core = self.build_core()
        warn_unknown_overrides(self)
        # Compile or load the kernel now, not at the first sample (docs/timing.md).
        self.core.warm_up()
        self._out_topic = out_topic
        self._intake = SampleIntake(RIG_MEASUREMENT, self.dt_s, self.get_logger(),
                                    'measurement', throttle_s=WARN_THROTTLE_S)
        self._order = self._intake.order
        self._cost_ns_sum = 0
        self._cost_ns_max = 0
        self._cost_n = 0
        # Serialized records both ways (node_runtime.sample_publisher / sample_subscription).
        self._pub = sample_publisher(self, out_topic)
        self._diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS.name,
                                               qos_profile(DIAGNOSTICS.qos))
        self._sub = sample_subscription(self, RIG_MEASUREMENT, self._on_measurement)
        # The status goes out right after an estimate (node_runtime.StatusSlot), not mid-sample.
        self._status_slot = StatusSlot(self._publish_diagnostics)
        self._diag_timer = self.create_timer(DIAGNOSTICS_PERIOD_S, self._status_slot.due,
                                             clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(f'{node_name} up: {RIG_MEASUREMENT.name} -> {out_topic.name}, '
                               f'dt_s={self.dt_s}, executor={self.executor_name}')

    def build_core(self) -> Any:  # pragma: no cover - abstract
        """Declare the observer's own parameters and return its core."""
        raise NotImplementedError

    # ------------------------------------------------------------------ per sample
    def _on_measurement(self, msg: bytes) -> None:
        t0 = time.perf_counter_ns()
        sample = self._intake.take(msg)
        if sample is None:
            return
        k, y, verdict = sample
        if verdict != 'ok':
            self._book(verdict, k)
        estimate = self.core.update(y)
        self._pub.publish(self._intake.stamp_ns, estimate)
        cost = time.perf_counter_ns() - t0
        self._cost_ns_sum += cost
        self._cost_n += 1
        if cost > self._cost_ns_max:
            self._cost_ns_max = cost
        self._status_slot.after_output(k)

    def _book(self, verdict: str, k: int) -> None:
        """Handle the first sample and the first of a new run (a gap is the intake's)."""
        log = self.get_logger()
        if verdict == 'restart':
            log.info('sample 0 after later samples: new run, observer state reset')
            self.core.reset()
        elif verdict == 'first' and k != 0:
            log.info(f'first sample is {k}: joining a run in progress')

    # ------------------------------------------------------------------ diagnostics
    def diagnostic_values(self) -> dict:
        """Return the counters and timing figures the node reports."""
        n = self._cost_n
        values = self._intake.as_dict()
        values.update({
            'callback_mean_us': f'{self._cost_ns_sum / n / 1e3:.1f}' if n else 'nan',
            'callback_max_us': f'{self._cost_ns_max / 1e3:.1f}' if n else 'nan',
            'executor': self.executor_name,
            'measurement.publishers': self.count_publishers(RIG_MEASUREMENT.name),
            'estimate.subscribers': self.count_subscribers(self._out_topic.name),
        })
        return values

    def _publish_diagnostics(self) -> None:
        values = self.diagnostic_values()
        o = self._order
        problems = []
        if self._intake.malformed:
            problems.append(f'{self._intake.malformed} malformed')
        if self._intake.future:
            problems.append(f'{self._intake.future} stamped far ahead')
        if o.missed:
            problems.append(f'{o.missed} missed')
        if o.out_of_order:
            problems.append(f'{o.out_of_order} out of order')
        level = 'warn' if problems else 'ok'
        message = ('samples ' + ', '.join(problems)) if problems else \
            f'{o.accepted} samples processed'
        st = status(self.get_name(), self.status_spec.task, level, message, values,
                    hardware_id=self.get_name())
        self._diag_pub.publish(diagnostic_array(self.get_clock().now().nanoseconds, [st]))


class TdoNode(ObserverNode):
    """The ``tdo`` node (see the module docstring and ``docs/nodes.md``)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('tdo', TDO_ESTIMATE, **kwargs)

    def build_core(self) -> Any:
        """Declare ``lambda_s`` and return the TDO core."""
        from hoist_observers.tdo import Tdo, TdoParams

        default = TdoParams()
        lam = declare(self, 'lambda_s', [float(v) for v in default.lambda_s],
                      'TDO time constants lambda_1, lambda_2 of (9)-(12), s',
                      rule=array_rule(2, 'positive'), constraints='2 values, each > 0',
                      read_only=True)
        try:
            params = TdoParams(lambda_s=tuple(lam))
            return Tdo(self.design, params, self.dt_s)
        except ValueError as exc:
            raise ParameterRuleError(f"parameter 'lambda_s' refused by the TDO: {exc}") \
                from None


def main(args: Optional[Sequence[str]] = None) -> int:
    """Entry point of the ``tdo`` console script (the Jazzy talker idiom); the exit status."""
    return run_node('tdo', TdoNode, args)


if __name__ == '__main__':
    sys.exit(main())
