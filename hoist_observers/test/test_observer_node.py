"""The tdo and cdo nodes: contract, stamp order, malformed input, parameters, bit-for-bit cores.

In-process tests run the node and a small fake rig in one rclpy context (own domain id);
process tests start the console scripts with a params file, as the graph runner does.
"""

import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import rclpy
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from hoist_msgs_py.contract import CDO_ESTIMATE, RIG_MEASUREMENT, TDO_ESTIMATE, stamp_to_ns
from hoist_msgs_py.records import from_msg, to_msg
from hoist_observers.cdo import Cdo, CdoParams
from hoist_observers.cdo_node import CdoNode
from hoist_observers.design_model import DesignModel
from hoist_msgs_py.domains import DomainLeases
from hoist_msgs_py.ros_qos import qos_profile
from hoist_observers.tdo import Tdo, TdoParams
from hoist_observers.tdo_node import TdoNode

#: This module's ROS domains, leased from the machine-wide allocator for the session.
_DOMAINS = DomainLeases()
DOMAIN_IN_PROCESS = _DOMAINS['in_process']
DOMAIN_PROCESS = _DOMAINS['process']
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
BIN = os.path.dirname(sys.executable)

#: A fixed design model (Table 2 values and plausible rope geometry), independent of the
#: packaged scenario so that these tests check the node, not the scenario.
DESIGN = dict(piston_area_m2=1.88e-3, moving_mass_kg=110.0, damping_n_s_per_m=25000.0,
              leakage_m3_per_s_pa=6.9e-13, total_volume_m3=0.38e-3, bulk_modulus_pa=6.9e8,
              supply_pressure_pa=15e6, rated_pressure_drop_pa=21e6, rated_flow_m3_per_s=5e-4,
              max_voltage_v=10.0, sin_gamma=0.5, rope_ea_n=1.4e6, rope_free_length_m=4.8,
              stroke_m=0.2, gravity_mps2=9.81, nominal_drum_radius_m=0.2)
DESIGN_OVERRIDES = [Parameter(f'design.{k}', value=float(v)) for k, v in DESIGN.items()]


def measurements(n, seed=1):
    """Return n plausible measurement vectors (contract order)."""
    rng = np.random.default_rng(seed)
    ys = np.zeros((n, len(RIG_MEASUREMENT.channels)))
    t = np.arange(n) * 1e-3
    idx = RIG_MEASUREMENT.index
    ys[:, idx('tension_1')] = 1000.0 + 30.0 * np.sin(7 * t) + rng.normal(0, 2, n)
    ys[:, idx('tension_2')] = 1000.0 - 30.0 * np.sin(7 * t) + rng.normal(0, 2, n)
    ys[:, idx('cylinder_velocity_1')] = 1e-3 * np.cos(5 * t)
    ys[:, idx('cylinder_velocity_2')] = -1e-3 * np.cos(5 * t)
    ys[:, idx('load_pressure_1')] = 3e6 + rng.normal(0, 1e4, n)
    ys[:, idx('load_pressure_2')] = 3e6 + rng.normal(0, 1e4, n)
    ys[:, idx('drum_rope_velocity_1')] = 0.5
    ys[:, idx('drum_rope_velocity_2')] = 0.5 + 1e-3
    ys[:, idx('drum_rope_position_1')] = 0.5 * t
    ys[:, idx('drum_rope_position_2')] = 0.501 * t
    ys[:, idx('sample_index')] = np.arange(n)
    return ys


class Harness:
    """One rclpy context with the node under test and a fake rig publishing measurements."""

    def __init__(self, node_class, overrides=()):
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=DOMAIN_IN_PROCESS)
        self.node = node_class(context=self.ctx,
                               parameter_overrides=DESIGN_OVERRIDES + list(overrides))
        self.rig = rclpy.create_node('fake_rig', namespace='/hoist', context=self.ctx)
        self.pub = self.rig.create_publisher(JointState, RIG_MEASUREMENT.name,
                                             qos_profile(RIG_MEASUREMENT.qos))
        topic = self.node._out_topic
        self.got = []
        self.rig.create_subscription(JointState, topic.name, self.got.append,
                                     qos_profile(topic.qos))
        self.ex = rclpy.executors.SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.ex.add_node(self.rig)
        self.spin_until(lambda: self.pub.get_subscription_count() > 0
                        and self.node._pub.get_subscription_count() > 0)

    def spin_until(self, cond, timeout=5.0):
        t_end = time.monotonic() + timeout
        while not cond():
            assert time.monotonic() < t_end, 'timed out'
            self.ex.spin_once(timeout_sec=0.01)

    def send(self, k, y):
        self.pub.publish(to_msg(RIG_MEASUREMENT, stamp_to_ns(k), y))

    def close(self):
        self.ex.shutdown()
        self.node.destroy_node()
        self.rig.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


