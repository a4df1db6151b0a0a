"""The tdo, cdo and controller nodes as real processes, started from params files.

The test plays the rig (hoist_plant's RigModel, lock-step): it publishes y[k], waits for the
command stamped k, steps the model. The commands must equal the offline step protocol of
docs/architecture.md computed with the cores, bit for bit.
"""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool

from hoist_control.controllers import make_controller
from hoist_control.gains import Gains
from hoist_msgs_py.contract import (CDO_ESTIMATE, CONTROLLER_READY, CONTROLLER_STATUS,
                                    DIAGNOSTICS, RIG_MEASUREMENT, TDO_ESTIMATE, VALVE_COMMAND,
                                    stamp_to_ns)
from hoist_msgs_py.records import from_msg, stamp_ns_of, to_msg
from hoist_observers.cdo import Cdo, CdoParams
from hoist_observers.design_model import DesignModel
from hoist_msgs_py.domains import allocate_domain
from hoist_msgs_py.ros_qos import qos_profile
from hoist_observers.tdo import Tdo, TdoParams

#: This module's ROS domain, leased from the machine-wide allocator for the session.
_LEASE = allocate_domain()
DOMAIN = _LEASE.domain_id
BIN = os.path.dirname(sys.executable)


def _env():
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(DOMAIN)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    return env


def _scenario():
    import hoist_msgs_py.scenario
    path = os.path.join(os.path.dirname(hoist_msgs_py.scenario.__file__), 'scenarios',
                        'short.yaml')
    return path, hoist_msgs_py.scenario.load_scenario(path)


def _params_file(tmp_path, node, values):
    lines = [f'/**/{node}:', '  ros__parameters:', '    use_sim_time: true']
    lines += [f'    {k}: {v}' for k, v in values.items()]
    path = tmp_path / f'{node}.yaml'
    path.write_text('\n'.join(lines) + '\n')
    return path


