"""The controller node in-process: lock-step protocol, observer fallback, parameters, restart.

A fake rig (and fake observers) in the same rclpy context drive the node; every expected
command is computed by calling the controller core directly on the same inputs.
"""

import os
import time

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from hoist_control.controller_node import ControllerNode
from hoist_control.controllers import CONTROLLERS, make_controller
from hoist_control.gains import Gains
from hoist_msgs_py.domains import allocate_domain
from hoist_msgs_py.contract import (CDO_ESTIMATE, CONTROLLER_STATUS, DIAGNOSTICS, RIG_MEASUREMENT,
                                    TDO_ESTIMATE, VALVE_COMMAND, stamp_to_ns)
from hoist_msgs_py.records import from_msg, to_msg
from hoist_observers.cdo import Cdo
from hoist_observers.design_model import DesignModel
from hoist_msgs_py.ros_qos import qos_profile
from hoist_observers.tdo import Tdo

from controller_inputs import DESIGN, measurements  # noqa: E402,I100

#: This module's ROS domain, leased from the machine-wide allocator for the session.
_LEASE = allocate_domain()
DOMAIN = _LEASE.domain_id
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

DESIGN_OVERRIDES = [Parameter(f'design.{k}', value=float(v)) for k, v in DESIGN.items()]


class Harness:
    """The controller node plus a fake rig and fake observers in one context."""

    def __init__(self, overrides=(), design=True):
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=DOMAIN)
        self.rig = rclpy.create_node('fake_rig', namespace='/hoist', context=self.ctx)
        q = qos_profile(RIG_MEASUREMENT.qos)
        self.pub_y = self.rig.create_publisher(JointState, RIG_MEASUREMENT.name, q)
        self.pub_tdo = self.rig.create_publisher(JointState, TDO_ESTIMATE.name, q)
        self.pub_cdo = self.rig.create_publisher(JointState, CDO_ESTIMATE.name, q)
        self.commands = {}
        self.arrival = {}
        self.diagnostics = []
        self.rig.create_subscription(JointState, VALVE_COMMAND.name, self._on_command, q)
        self.rig.create_subscription(DiagnosticArray, DIAGNOSTICS.name,
                                     self.diagnostics.append, qos_profile(DIAGNOSTICS.qos))
        self.ex = rclpy.executors.SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.rig)
        self.node = None
        self.start(overrides, design)

    def start(self, overrides=(), design=True):
        self.node = ControllerNode(context=self.ctx, parameter_overrides=(
            DESIGN_OVERRIDES if design else []) + list(overrides))
        self.ex.add_node(self.node)
        self.spin_until(lambda: all(p.get_subscription_count() > 0
                                    for p in (self.pub_y, self.pub_tdo, self.pub_cdo))
                        and self.node._pub.get_subscription_count() > 0)
        return self.node

    def stop(self):
        self.ex.remove_node(self.node)
        self.node.destroy_node()
        self.node = None

    def _on_command(self, msg):
        stamp, u = from_msg(VALVE_COMMAND, msg, require_finite=True)
        assert tuple(msg.name) == VALVE_COMMAND.channel_names
        k = round(stamp / 1e6)
        assert k not in self.commands, f'two commands stamped {k}'
        self.commands[k] = u
        self.arrival[k] = time.monotonic()

    def spin_until(self, cond, timeout=5.0):
        t_end = time.monotonic() + timeout
        while not cond():
            assert time.monotonic() < t_end, 'timed out'
            self.ex.spin_once(timeout_sec=0.005)

    def spin_for(self, seconds):
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            self.ex.spin_once(timeout_sec=0.002)

    def send_y(self, k, y):
        self.pub_y.publish(to_msg(RIG_MEASUREMENT, stamp_to_ns(k), y))

    def send_est(self, topic, k, v):
        pub = self.pub_tdo if topic is TDO_ESTIMATE else self.pub_cdo
        pub.publish(to_msg(topic, stamp_to_ns(k), v))

    def close(self):
        if self.node is not None:
            self.stop()
        self.ex.shutdown()
        self.rig.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


