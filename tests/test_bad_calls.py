"""Bad calls at every service: each node keeps running and refuses with the reason.

- The rig (``rig_sim``, one process): from each primary state (unconfigured, inactive, active,
  finalized) every lifecycle transition id 0-255 the state lacks, and labels it lacks, are
  refused (``success = false``), the state stays, the refusals are logged at most once a
  second; ``rig/reset_fault``, ``rig/start`` and ``rig/estop`` are answered in every state
  with a message. Throughout, a command is published every few ms and the rig's applied
  voltage (seen from outside) is 0 V whenever the rig is not active.
- Parameters: every parameter of the rig set to values of other types, NaN, +-inf and beyond
  its range, and an unknown name (``test_bad_input.check_bad_parameter_sets``, which the
  bad-input tests run on the tdo, cdo, controller, recorder and live_view processes they
  start): each refused with a reason, nothing changed, the node running on.

Own ROS domain per test (the ``ros_env`` fixture); the in-test node is the toolkit's Probe.
"""

from __future__ import annotations

import time
from typing import Any, Dict, List, Tuple

import numpy as np

from hoist_msgs_py import contract as c
from test_bad_input import TIMEOUT_S, assert_rate_limited, check_bad_parameter_sets, stop

#: Standard transitions available from each primary state (lifecycle_msgs ids).
AVAILABLE = {'unconfigured': {1, 5}, 'inactive': {2, 3, 6}, 'active': {4, 7}, 'finalized': set()}
#: The route through every primary state: (transition id, state reached).
ROUTE = [(None, 'unconfigured'), (1, 'inactive'), (3, 'active'), (7, 'finalized')]
#: Labels no primary state has, and the standard ones (refused where the state lacks them).
LABELS = ('nope', 'ACTIVATE', ' configure', 'configure', 'activate', 'deactivate', 'cleanup',
          'shutdown')
LABEL_IDS = {'configure': {1}, 'activate': {3}, 'deactivate': {4}, 'cleanup': {2},
             'shutdown': {5, 6, 7}}
I_U = [c.RIG_APPLIED.index('valve_voltage_1'), c.RIG_APPLIED.index('valve_voltage_2')]
#: After a transition returned, records already in flight may still arrive this long, s.
IN_FLIGHT_S = 0.3


def _call(probe: Any, node: Any, srv_type: Any, name: str, request: Any) -> Any:
    cli = node.create_client(srv_type, name)
    try:
        assert probe.spin_until(cli.service_is_ready, TIMEOUT_S), f'{name} not available'
        fut = cli.call_async(request)
        assert probe.spin_until(fut.done, TIMEOUT_S), f'{name} did not answer'
        return fut.result()
    finally:
        node.destroy_client(cli)


class Lifecycle:
    """Clients of the rig's lifecycle services on the probe's node."""

    def __init__(self, probe: Any) -> None:
        from lifecycle_msgs.srv import ChangeState, GetAvailableTransitions, GetState
        self.probe = probe
        ns = f'{c.DEFAULT_NAMESPACE}/rig'
        self.clients = {
            'change': probe.node.create_client(ChangeState, f'{ns}/change_state'),
            'get': probe.node.create_client(GetState, f'{ns}/get_state'),
            'available': probe.node.create_client(GetAvailableTransitions,
                                                  f'{ns}/get_available_transitions')}
        self.types = {'change': ChangeState, 'get': GetState,
                      'available': GetAvailableTransitions}
        assert probe.spin_until(lambda: all(cl.service_is_ready()
                                            for cl in self.clients.values()), TIMEOUT_S)

    def _ask(self, which: str, request: Any) -> Any:
        fut = self.clients[which].call_async(request)
        assert self.probe.spin_until(fut.done, TIMEOUT_S), f'{which} did not answer'
        return fut.result()

    def change(self, tid: int = 0, label: str = '') -> bool:
        req = self.types['change'].Request()
        req.transition.id, req.transition.label = tid, label
        return bool(self._ask('change', req).success)

    def change_many(self, ids: List[int], batch: int = 8) -> List[int]:
        """Request each transition id, ``batch`` at a time (within the services' default
        queue of 10); return the ids granted."""
        granted = []
        for i in range(0, len(ids), batch):
            futs = []
            for tid in ids[i:i + batch]:
                req = self.types['change'].Request()
                req.transition.id = tid
                futs.append((tid, self.clients['change'].call_async(req)))
            assert self.probe.spin_until(lambda: all(f.done() for _, f in futs), TIMEOUT_S), \
                'change_state did not answer'
            granted += [tid for tid, f in futs if f.result().success]
        return granted

    def state(self) -> str:
        return self._ask('get', self.types['get'].Request()).current_state.label

    def available(self) -> set:
        res = self._ask('available', self.types['available'].Request())
        return {t.transition.id for t in res.available_transitions}