@pytest.fixture(params=['tdo', 'cdo'])
def observer(request):
    if request.param == 'tdo':
        h = Harness(TdoNode, [Parameter('lambda_s', value=[0.05, 0.2])])
        core = Tdo(DesignModel.from_scenario_dict(DESIGN), TdoParams(lambda_s=(0.05, 0.2)), 1e-3)
        topic = TDO_ESTIMATE
    else:
        a = [30.0, 0.5, -0.2, 25.0]
        h = Harness(CdoNode, [Parameter('gain_matrix', value=a)])
        core = Cdo(DesignModel.from_scenario_dict(DESIGN),
                   CdoParams(gain_matrix=((30.0, 0.5), (-0.2, 25.0))), 1e-3)
        topic = CDO_ESTIMATE
    yield h, core, topic
    h.close()


def test_estimates_follow_the_contract_and_equal_the_core_bit_for_bit(observer):
    h, core, topic = observer
    ys = measurements(200)
    for k, y in enumerate(ys):
        h.send(k, y)
        h.spin_until(lambda: len(h.got) == k + 1)
    expected = np.array([core.update(y) for y in ys])
    stamps = []
    values = []
    for msg in h.got:
        assert tuple(msg.name) == topic.channel_names
        stamp, v = from_msg(topic, msg, require_finite=True)
        stamps.append(stamp)
        values.append(v)
    assert stamps == [stamp_to_ns(k) for k in range(len(ys))]
    assert np.array_equal(np.array(values), expected)
    assert np.any(expected != 0.0)


def test_malformed_samples_are_rejected_counted_and_never_reach_the_core(observer):
    h, core, topic = observer
    ys = measurements(6)
    h.send(0, ys[0])
    bad_names = to_msg(RIG_MEASUREMENT, stamp_to_ns(1), ys[1])
    bad_names.name = list(reversed(bad_names.name))
    bad_count = to_msg(RIG_MEASUREMENT, stamp_to_ns(1), ys[1])
    bad_count.position = list(ys[1][:-1])
    nan = ys[1].copy()
    nan[RIG_MEASUREMENT.index('tension_2')] = math.nan
    for msg in (bad_names, bad_count, to_msg(RIG_MEASUREMENT, stamp_to_ns(1), nan)):
        h.pub.publish(msg)
    for k in range(1, 6):
        h.send(k, ys[k])
    h.spin_until(lambda: len(h.got) == 6)
    assert h.node._intake.malformed == 3
    assert 'tension_2' in h.node._intake.last_error
    got = np.array([from_msg(topic, m)[1] for m in h.got])
    assert np.array_equal(got, np.array([core.update(y) for y in ys]))
    assert h.node.diagnostic_values()['malformed_rejected'] == 3


def test_samples_in_stamp_order_and_gaps_counted(observer):
    h, core, topic = observer
    ys = measurements(10)
    order = [0, 1, 2, 5, 4, 5, 6, 9]        # gap 3-4, old 4, duplicate 5, gap 7-8
    fed = [0, 1, 2, 5, 6, 9]
    for k in order:
        h.send(k, ys[k])
    h.spin_until(lambda: len(h.got) == len(fed))
    h.ex.spin_once(timeout_sec=0.05)
    assert [from_msg(topic, m)[0] for m in h.got] == [stamp_to_ns(k) for k in fed]
    got = np.array([from_msg(topic, m)[1] for m in h.got])
    assert np.array_equal(got, np.array([core.update(ys[k]) for k in fed]))
    d = h.node.diagnostic_values()
    assert (d['gaps'], d['samples_missed'], d['samples_out_of_order']) == (2, 4, 2)


def test_sample_zero_after_later_samples_restarts_the_observer(observer):
    h, core, topic = observer
    ys = measurements(5)
    for k in range(5):
        h.send(k, ys[k])
    h.spin_until(lambda: len(h.got) == 5)
    for k in range(3):
        h.send(k, ys[k])
    h.spin_until(lambda: len(h.got) == 8)
    got = np.array([from_msg(topic, m)[1] for m in h.got])
    assert np.array_equal(got[5:], got[:3])
    assert h.node.diagnostic_values()['run_restarts'] == 1


@pytest.mark.parametrize('name,override,text', [
    ('lambda_s', [0.1, -0.1], 'lambda_s'),
    ('lambda_s', [0.1], 'lambda_s'),
    ('dt_s', -1e-3, 'dt_s'),
    ('design.bulk_modulus_pa', 0.0, 'design.bulk_modulus_pa'),
    ('design.sin_gamma', 1.5, 'design.sin_gamma'),
    ('executor', 'multi', 'executor'),
])
def test_tdo_refuses_a_bad_parameter_naming_it(name, override, text):
    from hoist_msgs_py.node_runtime import ParameterRuleError
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=DOMAIN_IN_PROCESS)
    try:
        with pytest.raises(ParameterRuleError, match=text.replace('.', r'\.')):
            TdoNode(context=ctx, parameter_overrides=DESIGN_OVERRIDES
                    + [Parameter(name, value=override)])
    finally:
        rclpy.try_shutdown(context=ctx)