@pytest.fixture
def harness(request):
    h = Harness(getattr(request, 'param', ()))
    yield h
    h.close()


def _estimates(n, seed):
    rng = np.random.default_rng(seed)
    return rng.normal(0, 50.0, (n, 2)), rng.normal(0, 0.5, (n, 2))


@pytest.mark.parametrize('name', CONTROLLERS)
def test_commands_wait_for_estimates_of_k_minus_1_and_equal_the_core(name):
    # A long timeout: a loaded machine must not turn a late estimate into a fallback here.
    h = Harness([Parameter('controller', value=name),
                 Parameter('estimate_timeout_s', value=2.0)])
    try:
        n = 60
        ys = measurements(n)
        tdo, cdo = _estimates(n, 2)
        uses_tdo = name in ('tdo_bc', 'mdobc')
        uses_cdo = name in ('cdo_bc', 'mdobc')
        for k in range(n):
            late = k % 2 == 1 and k > 0 and (uses_tdo or uses_cdo)
            if not late and k > 0:
                h.send_est(TDO_ESTIMATE, k - 1, tdo[k - 1])
                h.send_est(CDO_ESTIMATE, k - 1, cdo[k - 1])
            h.send_y(k, ys[k])
            if late:
                h.spin_for(0.01)
                assert k not in h.commands, 'computed before the estimate of k-1 arrived'
                h.send_est(TDO_ESTIMATE, k - 1, tdo[k - 1])
                h.send_est(CDO_ESTIMATE, k - 1, cdo[k - 1])
            h.spin_until(lambda: k in h.commands)
        core = make_controller(name, DesignModel.from_scenario_dict(DESIGN), Gains(), 1e-3)
        zero = np.zeros(2)
        expected = np.array([core.update(ys[k], tdo[k - 1] if k else zero,
                                         cdo[k - 1] if k else zero) for k in range(n)])
        got = np.array([h.commands[k] for k in range(n)])
        assert np.array_equal(got, expected)
        if name != 'none':
            assert np.any(got != 0.0)
        assert h.node.diagnostic_values()['tdo.fallbacks'] == 0
    finally:
        h.close()


@pytest.mark.parametrize('harness', [[Parameter('controller', value='mdobc'),
                                      Parameter('estimate_timeout_s', value=0.2)]],
                         indirect=True)
def test_silent_observer_falls_back_to_zero_estimates_then_resumes(harness):
    h = harness
    n = 40
    ys = measurements(n)
    tdo, cdo = _estimates(n, 4)
    silent = range(9, 19)          # the TDO publishes nothing for samples 9..18
    t_sent = {}
    for k in range(n):
        if k > 0:
            if k - 1 not in silent:
                h.send_est(TDO_ESTIMATE, k - 1, tdo[k - 1])
            h.send_est(CDO_ESTIMATE, k - 1, cdo[k - 1])
        t_sent[k] = time.monotonic()
        h.send_y(k, ys[k])
        h.spin_until(lambda: k in h.commands)
        if k == 12:
            h.spin_until(lambda: any(s.level == DiagnosticStatus.WARN and 'tdo silent'
                                     in s.message for a in h.diagnostics for s in a.status))
    # The first silent sample waited for the timeout, the next ones did not wait.
    assert h.arrival[10] - t_sent[10] >= 0.19
    assert max(h.arrival[k] - t_sent[k] for k in range(11, 19)) < 0.1
    core = make_controller('mdobc', DesignModel.from_scenario_dict(DESIGN), Gains(), 1e-3)
    zero = np.zeros(2)
    expected = []
    for k in range(n):
        d = zero if k == 0 or (k - 1) in silent else tdo[k - 1]     # never a stale value
        expected.append(core.update(ys[k], d, cdo[k - 1] if k else zero))
    got = np.array([h.commands[k] for k in range(n)])
    assert np.array_equal(got, np.array(expected))
    d = h.node.diagnostic_values()
    assert d['tdo.fallbacks'] == 1 and d['tdo.silent'] is False and d['cdo.fallbacks'] == 0
    assert d['tdo.fallback_samples'] == 10
    status = [s for a in h.diagnostics for s in a.status if 'tdo silent' in s.message][0]
    assert status.name == CONTROLLER_STATUS.name
    assert {kv.key: kv.value for kv in status.values}['tdo.silent'] == 'True'


