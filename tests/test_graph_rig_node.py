"""The rig node in process, over fake backends: real-time callbacks, open-time facts, hooks.

The rig runs :meth:`RigNode.run` in a thread; a probe node in the same context (spun by the
test's thread) plays the controller. See also ``tests/test_graph_rig.py`` (``rig_sim`` as a
process) and the conformance suite.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import threading
import time
from typing import Any, Dict, List, Optional

import numpy as np
import pytest

from hoist_msgs_py import contract
from hoist_msgs_py.contract import RIG_APPLIED, RIG_MEASUREMENT
from hoist_plant.backend import RigBackend
from hoist_plant.rig_states import LIFECYCLE_STATES

A_AGE = RIG_APPLIED.index('command_age_samples')
A_LAT = RIG_APPLIED.index('command_latency_s')
A_SAFE = RIG_APPLIED.index('safe_state')
Y_K = RIG_MEASUREMENT.index('sample_index')


class FakeBackend(RigBackend):
    """A rig at rest that learns its profile length in :meth:`open`, as a UDP target does."""

    def __init__(self, n_steps: int, step_s: float = 0.0) -> None:
        self.dt_s = 1e-3
        self.n_steps = None                   # unknown until open()
        self._n = n_steps
        self._step_s = step_s
        self.k = 0
        self.opens = 0
        self.closes = 0

    def _y(self) -> np.ndarray:
        y = np.zeros(len(RIG_MEASUREMENT.channels))
        y[Y_K] = self.k
        return y

    def open(self) -> np.ndarray:
        self.opens += 1
        self.n_steps = self._n
        self.k = 0
        return self._y()

    def step(self, u_v: np.ndarray) -> np.ndarray:
        if self._step_s:
            time.sleep(self._step_s)          # a slow I/O round trip: every tick runs late
        self.k += 1
        return self._y()

    def close(self) -> None:
        self.closes += 1

    def diagnostics(self) -> Dict[str, Any]:
        return {'fake_steps': self.k, 'state': 'clashes with the rig key'}


class InProcessRig:
    """A RigNode over ``backend`` running in a thread, and a probe node answering it."""

    def __init__(self, domain_id: int, backend: RigBackend, **params: Any) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.parameter import Parameter
        from sensor_msgs.msg import JointState

        from hoist_msgs_py.ros_qos import qos_profile
        from hoist_plant.rig_node import RigNode

        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id,
                   signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        base = {'start.measurement_subscribers': 1, 'start.command_publishers': 1,
                'start.settle_s': 0.2, 'start.timeout_s': 20.0, 'exit_at_end': True,
                'exit_linger_s': 0.05, 'diagnostics_period_s': 0.05}
        base.update(params)
        self.rig = RigNode(backend, context=self.context, parameter_overrides=[
            Parameter(k, value=v) for k, v in base.items()])
        self.node = rclpy.create_node('controller', namespace=contract.DEFAULT_NAMESPACE,
                                      context=self.context)
        q = qos_profile(contract.SAMPLE_QOS)
        self.pub = self.node.create_publisher(JointState, contract.VALVE_COMMAND.name, q)
        self.y: List[int] = []
        self.applied: List[tuple] = []
        self.diag: List[Any] = []
        self.statistics: List[Any] = []
        self.node.create_subscription(JointState, contract.RIG_STATISTICS.name,
                                      self.statistics.append,
                                      qos_profile(contract.RIG_STATISTICS.qos))
        self.node.create_subscription(JointState, RIG_MEASUREMENT.name, self._on_y, q)
        self.node.create_subscription(JointState, RIG_APPLIED.name, self._on_applied, q)
        self.node.create_subscription(DiagnosticArray, contract.DIAGNOSTICS.name,
                                      self.diag.append, qos_profile(contract.DIAGNOSTICS.qos))
        self.ex = SingleThreadedExecutor(context=self.context)
        self.ex.add_node(self.node)
        self.rc: Optional[int] = None
        self.error: Optional[BaseException] = None
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        # The process's part (node_runtime.run_node): the executor the rig's `executor`
        # parameter names, spun until the rig sets its exit code.
        from hoist_msgs_py.node_runtime import make_executor, spin
        ex = make_executor(self.rig.executor_name, self.context)
        ex.add_node(self.rig)
        try:
            self.rc = spin(ex, [self.rig], 0.1)
        except BaseException as exc:  # noqa: BLE001 - reported by the test
            self.error = exc
        finally:
            ex.shutdown()

    def _on_y(self, msg: Any) -> None:
        from hoist_msgs_py.records import sample_of, to_msg
        k = sample_of(msg)
        self.y.append(k)
        self.pub.publish(to_msg(contract.VALVE_COMMAND, contract.stamp_to_ns(k), [1.0, 1.0]))

    def _on_applied(self, msg: Any) -> None:
        from hoist_msgs_py.records import from_msg, sample_of
        self.applied.append((sample_of(msg), from_msg(RIG_APPLIED, msg)[1]))

    def spin_until(self, cond: Any, timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end and not cond():
            self.ex.spin_once(timeout_sec=0.01)
        return cond()

    def rig_values(self) -> Dict[str, str]:
        for arr in reversed(self.diag):
            for st in arr.status:
                if st.name == contract.RIG_STATUS.name:
                    return {kv.key: kv.value for kv in st.values}
        return {}

    def close(self) -> None:
        import rclpy
        self.thread.join(10)
        self.ex.shutdown()
        self.node.destroy_node()
        self.rig.destroy_node()
        rclpy.try_shutdown(context=self.context)


@pytest.fixture
def make_rig(ros_env):
    made: List[InProcessRig] = []

    def make(backend: RigBackend, **params: Any) -> InProcessRig:
        made.append(InProcessRig(int(ros_env['ROS_DOMAIN_ID']), backend, **params))
        return made[-1]
    yield make
    for r in made:
        r.close()


def test_lockstep_reads_the_profile_after_open_and_merges_backend_diagnostics(make_rig):
    backend = FakeBackend(n_steps=30)
    r = make_rig(backend, command_timeout_s=5.0)
    assert r.rig.n_steps is None                    # not known before open()
    r.thread.start()
    assert r.spin_until(lambda: not r.thread.is_alive(), 30), r.y[-3:]
    assert r.error is None and r.rc == 0
    assert backend.opens == 1 and backend.closes >= 1   # one handshake, not two
    assert r.rig.n_steps == 30 and r.rig.k == 30     # the length open() reported
    r.spin_until(lambda: len(r.applied) >= 30, 2)
    assert [k for k, _ in r.applied] == list(range(30))
    a = np.array([v for _, v in r.applied])
    # Lock-step: the latency is a wall-clock fact, NaN in the record (bags reproducible) ...
    assert np.all(np.isnan(a[:, A_LAT])) and np.all(a[:, A_AGE] == 0)
    from hoist_msgs_py.records import by_name

    def statistics():
        return by_name(contract.RIG_STATISTICS, r.statistics[-1]) if r.statistics else {}
    assert r.spin_until(lambda: statistics().get('profile_complete') == 1, 2)
    st = statistics()
    # ... and kept in the rig's statistics (typed; /diagnostics shows them as text).
    assert st['sample_index'] == 30 and st['n_steps'] == 30
    assert st['latency_n'] == 30 and st['latency_p50_s'] > 0
    # every channel has its source in the loop's values: none is left unknown after a run
    assert all(math.isfinite(v) for v in st.values()), st
    assert st['profile_complete'] == 1 and st['safe_state'] == 0 and st['rt_priority'] >= 0
    r.spin_until(lambda: r.rig_values().get('sample_index') == '30', 2)
    v = r.rig_values()
    assert v['latency_n'] == '30' and v['latency_p50_ms'] == f'{st["latency_p50_s"] * 1e3:.6g}'
    # The backend's counters are merged in; a clashing key does not replace the rig's own.
    assert v['fake_steps'] == '30'
    assert v['state'] == 'profile complete'
    assert v['backend.state'] == 'clashes with the rig key'
    # The typed facts are latched: a subscriber that joins after the run gets the last ones.
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    from hoist_msgs_py.ros_qos import qos_profile
    late: Dict[str, List[Any]] = {'statistics': [], 'backend': [], 'error': []}
    for key, topic, msg_type in (('statistics', contract.RIG_STATISTICS, JointState),
                                 ('backend', contract.RIG_BACKEND, JointState),
                                 ('error', contract.RIG_ERROR, String)):
        r.node.create_subscription(msg_type, topic.name, late[key].append,
                                   qos_profile(topic.qos))
    assert r.spin_until(lambda: all(late.values()), 10), {k: len(v) for k, v in late.items()}
    assert by_name(contract.RIG_STATISTICS, late['statistics'][-1]) == statistics()
    assert dict(zip(late['backend'][-1].name, late['backend'][-1].position)) == {
        'fake_steps': 30.0}                    # numbers only: the backend's 'state' is text
    assert [m.data for m in late['error']] == ['']


def test_realtime_behind_schedule_still_takes_commands_and_service_calls(make_rig):
    from std_srvs.srv import Trigger

    # Every step costs 2 ms for a 1 ms tick: the loop is always behind its schedule and
    # never waits, so without a spin per tick no command or service call would be taken.
    n = 1000
    backend = FakeBackend(n_steps=n, step_s=0.002)
    r = make_rig(backend, timing='realtime', command_timeout_s=5.0)
    cli = r.node.create_client(Trigger, contract.ESTOP_SERVICE)
    r.thread.start()
    assert r.spin_until(lambda: len(r.y) >= 100, 30), len(r.y)
    assert r.thread.is_alive()
    fut = cli.call_async(Trigger.Request())
    assert r.spin_until(fut.done, 30), 'rig/estop not answered'
    assert fut.result().success
    k_answered = r.rig.k
    assert k_answered < n - 100, f'rig/estop answered only at sample {k_answered} of {n}'
    assert r.spin_until(lambda: not r.thread.is_alive(), 30)
    assert r.error is None and r.rc == 0
    r.spin_until(lambda: r.applied and r.applied[-1][0] == n - 1, 2)
    a = np.array([v for _, v in r.applied])
    ages = a[:, A_AGE]
    assert int(r.rig.safety.counters.commands) >= n // 2
    taken = ages[ages >= 0]
    assert taken.size >= n // 2 and np.median(taken) <= 5, np.unique(ages)
    assert a[-1, A_SAFE] == 1                        # the e-stop latched


_WARM_SCRIPT = r"""
import json, sys
import numpy as np
import rclpy
from hoist_control.controllers import controller_step_kernel
from hoist_observers.cdo import cdo_step_kernel
from hoist_observers.tdo import tdo_step_kernel
from hoist_plant.rig import rig_step_kernel