def test_cdo_refuses_a_gain_matrix_that_is_not_hurwitz():
    from hoist_msgs_py.node_runtime import ParameterRuleError
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=DOMAIN_IN_PROCESS)
    try:
        with pytest.raises(ParameterRuleError, match='gain_matrix.*Hurwitz'):
            CdoNode(context=ctx, parameter_overrides=DESIGN_OVERRIDES
                    + [Parameter('gain_matrix', value=[-20.0, 0.1, 0.1, 20.0])])
    finally:
        rclpy.try_shutdown(context=ctx)


# ---------------------------------------------------------------------- real processes
def _env():
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(DOMAIN_PROCESS)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    return env


def _params_file(tmp_path, node, extra):
    lines = [f'/**/{node}:', '  ros__parameters:', '    use_sim_time: true']
    lines += [f'    design.{k}: {float(v)!r}' for k, v in DESIGN.items()]
    lines += [f'    {k}: {v}' for k, v in extra.items()]
    path = tmp_path / f'{node}.yaml'
    path.write_text('\n'.join(lines) + '\n')
    return path


@pytest.mark.parametrize('node,extra,bad,text', [
    ('tdo', {'lambda_s': '[0.1, 0.1]'}, 'lambda_s:=[0.0,0.1]', 'lambda_s'),
    ('cdo', {'gain_matrix': '[20.0, 0.1, 0.1, 20.0]'}, 'gain_matrix:=[20.0,0.1,0.1]',
     'gain_matrix'),
    ('tdo', {'lambda_s': '[0.1, 0.1]'}, 'dt_s:=1', 'dt_s'),
])
def test_process_exits_non_zero_on_a_bad_parameter(tmp_path, node, extra, bad, text):
    params = _params_file(tmp_path, node, extra)
    proc = subprocess.run([os.path.join(BIN, node), '--ros-args', '-r', '__ns:=/hoist',
                           '--params-file', str(params), '-p', bad],
                          env=_env(), cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert proc.returncode != 0
    assert text in proc.stderr


@pytest.mark.parametrize('node', ['tdo', 'cdo'])
def test_process_honours_its_params_file_and_equals_the_core(tmp_path, node):
    if node == 'tdo':
        extra = {'lambda_s': '[0.3, 0.02]', 'executor': 'events'}
        core = Tdo(DesignModel.from_scenario_dict(DESIGN), TdoParams(lambda_s=(0.3, 0.02)))
        topic = TDO_ESTIMATE
    else:
        extra = {'gain_matrix': '[12.0, 1.0, 0.5, 40.0]', 'executor': 'events'}
        core = Cdo(DesignModel.from_scenario_dict(DESIGN),
                   CdoParams(gain_matrix=((12.0, 1.0), (0.5, 40.0))))
        topic = CDO_ESTIMATE
    params = _params_file(tmp_path, node, extra)
    proc = subprocess.Popen([os.path.join(BIN, node), '--ros-args', '-r', '__ns:=/hoist',
                             '--params-file', str(params)],
                            env=_env(), cwd=tmp_path, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=DOMAIN_PROCESS)
    rig = rclpy.create_node('fake_rig', namespace='/hoist', context=ctx)
    try:
        pub = rig.create_publisher(JointState, RIG_MEASUREMENT.name,
                                   qos_profile(RIG_MEASUREMENT.qos))
        got = []
        rig.create_subscription(JointState, topic.name, got.append, qos_profile(topic.qos))
        ex = rclpy.executors.SingleThreadedExecutor(context=ctx)
        ex.add_node(rig)
        t_end = time.monotonic() + 30
        while pub.get_subscription_count() == 0 or rig.count_publishers(topic.name) == 0:
            assert time.monotonic() < t_end and proc.poll() is None, 'node did not come up'
            ex.spin_once(timeout_sec=0.05)
        ex.spin_once(timeout_sec=0.3)                # let the node's reader match ours
        ys = measurements(100, seed=3)
        for k, y in enumerate(ys):
            pub.publish(to_msg(RIG_MEASUREMENT, stamp_to_ns(k), y))
        while len(got) < len(ys):
            assert time.monotonic() < t_end, f'only {len(got)} estimates'
            ex.spin_once(timeout_sec=0.05)
        assert [from_msg(topic, m)[0] for m in got] == [stamp_to_ns(k) for k in range(100)]
        values = np.array([from_msg(topic, m)[1] for m in got])
        assert np.array_equal(values, np.array([core.update(y) for y in ys]))
    finally:
        rig.destroy_node()
        rclpy.try_shutdown(context=ctx)
        proc.send_signal(signal.SIGINT)
        out = proc.communicate(timeout=20)[0]
    assert proc.returncode == 0, out