def _set(h, params):
    """Set parameters through the node's parameter service, as `ros2 param set` would."""
    from rclpy.parameter_client import AsyncParameterClient
    client = AsyncParameterClient(h.rig, '/hoist/controller')
    assert client.wait_for_services(timeout_sec=5.0)
    future = client.set_parameters_atomically(params)
    h.spin_until(future.done)
    return [future.result().result]


@pytest.mark.parametrize('params,reason', [
    ([Parameter('gains.k1', value=[-1.0, 150.0])], 'k_11 > 0'),
    ([Parameter('gains.k1', value=[0.01, 0.01]), Parameter('gains.lambda_s', value=[1.0, 1.0])],
     '1/lambda_1 > 1/(4 k_11)'),
    ([Parameter('gains.k2', value=[50.0, 1e-3])], 'k_d22 > 1/(4 k_22)'),
    ([Parameter('controller', value='lqr')], "'controller' must be one of"),
    ([Parameter('gains.accel_filter_s', value=0.0)], "'gains.accel_filter_s' must be > 0"),
    ([Parameter('estimate_timeout_s', value=-1.0)], "'estimate_timeout_s'"),
    ([Parameter('dt_s', value=2e-3)], 'read-only'),
])
def test_on_set_callback_refuses_an_unstable_or_invalid_change_with_the_reason(harness, params,
                                                                               reason):
    h = harness
    before = dict(h.node.gain_values)
    core = h.node.core
    results = _set(h, params)
    assert not results[0].successful
    assert reason in results[0].reason
    assert h.node.gain_values == before and h.node.core is core


def test_on_set_callback_accepts_a_stable_change_and_rebuilds_the_core(harness):
    h = harness
    results = _set(h, [Parameter('gains.k1', value=[120.0, 110.0]),
                       Parameter('controller', value='cdo_bc')])
    assert all(r.successful for r in results)
    assert h.node.gain_values['k1'] == [120.0, 110.0]
    assert h.node.core.gains.k1 == (120.0, 110.0) and h.node.core.name == 'cdo_bc'
    assert h.node.controller_name == 'cdo_bc'
    assert h.node.sync.links['tdo'].used is False and h.node.sync.links['cdo'].used is True
    assert all(r.successful for r in _set(h, [Parameter('estimate_timeout_s', value=0.3)]))
    assert h.node._wait_timer.timer_period_ns == 300_000_000


def test_pi_accepts_gains_that_only_backstepping_refuses(harness):
    h = harness
    results = _set(h, [Parameter('controller', value='pi'),
                       Parameter('gains.k1', value=[-1.0, -1.0])])
    assert all(r.successful for r in results)
    results = _set(h, [Parameter('controller', value='bc')])
    assert not results[0].successful and 'k_11 > 0' in results[0].reason


def test_diagnostics_are_published_about_once_a_second(harness):
    h = harness
    h.spin_for(2.3)
    mine = [s for a in h.diagnostics for s in a.status if s.name == CONTROLLER_STATUS.name]
    assert 2 <= len(mine) <= 3
    assert mine[0].level == DiagnosticStatus.OK