kernels = {'rig': rig_step_kernel, 'tdo': tdo_step_kernel, 'cdo': cdo_step_kernel,
           'controller': controller_step_kernel}
before = {n: len(k.signatures) for n, k in kernels.items()}
from hoist_plant.backend import SimBackend
from hoist_msgs_py.scenario import load_scenario
SimBackend(load_scenario()).open()
rclpy.init()
from hoist_control.controller_node import ControllerNode
from hoist_observers.cdo_node import CdoNode
from hoist_observers.tdo_node import TdoNode
nodes = [TdoNode(), CdoNode(), ControllerNode()]
after = {n: len(k.signatures) for n, k in kernels.items()}
print('RESULT ' + json.dumps({'before': before, 'after': after}))
"""


def test_backend_and_nodes_load_their_kernels_before_the_first_sample(ros_env):
    """In a fresh process: SimBackend.open() and the node constructors load every kernel."""
    r = subprocess.run([sys.executable, '-c', _WARM_SCRIPT], env=ros_env, capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    line = next(x for x in r.stdout.splitlines() if x.startswith('RESULT '))
    res = json.loads(line[len('RESULT '):])
    assert all(n == 0 for n in res['before'].values()), res
    assert all(n >= 1 for n in res['after'].values()), res


def test_sim_backend_warm_up_leaves_the_run_unchanged(tiny_scenario):
    from hoist_plant.backend import SimBackend
    from hoist_plant.rig import RigModel

    backend = SimBackend(tiny_scenario, seed=3)
    model = RigModel(tiny_scenario, seed=3)
    assert np.array_equal(backend.open(), model.reset())
    for k in range(50):
        u = np.array([math.sin(k / 7.0), -0.5])
        assert np.array_equal(backend.step(u), model.step(u)), k
    assert backend.rig.k == 50


# ---- lifecycle requests the current state does not have (hoist_msgs_py.managed_node) -------

#: The transitions that start at each primary state (lifecycle_msgs/Transition ids).
VALID_FROM = {'unconfigured': {1: 'inactive', 5: 'finalized'},
              'inactive': {2: 'unconfigured', 3: 'active', 6: 'finalized'},
              'active': {4: 'inactive', 7: 'finalized'},
              'finalized': {}}
#: How to get back to the state under test after a valid, non-shutdown transition.
BACK = {2: 'trigger_configure', 1: 'trigger_cleanup', 3: 'trigger_deactivate',
        4: 'trigger_activate'}


class LifecycleClient:
    """A rig (autostart off, over a FakeBackend) and a ChangeState client in one context,
    spun by the test's thread on one executor: a raise in the rig's service callback ends
    ``spin_once`` and with it the test."""

    def __init__(self, domain_id: int, autostart: bool = False) -> None:
        import rclpy
        from lifecycle_msgs.srv import ChangeState
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.parameter import Parameter

        from hoist_plant.rig_node import RigNode

        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id,
                   signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        self.backend = FakeBackend(n_steps=10**6)
        self.rig = RigNode(self.backend, context=self.context, parameter_overrides=[
            Parameter('autostart', value=autostart), Parameter('start.timeout_s', value=600.0),
            Parameter('start.measurement_subscribers', value=1)])
        self.node = rclpy.create_node('tester', context=self.context)
        self.client = self.node.create_client(ChangeState, '/hoist/rig/change_state')
        self.ex = SingleThreadedExecutor(context=self.context)
        self.ex.add_node(self.rig)
        self.ex.add_node(self.node)

    def spin_until(self, cond: Any, timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end and not cond():
            self.ex.spin_once(timeout_sec=0.01)
        return cond()

    def change(self, transition_id: int, label: str = '') -> bool:
        from lifecycle_msgs.srv import ChangeState
        assert self.spin_until(self.client.service_is_ready, 10), 'no change_state service'
        req = ChangeState.Request()
        req.transition.id, req.transition.label = transition_id, label
        fut = self.client.call_async(req)
        assert self.spin_until(fut.done, 10), f'transition {transition_id}: no answer'
        return bool(fut.result().success)

    def close(self) -> None:
        import rclpy
        self.ex.shutdown()
        self.node.destroy_node()
        self.rig.destroy_node()
        rclpy.try_shutdown(context=self.context)


@pytest.fixture
def lifecycle_client(ros_env):
    made: List[LifecycleClient] = []

    def make(**kw: Any) -> LifecycleClient:
        made.append(LifecycleClient(int(ros_env['ROS_DOMAIN_ID']), **kw))
        return made[-1]
    yield make
    for c in made:
        c.close()


def test_every_transition_id_from_every_primary_state_is_answered(lifecycle_client):
    """0..255 from unconfigured, inactive, active and finalized: the available ones succeed
    and reach their goal, every other is refused (success false) and the rig stays in its
    state, running; rclpy's own node raised on those and the process died."""
    c = lifecycle_client()
    rig = c.rig
    path = {'unconfigured': [], 'inactive': ['trigger_configure'],
            'active': ['trigger_activate'], 'finalized': []}
    answered = {}
    for state in ('unconfigured', 'inactive', 'active'):
        for step in path[state]:
            getattr(rig, step)()
        assert rig.lifecycle_state == state
        for tid in range(256):
            goal = VALID_FROM[state].get(tid)
            if goal == 'finalized':
                continue                            # the shutdown is the last check
            ok = c.change(tid)
            answered[state, tid] = ok
            assert ok is (goal is not None), (state, tid)
            assert rig.lifecycle_state == (goal or state), (state, tid)
            assert rig.state in LIFECYCLE_STATES[rig.lifecycle_state], (state, tid, rig.state)
            if goal is not None:
                getattr(rig, BACK[tid])()
                assert rig.lifecycle_state == state, (state, tid)
                assert rig.state in LIFECYCLE_STATES[state], (state, tid, rig.state)
            assert rig.exit_code is None, (state, tid)
        # a label the state lacks: refused by label too
        assert c.change(0, 'configure' if state != 'unconfigured' else 'activate') is False
        assert rig.lifecycle_state == state
    assert c.change(7)                              # active -> shutdown
    assert rig.lifecycle_state == 'finalized' and rig.state in LIFECYCLE_STATES['finalized']
    for tid in range(256):
        assert c.change(tid) is False, ('finalized', tid)
        assert rig.lifecycle_state == 'finalized'
    assert len(answered) == 3 * 256 - 3
    # (a label is resolved, and refused, by rclpy before the guard: not counted)
    assert rig.refused_transitions == sum(not v for v in answered.values()) + 256
    c.spin_until(lambda: False, 0.2)               # ticks and services still run
    assert rig.exit_code is None


@pytest.mark.parametrize('before', ['configure', 'configure+activate'])
def test_autostart_carries_on_from_a_state_a_request_reached_first(lifecycle_client, before):
    """A person's CONFIGURE (and ACTIVATE) handled before the first tick (the node not spun
    yet): the autostart goes on from there to active instead of raising in the timer
    callback."""
    from rclpy.lifecycle import TransitionCallbackReturn as R
    c = lifecycle_client(autostart=True)
    assert c.rig.trigger_configure() == R.SUCCESS
    if before == 'configure+activate':
        assert c.rig.trigger_activate() == R.SUCCESS
    assert c.spin_until(lambda: not c.rig._autostart_pending, 10)
    assert c.rig.lifecycle_state == 'active'
    assert c.rig.exit_code is None
    assert c.backend.opens == 1