@pytest.mark.parametrize('bad,text', [
    ('controller:=lqr', "'controller' must be one of"),
    ('gains.k1:=[-1.0,150.0]', 'k_11 > 0'),
    ('gains.kp_v_per_n:=-0.1', "'gains.kp_v_per_n' must be >= 0"),
    ('estimate_timeout_s:=0.0', "'estimate_timeout_s'"),
    ('restart_ramp_s:=1', "'restart_ramp_s' must be of type double"),
])
def test_controller_process_exits_non_zero_on_a_bad_parameter(tmp_path, bad, text):
    proc = subprocess.run([os.path.join(BIN, 'controller'), '--ros-args', '-r', '__ns:=/hoist',
                           '-p', bad], env=_env(), cwd=tmp_path, capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert text in proc.stderr


def _finish(proc, timeout_s: float = 20.0) -> str:
    """Return the output of ``proc`` once it exits; one hung at shutdown fails with its stacks.

    A node process hung once at shutdown on a loaded machine (open in issue 10): its Python and
    native stacks (``py-spy dump --native``) are what is needed to find where.
    """
    try:
        return proc.communicate(timeout=timeout_s)[0]
    except subprocess.TimeoutExpired:
        from hoist_experiments.graph_processes import process_stacks

        stacks = process_stacks(proc.pid)
        proc.kill()
        out = proc.communicate()[0]
        raise AssertionError(f'{proc.args[0]} did not stop within {timeout_s:g} s of SIGINT; '
                             f'its stacks:\n{stacks}\n--- its output ---\n{out}') from None


def test_lockstep_graph_of_node_processes_equals_the_offline_protocol(tmp_path):
    from hoist_plant.rig import RigModel

    scenario_path, scenario = _scenario()
    design = DesignModel.from_scenario_dict(scenario.design)
    lam = (0.08, 0.12)
    a = ((25.0, 0.2), (0.1, 18.0))
    gains = Gains(k1=(120.0, 130.0), tdo=TdoParams(lambda_s=lam), cdo=CdoParams(gain_matrix=a))
    common = {'scenario_file': repr(scenario_path), 'executor': 'events'}
    files = {
        'tdo': _params_file(tmp_path, 'tdo', {**common, 'lambda_s': list(lam)}),
        'cdo': _params_file(tmp_path, 'cdo', {**common,
                                              'gain_matrix': [v for r in a for v in r]}),
        'controller': _params_file(tmp_path, 'controller', {
            **common, 'controller': 'mdobc', 'gains.k1': [120.0, 130.0],
            # as the graph runner in lock-step: a loaded machine must not trigger a fallback
            'estimate_timeout_s': 1.0,
            'gains.lambda_s': list(lam), 'gains.cdo_gain_matrix': [v for r in a for v in r]}),
    }
    procs = [subprocess.Popen([os.path.join(BIN, name), '--ros-args', '-r', '__ns:=/hoist',
                               '--params-file', str(path)], env=_env(), cwd=tmp_path,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
             for name, path in files.items()]
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=DOMAIN)
    rig_node = rclpy.create_node('fake_rig', namespace='/hoist', context=ctx)
    n = 1000
    try:
        q = qos_profile(RIG_MEASUREMENT.qos)
        pub = rig_node.create_publisher(JointState, RIG_MEASUREMENT.name, q)
        got = {}
        estimates = {TDO_ESTIMATE.name: [], CDO_ESTIMATE.name: []}
        diagnostics = []
        rig_node.create_subscription(JointState, VALVE_COMMAND.name,
                                     lambda m: got.__setitem__(stamp_ns_of(m), m), q)
        for topic in (TDO_ESTIMATE, CDO_ESTIMATE):
            rig_node.create_subscription(JointState, topic.name,
                                         estimates[topic.name].append, q)
        rig_node.create_subscription(DiagnosticArray, DIAGNOSTICS.name, diagnostics.append,
                                     qos_profile(DIAGNOSTICS.qos))
        ex = rclpy.executors.SingleThreadedExecutor(context=ctx)
        ex.add_node(rig_node)
        t_end = time.monotonic() + 60

        ready = []
        rig_node.create_subscription(Bool, CONTROLLER_READY.name,
                                     lambda m: ready.append(m.data),
                                     qos_profile(CONTROLLER_READY.qos))

        def controller_ready():
            return ready[-1:] == [True]

        # Connected as the controller sees it: the rig and both observers discovered.
        while (pub.get_subscription_count() < 3
               or any(rig_node.count_publishers(t.name) == 0
                      for t in (VALVE_COMMAND, TDO_ESTIMATE, CDO_ESTIMATE))
               or not controller_ready()):
            assert time.monotonic() < t_end, 'graph did not come up'
            assert all(p.poll() is None for p in procs), 'a node exited'
            ex.spin_once(timeout_sec=0.05)
        ex.spin_once(timeout_sec=0.2)
        rig = RigModel(scenario)
        y = rig.reset()
        us = np.zeros((n, 2))
        ys = np.zeros((n, len(RIG_MEASUREMENT.channels)))
        for k in range(n):
            ys[k] = y
            stamp = stamp_to_ns(k)
            pub.publish(to_msg(RIG_MEASUREMENT, stamp, y))
            while stamp not in got:
                assert time.monotonic() < t_end, f'no command for sample {k}'
                ex.spin_once(timeout_sec=0.01)
            us[k] = from_msg(VALVE_COMMAND, got.pop(stamp), require_finite=True)[1]
            y = rig.step(us[k])
        t_diag = time.monotonic() + 3
        while (not any(s.name == CONTROLLER_STATUS.name for d in diagnostics for s in d.status)
               or min(len(v) for v in estimates.values()) < n):
            assert time.monotonic() < t_diag, 'no controller status or estimates missing'
            ex.spin_once(timeout_sec=0.05)
    finally:
        rig_node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        for p in procs:
            p.send_signal(signal.SIGINT)
        outs = [_finish(p) for p in procs]
    assert [p.returncode for p in procs] == [0, 0, 0], outs
    assert 'silent' not in outs[2], outs[2]
    # The offline step protocol with the same parameters.
    tdo = Tdo(design, TdoParams(lambda_s=lam))
    cdo = Cdo(design, CdoParams(gain_matrix=a))
    ctrl = make_controller('mdobc', design, gains, 1e-3)
    prev = (np.zeros(2), np.zeros(2))
    expected = np.zeros_like(us)
    for k in range(n):
        est = (tdo.update(ys[k]), cdo.update(ys[k]))
        expected[k] = ctrl.update(ys[k], *prev)
        prev = est
    assert np.array_equal(us, expected), np.flatnonzero(np.any(us != expected, axis=1))
    assert np.any(us != 0.0)
    for topic in (TDO_ESTIMATE, CDO_ESTIMATE):
        stamps = [from_msg(topic, m)[0] for m in estimates[topic.name]]
        assert stamps == [stamp_to_ns(k) for k in range(n)]