# ---------------------------------------------------------------------- restart mid-run
def _closed_loop(h, rig, tdo, cdo, k0, k1, us, dead=False):
    """Lock-step steps k0..k1-1 with the node as controller; dead: the rig holds 0 V."""
    y = rig.y
    for k in range(k0, k1):
        delta_hat = tdo.update(y)
        d_hat = cdo.update(y)
        h.send_y(k, y)
        if dead:
            u = np.zeros(2)
            h.spin_for(0.001)
        else:
            h.spin_until(lambda: k in h.commands)
            u = h.commands[k]
        # Estimates of k go out after y[k], as the real observers answer in parallel.
        h.send_est(TDO_ESTIMATE, k, delta_hat)
        h.send_est(CDO_ESTIMATE, k, d_hat)
        us[k] = u
        y = rig.step(u)
    rig.y = y


#: The restart test's ramp, s: long enough that the ramp engages on this rig's voltages (at
#: the 0.05 s default, 0.2 V per sample, it never does: docs/nodes.md).
RESTART_RAMP_S = 1.0
N_RUN, K_KILL, N_DEAD = 1500, 800, 20


def _restart_run(restart_ramp_s):
    """The closed loop with the node as controller, killed at K_KILL, N_DEAD samples at 0 V,
    restarted with ``restart_ramp_s``; return (commands, the uninterrupted run's, diagnostics)."""
    import hoist_msgs_py.scenario
    from hoist_plant.rig import RigModel

    scenario = hoist_msgs_py.scenario.load_scenario(
        os.path.join(os.path.dirname(hoist_msgs_py.scenario.__file__), 'scenarios', 'short.yaml'))
    design = DesignModel.from_scenario_dict(scenario.design)
    overrides = [Parameter(f'design.{k}', value=float(v)) for k, v in scenario.design.items()]
    overrides += [Parameter('controller', value='mdobc'),
                  Parameter('estimate_timeout_s', value=2.0),
                  Parameter('restart_ramp_s', value=float(restart_ramp_s))]
    h = Harness(overrides, design=False)
    try:
        rig = RigModel(scenario)
        rig.y = rig.reset()
        tdo, cdo = Tdo(design), Cdo(design)
        us = np.full((N_RUN, 2), np.nan)
        _closed_loop(h, rig, tdo, cdo, 0, K_KILL, us)
        h.stop()                                    # the controller process dies ...
        _closed_loop(h, rig, tdo, cdo, K_KILL, K_KILL + N_DEAD, us, dead=True)
        h.start(overrides)                          # ... the rig's watchdog held 0 V; restart
        _closed_loop(h, rig, tdo, cdo, K_KILL + N_DEAD, N_RUN, us)
        diagnostics = h.node.diagnostic_values()
    finally:
        h.close()
    # The normal range: the same loop, uninterrupted, with the core called directly.
    rig = RigModel(scenario)
    y = rig.reset()
    tdo, cdo = Tdo(design), Cdo(design)
    core = make_controller('mdobc', design, Gains(), 1e-3)
    ref = np.zeros_like(us)
    prev = (np.zeros(2), np.zeros(2))
    for k in range(N_RUN):
        est = (tdo.update(y), cdo.update(y))
        ref[k] = core.update(y, *prev)
        prev = est
        y = rig.step(ref[k])
    return us, ref, diagnostics


def ramps_from_zero(after, step_v, n=10):
    """Return whether the first ``n`` commands after a restart stay in the ramp's envelope
    from 0 V (the rig held 0 V): |u[i]| <= (i + 1) step and |u[i] - u[i-1]| <= step."""
    eps = 1e-12
    head = np.asarray(after[:n])
    envelope = np.arange(1, n + 1)[:, None] * step_v + eps
    steps = np.abs(np.diff(np.vstack([np.zeros(2), head]), axis=0))
    return bool(np.all(np.abs(head) <= envelope) and np.all(steps <= step_v + eps))