def test_rig_refuses_every_transition_its_state_lacks_and_answers_its_services(
        procs, make_probe):
    from std_srvs.srv import Trigger

    from hoist_msgs_py.records import from_msg, sample_of, to_msg
    from hoist_msgs_py.ros_qos import qos_profile
    from sensor_msgs.msg import JointState

    rig = procs.start('rig_sim', '-p', 'autostart:=false', '-p', 'timing:=realtime',
                      '-p', 'command_timeout_s:=0.5', '-p', 'exit_at_end:=false',
                      '-p', 'exit_on_fault:=false', '-p', 'start.settle_s:=0.0',
                      '-p', 'diagnostics_period_s:=0.2')
    probe = make_probe('bad_calls_probe')
    probe.policy = lambda k, y: (0.2, -0.2) if k % 2 else (-0.2, 0.2)
    applied: List[Tuple[float, int, np.ndarray]] = []
    probe.node.create_subscription(
        JointState, c.RIG_APPLIED.name,
        lambda m: applied.append((time.monotonic(), sample_of(m), from_msg(c.RIG_APPLIED, m)[1])),
        qos_profile(c.RIG_APPLIED.qos))
    stray = {'t': 0.0}
    spin_until = probe.spin_until

    def spin_with_commands(cond: Any, timeout_s: float) -> bool:
        """Spin, and publish a 0.5 V command every 5 ms whatever the rig's state."""
        def tick() -> bool:
            now = time.monotonic()
            if now - stray['t'] > 0.005:
                stray['t'] = now
                k = probe.y[-1][0] + 1 if probe.y else 0
                probe.pub.publish(to_msg(c.VALVE_COMMAND, c.stamp_to_ns(k), (0.5, -0.5)))
            return cond()
        return spin_until(tick, timeout_s)

    probe.spin_until = spin_with_commands
    lc = Lifecycle(probe)
    check_bad_parameter_sets(probe, procs, rig, 'rig')
    not_active: List[Tuple[float, float]] = []      # wall windows the rig is not active
    t_left = time.monotonic()
    answers: Dict[str, Dict[str, Any]] = {}
    for tid, expected in ROUTE:
        if tid is not None:
            t_call = time.monotonic()
            assert lc.change(tid), (tid, expected, procs.output(rig)[-3000:])
            if expected == 'active':
                not_active.append((t_left, t_call))
            t_left = time.monotonic() + IN_FLIGHT_S
        if expected == 'active':                  # samples flow: some applied at 0.2 V
            assert probe.spin_until(lambda: len(probe.y) > 50, TIMEOUT_S), procs.output(rig)
        assert lc.state() == expected
        assert lc.available() == AVAILABLE[expected], expected
        refused = [i for i in range(256) if i not in AVAILABLE[expected]]
        granted = lc.change_many(refused)
        assert granted == [], (expected, granted)
        for label in LABELS:
            if not LABEL_IDS.get(label, set()) & AVAILABLE[expected]:
                assert not lc.change(0, label), (expected, label)
        assert lc.state() == expected
        answers[expected] = [
            (name, _call(probe, probe.node, Trigger, f'{c.DEFAULT_NAMESPACE}/{name}',
                         Trigger.Request()))
            for name in (c.RESET_FAULT_SERVICE, c.START_SERVICE, c.ESTOP_SERVICE,
                         c.RESET_FAULT_SERVICE)]
        assert lc.state() == expected
        assert rig.poll() is None, procs.output(rig)[-3000:]
    not_active.append((t_left, time.monotonic()))
    said = {state: [(n, r.success, r.message) for n, r in calls]
            for state, calls in answers.items()}
    for state, calls in said.items():
        print(state, calls)
        assert all(m for _, _, m in calls), (state, calls)      # every answer says why
    in_windows = [a for t, _, a in applied if any(lo <= t <= hi for lo, hi in not_active)]
    print(f'{len(applied)} applied records, {len(in_windows)} while not active')
    # nothing to reset unconfigured or finalized; the e-stop is always taken, a reset after
    # it clears it while configured
    for state in ('unconfigured', 'finalized'):
        assert [s for n, s, _ in said[state] if n == c.RESET_FAULT_SERVICE] == [False, False]
    for state in ('inactive', 'active'):
        assert said[state][2][1] and said[state][3][1], said[state]
    assert said['finalized'][1][1] is False                 # no start after shutdown
    # 0 V whenever the rig was not active (records in flight at a transition excepted).
    assert any(np.any(a[I_U] != 0.0) for _, _, a in applied), 'active: nothing applied'
    for t, k, a in applied:
        if any(lo <= t <= hi for lo, hi in not_active):
            assert np.all(a[I_U] == 0.0), (t, k, a)
    out = stop(procs, rig)
    assert 'Transition is not registered' not in out
    assert_rate_limited(out, r'lifecycle transition \d+ refused')