def test_controller_restarted_mid_run_resumes_without_a_voltage_spike():
    us, ref, d = _restart_run(RESTART_RAMP_S)
    assert np.array_equal(us[:K_KILL], ref[:K_KILL])
    after = us[K_KILL + N_DEAD:]
    step_v = 10.0 * 1e-3 / RESTART_RAMP_S              # u_max * dt / restart_ramp_s
    # The ramp's shape: from 0 V, at most one step per sample, until it meets the core.
    assert ramps_from_zero(after, step_v), after[:10]
    assert np.max(np.abs(after)) <= np.max(np.abs(ref))
    assert np.max(np.abs(np.diff(after, axis=0))) <= np.max(np.abs(np.diff(ref, axis=0)))
    assert d['bumpless_ramps'] == 1 and d['tdo.fallbacks'] == 0
    # The failing case: the same restart without a ramp jumps to the core's output at once
    # (which the uninterrupted run's bounds above let pass).
    us0, _, d0 = _restart_run(0.0)
    after0 = us0[K_KILL + N_DEAD:]
    print(f'first command after the restart: {after[0]} V with the ramp, {after0[0]} V '
          f'without (ramp step {step_v:g} V per sample)')
    assert d0['bumpless_ramps'] == 0
    assert not ramps_from_zero(after0, step_v), after0[:10]
    assert np.max(np.abs(after0)) <= np.max(np.abs(ref))          # the old bound: passes


def test_joining_mid_run_ramps_from_zero_and_a_start_at_sample_0_does_not():
    ys = measurements(40)
    ys[:, RIG_MEASUREMENT.index('tension_1')] += 1000.0     # PI asks for the full 10 V
    ys[:, RIG_MEASUREMENT.index('tension_2')] -= 1000.0
    design = DesignModel.from_scenario_dict(DESIGN)
    for k0 in (0, 500):
        h = Harness([Parameter('controller', value='pi'),
                     Parameter('restart_ramp_s', value=0.01)])
        try:
            for j, y in enumerate(ys):
                h.send_y(k0 + j, y)
                h.spin_until(lambda: k0 + j in h.commands)
            got = np.array([h.commands[k0 + j] for j in range(len(ys))])
        finally:
            h.close()
        core = make_controller('pi', design, Gains(), 1e-3)
        expected = np.array([core.update(y, np.zeros(2), np.zeros(2)) for y in ys])
        assert np.max(np.abs(expected)) == 10.0
        if k0 == 0:
            assert np.array_equal(got, expected)
        else:
            step = 10.0 * 1e-3 / 0.01                         # u_max * dt / restart_ramp_s
            assert np.allclose(np.abs(got[:10]), step * np.arange(1, 11)[:, None])
            assert np.array_equal(got[10:], expected[10:])


def test_a_new_run_after_later_samples_resets_and_drops_the_old_runs_estimates():
    h = Harness([Parameter('controller', value='tdo_bc'),
                 Parameter('estimate_timeout_s', value=2.0)])
    try:
        ys = measurements(8)
        tdo, _ = _estimates(8, 5)
        for k in range(6):                              # first run: samples 0..5
            if k:
                h.send_est(TDO_ESTIMATE, k - 1, tdo[k - 1])
            h.send_y(k, ys[k])
            h.spin_until(lambda: k in h.commands)
        h.send_est(TDO_ESTIMATE, 5, tdo[5])             # the old run's last estimate
        h.send_est(TDO_ESTIMATE, 2, tdo[7])             # and a straggler stamped 2
        h.spin_for(0.05)
        first = dict(h.commands)
        h.commands.clear()
        for k in range(3):                              # second run: samples 0..2
            if k:
                h.send_est(TDO_ESTIMATE, k - 1, tdo[k - 1])
            h.send_y(k, ys[k])
            h.spin_until(lambda: k in h.commands)
        assert [h.commands[k].tolist() for k in range(3)] == \
            [first[k].tolist() for k in range(3)]
        assert h.node.diagnostic_values()['run_restarts'] == 1
        assert not h.node.sync.links['tdo'].estimates         # the old run's 2 and 5 are gone
    finally:
        h.close()
