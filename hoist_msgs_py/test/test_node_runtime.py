"""The node runtime: sample intake and rules without rclpy, declare() on a real node."""

import math
import os

import numpy as np
import pytest

from hoist_msgs_py.contract import RIG_MEASUREMENT, TDO_ESTIMATE, stamp_to_ns
from hoist_msgs_py.domains import DomainLeases
from hoist_msgs_py.node_runtime import (ParameterRuleError, SampleIntake, SampleOrder,
                                        array_rule, check_finite, finite_rule, int_rule, one_of)

#: This module's ROS domains, leased from the machine-wide allocator for the session.
DOMAINS = DomainLeases()


class Log:
    def __init__(self):
        self.lines = []

    def warning(self, text, **kwargs):
        assert 'throttle_duration_sec' in kwargs
        self.lines.append(text)


def Msg(topic, k, values, names=None):
    """A JointState of ``topic`` stamped k (``names``: other channel names)."""
    from hoist_msgs_py.records import to_msg
    if names is None:
        return to_msg(topic, stamp_to_ns(k), list(values))
    msg = to_msg(topic, stamp_to_ns(k), [0.0] * len(topic.channels))
    msg.name = list(names)
    msg.position = [float(v) for v in values]
    return msg


def y(k):
    v = np.zeros(len(RIG_MEASUREMENT.channels))
    v[RIG_MEASUREMENT.index('sample_index')] = k
    return v


def test_sample_order_books_duplicates_gaps_and_restarts():
    o = SampleOrder()
    assert [o.accept(k) for k in (0, 1, 1, 4, 3, 5, 0)] == \
        ['first', 'ok', 'old', 'gap', 'old', 'ok', 'restart']
    assert o.as_dict() == {'samples_accepted': 5, 'samples_out_of_order': 2, 'gaps': 1,
                           'samples_missed': 2, 'run_restarts': 1, 'last_sample': 0}


def test_intake_reads_counts_malformed_and_refuses_old_samples():
    log = Log()
    intake = SampleIntake(RIG_MEASUREMENT, 1e-3, log, 'measurement')
    assert intake.take(Msg(RIG_MEASUREMENT, 0, y(0)))[::2] == (0, 'first')
    k, values, verdict = intake.take(Msg(RIG_MEASUREMENT, 1, y(1)))
    assert (k, verdict) == (1, 'ok') and np.array_equal(values, y(1))
    bad = y(2)
    bad[RIG_MEASUREMENT.index('tension_2')] = math.nan
    assert intake.take(Msg(RIG_MEASUREMENT, 2, bad)) is None
    assert intake.take(Msg(RIG_MEASUREMENT, 2, y(2)[:3], RIG_MEASUREMENT.channels[:3])) is None
    assert intake.malformed == 2 and 'rejected measurement (2 so far)' in log.lines[-1]
    assert intake.take(Msg(RIG_MEASUREMENT, 1, y(1))) is None          # not after 1
    assert 'refused sample 1' in log.lines[-1]
    assert intake.take(Msg(RIG_MEASUREMENT, 5, y(5)))[2] == 'gap'
    assert 'gap before sample 5' in log.lines[-1]
    d = intake.as_dict()
    assert (d['malformed_rejected'], d['samples_out_of_order'], d['samples_missed']) == (2, 1, 3)
    assert 'tension_2' in d['last_error'] or 'channels' in d['last_error']


def test_an_unordered_intake_takes_every_well_formed_sample():
    intake = SampleIntake(TDO_ESTIMATE, 1e-3, None, 'tdo estimate', ordered=False)
    assert [intake.take(Msg(TDO_ESTIMATE, k, [1.0, 2.0]))[0] for k in (3, 1, 1)] == [3, 1, 1]
    assert intake.take(Msg(TDO_ESTIMATE, 4, [1.0, math.inf])) is None
    assert intake.as_dict() == {'malformed_rejected': 1, 'future_rejected': 0,
                                'last_error': intake.last_error}


def test_negative_and_far_future_stamps_are_refused_and_the_next_good_sample_is_used():
    log = Log()
    intake = SampleIntake(RIG_MEASUREMENT, 1e-3, log, 'measurement')
    assert intake.take(Msg(RIG_MEASUREMENT, 0, y(0)))[::2] == (0, 'first')
    assert intake.take(Msg(RIG_MEASUREMENT, 1, y(1)))[::2] == (1, 'ok')
    for k in (-1000, 1 + 10_000, 1 + 28 * 3600 * 1000, (2**31 - 1) * 1000):
        assert intake.take(Msg(RIG_MEASUREMENT, k, y(2))) is None, k
    assert (intake.malformed, intake.future) == (1, 3)
    assert 'before time 0' in log.lines[0] and 'more than 5 s ahead' in log.lines[-1]
    assert intake.take(Msg(RIG_MEASUREMENT, 2, y(2)))[::2] == (2, 'ok')
    assert intake.take(Msg(RIG_MEASUREMENT, 5001, y(3)))[::2] == (5001, 'gap')   # 5 s: kept
    # A stream that jumped for good: the third successive sample of the new time is used.
    far = 5001 + 60_000
    assert [intake.take(Msg(RIG_MEASUREMENT, far + i, y(4))) is None for i in range(4)] == \
        [True, True, False, False]
    assert intake.future == 5 and intake.order.last == far + 3
    d = intake.as_dict()
    assert (d['malformed_rejected'], d['future_rejected'], d['samples_out_of_order']) == \
        (1, 5, 0)


def test_an_unordered_intake_refuses_far_future_stamps_too():
    intake = SampleIntake(TDO_ESTIMATE, 1e-3, None, 'tdo estimate', ordered=False)
    assert intake.take(Msg(TDO_ESTIMATE, 3, [1.0, 2.0]))[0] == 3
    assert intake.take(Msg(TDO_ESTIMATE, 3 + 10_000, [1.0, 2.0])) is None
    assert intake.take(Msg(TDO_ESTIMATE, 2, [1.0, 2.0]))[0] == 2       # older: still used
    assert intake.take(Msg(TDO_ESTIMATE, 4, [1.0, 2.0]))[0] == 4
    assert intake.take(Msg(TDO_ESTIMATE, -1, [1.0, 2.0])) is None
    assert (intake.malformed, intake.future) == (1, 1)


def test_rules_say_what_they_want():
    assert finite_rule('positive')(0.0) == 'must be finite and > 0'
    assert finite_rule('nonnegative')(0.0) is None
    assert finite_rule('nonnegative').float_range == (0.0, math.inf)
    assert finite_rule('unit_interval')(1.0) == 'must be finite and in [0, 1)'
    assert int_rule(1)(0) == 'must be >= 1' and int_rule(1, 9)(10) == 'must be in [1, 9]'
    assert int_rule(0, 65535).int_range == (0, 65535)
    assert one_of(('a', 'b'))('c') == 'must be one of a, b'
    assert array_rule(2)([1.0]) == 'must have 2 elements'
    assert array_rule(2)([1.0, -1.0]) == 'elements must be > 0'
    assert array_rule(2, None)([1.0, math.nan]) == 'must hold finite values only'
    with pytest.raises(ParameterRuleError, match="'x' must be finite and > 0"):
        check_finite('x', -1.0)


@pytest.fixture
def ctx():
    import rclpy
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    c = rclpy.Context()
    rclpy.init(context=c, domain_id=DOMAINS['in_process'])
    yield c
    rclpy.try_shutdown(context=c)


def _node(ctx, **values):
    import rclpy
    from rclpy.parameter import Parameter
    return rclpy.create_node('probe', context=ctx, parameter_overrides=[
        Parameter(k, value=v) for k, v in values.items()])


def test_declare_puts_the_rule_and_its_range_in_the_descriptor(ctx):
    from hoist_msgs_py.node_runtime import declare
    node = _node(ctx)
    try:
        assert declare(node, 'settle_s', 0.5, 'settle time, s',
                       rule=finite_rule('nonnegative')) == 0.5
        assert declare(node, 'port', 25000, 'UDP port', rule=int_rule(1, 65535)) == 25000
        d = node.describe_parameter('settle_s')
        assert d.description == 'settle time, s' and d.additional_constraints == 'finite and >= 0'
        assert d.floating_point_range[0].from_value == 0.0
        i = node.describe_parameter('port')
        assert (i.integer_range[0].from_value, i.integer_range[0].to_value) == (1, 65535)
        from rclpy.parameter import Parameter
        r = node.set_parameters([Parameter('port', value=70000)])[0]
        assert not r.successful                     # rclpy enforces the range by itself
    finally:
        node.destroy_node()


@pytest.mark.parametrize('name,value,default,rule,text', [
    ('port', 0, 25000, int_rule(1, 65535), "parameter 'port' must be in [1, 65535] (got 0)"),
    ('settle_s', -1.0, 0.5, finite_rule('nonnegative'),
     "parameter 'settle_s' must be finite and >= 0 (got -1.0)"),
    ('gain', 5, 5.0, finite_rule('positive'), "parameter 'gain' must be of type double"),
    ('mode', 'fast', 'slow', one_of(('slow', 'lockstep')),
     "parameter 'mode' must be one of slow, lockstep (got 'fast')"),
])
def test_declare_refuses_a_bad_value_naming_the_parameter_and_the_rule(
        ctx, name, value, default, rule, text):
    from hoist_msgs_py.node_runtime import declare
    node = _node(ctx, **{name: value})
    try:
        with pytest.raises(ParameterRuleError) as err:
            declare(node, name, default, 'x', rule=rule)
        assert str(err.value).startswith(text), str(err.value)
    finally:
        node.destroy_node()


def test_realtime_scheduling_refused_warns_and_goes_on(monkeypatch):
    from hoist_msgs_py.node_runtime import realtime_scheduling

    def refuse(*args):
        raise PermissionError(1, 'Operation not permitted')
    monkeypatch.setattr(os, 'sched_setscheduler', refuse)
    said = []
    assert realtime_scheduling(10, said.append) is False
    assert 'SCHED_FIFO, priority 10' in said[0] and 'normal priority' in said[0]


def test_lock_memory_refused_warns_and_goes_on(monkeypatch):
    import ctypes
    import errno

    from hoist_msgs_py import node_runtime

    class Libc:
        def mlockall(self, flags):
            assert flags == 3                       # MCL_CURRENT | MCL_FUTURE
            return -1
    monkeypatch.setattr(ctypes, 'CDLL', lambda *a, **k: Libc())
    monkeypatch.setattr(ctypes, 'get_errno', lambda: errno.ENOMEM)
    said = []
    assert node_runtime.lock_memory(said.append) is False
    assert len(said) == 1 and 'mlockall' in said[0] and 'Cannot allocate memory' in said[0]
    assert node_runtime.memory_locked() is False


class _Node:
    def __init__(self, timing=None):
        self.timing = timing

    def has_parameter(self, name):
        return name == 'timing' and self.timing is not None

    def get_parameter(self, name):
        import types
        return types.SimpleNamespace(value=self.timing)


@pytest.mark.parametrize('timing, asked, fifo_ok, lock, want_fifo, want_lock, got', [
    ('realtime', None, True, 'auto', 50, True, {'rt_priority': 50, 'memory_locked': True}),
    ('lockstep', None, True, 'auto', None, False, {'rt_priority': 0, 'memory_locked': False}),
    (None, None, True, 'auto', None, False, {'rt_priority': 0, 'memory_locked': False}),
    ('realtime', 0, True, 'auto', None, False, {'rt_priority': 0, 'memory_locked': False}),
    ('lockstep', 30, True, 'auto', 30, True, {'rt_priority': 30, 'memory_locked': True}),
    ('realtime', None, False, 'auto', 50, False, {'rt_priority': 0, 'memory_locked': False}),
    ('realtime', None, False, 'on', 50, True, {'rt_priority': 0, 'memory_locked': True}),
    ('realtime', None, True, 'off', 50, False, {'rt_priority': 50, 'memory_locked': False}),
])
def test_real_time_setup_defaults_to_50_in_real_time_and_reports_what_it_got(
        monkeypatch, timing, asked, fifo_ok, lock, want_fifo, want_lock, got):
    from hoist_msgs_py import node_runtime

    calls = {}
    monkeypatch.setattr(node_runtime, 'realtime_scheduling',
                        lambda prio, warn: calls.update(fifo=prio) or fifo_ok)
    monkeypatch.setattr(node_runtime, 'lock_memory',
                        lambda warn: calls.update(lock=True) or True)
    nodes = [_Node(), _Node(timing)]
    assert node_runtime.real_time_setup(nodes, asked, lock, print) == got
    assert calls.get('fifo') == want_fifo and calls.get('lock', False) is want_lock


def test_thread_rt_priority_reads_the_calling_thread():
    import threading

    from hoist_msgs_py.node_runtime import thread_rt_priority

    assert thread_rt_priority() == 0
    seen = []

    def fifo():
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(7))
        except OSError:
            seen.append(None)
            return
        seen.append(thread_rt_priority())
    t = threading.Thread(target=fifo)
    t.start()
    t.join()
    if seen == [None]:
        pytest.skip('SCHED_FIFO not permitted here')
    assert seen == [7] and thread_rt_priority() == 0    # this thread is left as it was


def test_normal_scheduling_puts_every_fifo_thread_of_the_process_back():
    import threading

    from hoist_msgs_py.node_runtime import normal_scheduling, thread_rt_priority

    ready, done = threading.Event(), threading.Event()
    seen = []

    def fifo():
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(5))
            seen.append(thread_rt_priority())
        except OSError:
            seen.append(None)
        ready.set()
        done.wait(10)
        seen.append(thread_rt_priority())
    t = threading.Thread(target=fifo)
    t.start()
    ready.wait(10)
    try:
        moved = normal_scheduling()
    finally:
        done.set()
        t.join()
    if seen[0] is None:
        pytest.skip('SCHED_FIFO not permitted here')
    assert seen == [5, 0] and moved >= 1


def test_freeze_start_up_freezes_late_objects_only_where_the_process_froze_before():
    import gc

    from hoist_msgs_py.node_runtime import freeze_start_up

    gc.unfreeze()                                   # whatever the session froze: back
    try:
        assert freeze_start_up(only_if_frozen=True) is False and gc.get_freeze_count() == 0
        assert freeze_start_up() is True
        frozen = gc.get_freeze_count()
        late = [[i] for i in range(1000)]           # built after the freeze
        assert freeze_start_up(only_if_frozen=True) is True
        assert gc.get_freeze_count() >= frozen + len(late)
    finally:
        gc.unfreeze()


def test_container_refuses_an_rt_priority_out_of_range(capsys):
    from hoist_msgs_py.container import main
    with pytest.raises(SystemExit) as info:
        main(['--rt-priority', '100', '--node', 'tdo'])
    assert info.value.code == 2 and '--rt-priority must be in [0, 99]' in capsys.readouterr().err


_EARLY_SIGINT = """
import os, signal, sys, time
import rclpy
from rclpy.node import Node
from sensor_msgs.msg import JointState
from hoist_msgs_py.node_runtime import run_node

def factory():
    node = Node('early')
    if sys.argv[1] == 'sigint':
        os.kill(os.getpid(), signal.SIGINT)     # as a user's Ctrl-C while the node builds
        end = time.monotonic() + 20
        while rclpy.ok() and time.monotonic() < end:
            time.sleep(0.01)
    else:
        raise RuntimeError('a build error of the node itself')
    node.create_publisher(JointState, 'x', 10)  # raises: the context is shut down
    return node

sys.exit(run_node('early', factory, ['early']))
"""


@pytest.mark.parametrize('case', ['sigint', 'error'])
def test_run_node_ends_cleanly_on_sigint_while_the_node_builds(case):
    # Five node processes started together on a loaded machine took seconds to build; a
    # SIGINT then made create_publisher raise on the shut-down context and the process died
    # with a traceback (exit 1). A real build error must still surface.
    import subprocess
    import sys
    env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAINS['process']),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    run = subprocess.run([sys.executable, '-c', _EARLY_SIGINT, case], env=env,
                         capture_output=True, text=True, timeout=60)
    if case == 'sigint':
        assert run.returncode == 0 and 'Traceback' not in run.stderr, run.stderr
    else:
        assert run.returncode == 1 and 'a build error of the node itself' in run.stderr


_TEARDOWN = """
import sys, time
from hoist_msgs_py.node_runtime import teardown_deadline
with teardown_deadline(0.5):
    if sys.argv[1] == 'hung':
        sum(range(10 ** 12))    # one native call that keeps the GIL, as the hung destroy_node
time.sleep(1.0)                 # the timer was cancelled: nothing fires after the block
print('ended')
"""


@pytest.mark.parametrize('case', ['hung', 'normal'])
def test_teardown_deadline_ends_a_teardown_stuck_in_native_code(case):
    import subprocess
    import sys
    import time
    t0 = time.monotonic()
    run = subprocess.run([sys.executable, '-c', _TEARDOWN, case], capture_output=True,
                         text=True, timeout=120)
    from hoist_msgs_py.node_runtime import EXIT_TEARDOWN_HUNG
    if case == 'hung':
        assert run.returncode == EXIT_TEARDOWN_HUNG, run.stderr
        assert run.stderr.startswith('Timeout (0:00:00.500000)!'), run.stderr
        assert 'ended' not in run.stdout and time.monotonic() - t0 < 60
    else:
        assert run.returncode == 0 and run.stdout == 'ended\n', run.stderr


@pytest.mark.parametrize('argv, code, out, err', [
    (['tdo'], None, '', ''),
    (['tdo', '--ros-args', '-p', 'x:=1', '-r', '__ns:=/a'], None, '', ''),
    (['tdo', '--help'], 0, 'usage: tdo [--rt-priority N] [--lock-memory', ''),
    (['tdo', '--rt-priority', '50', '--lock-memory=off', '--ros-args', '-p', 'x:=1'], None, '',
     ''),
    (['tdo', '--rt-priority', '100'], 2, '', 'tdo: --rt-priority must be an integer in [0, 99]'),
    (['tdo', '--rt-priority'], 2, '', 'tdo: --rt-priority needs a value'),
    (['tdo', '--lock-memory', 'maybe'], 2, '', 'tdo: --lock-memory must be one of auto, on, off'),
    (['tdo', '-h', '--ros-args', '-p', 'x:=1'], 0, 'usage: tdo', ''),
    (['tdo', '--rate', '5'], 2, '', 'tdo: unrecognised arguments: --rate 5 (a node takes ROS'),
    (['tdo', '--ros-args', '-p', 'x:=1', '--', 'extra'], 2, '', 'arguments: extra'),
])
def test_check_command_line_answers_help_and_refuses_stray_flags(argv, code, out, err, capsys):
    from hoist_msgs_py.node_runtime import check_command_line
    assert check_command_line('tdo', argv) == code
    got = capsys.readouterr()
    assert got.out.startswith(out) and (err in got.err if err else got.err == '')


@pytest.mark.parametrize('flag, code, stream, text', [
    ('--help', 0, 'stdout', 'usage: rig_sim [--rt-priority N]'),
    ('--profile', 2, 'stderr', 'rig_sim: unrecognised arguments: --profile'),
])
def test_a_node_given_a_flag_answers_without_starting(flag, code, stream, text):
    # rig_sim --help used to start a simulated rig that ignored the flag
    import subprocess
    import sys
    env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAINS['process']),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    run = subprocess.run([os.path.join(os.path.dirname(sys.executable), 'rig_sim'), flag],
                         env=env, capture_output=True, text=True, timeout=60)
    assert run.returncode == code and text in getattr(run, stream), run
    assert '[INFO]' not in run.stderr + run.stdout     # no node started, no rig announced


def test_a_node_process_takes_its_rt_priority_flag(tmp_path):
    """``rig_sim --rt-priority 7``: its thread under SCHED_FIFO 7, memory locked (auto)."""
    import subprocess
    import sys
    import time
    env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAINS['process']),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    log = tmp_path / 'rig.log'
    with open(log, 'w') as fh:
        p = subprocess.Popen([os.path.join(os.path.dirname(sys.executable), 'rig_sim'),
                              '--rt-priority', '7', '--ros-args', '-p', 'timing:=lockstep'],
                             stdout=fh, stderr=subprocess.STDOUT, env=env)
    try:
        t_end = time.monotonic() + 60
        while time.monotonic() < t_end and 'activated' not in log.read_text():
            assert p.poll() is None, log.read_text()
            time.sleep(0.1)
        text = log.read_text()
        assert 'activated' in text, text
        if 'refused' in text:
            pytest.skip(f'not permitted on this machine: {text}')
        with open(f'/proc/{p.pid}/status') as fh:
            vmlck = next(int(ln.split()[1]) for ln in fh if ln.startswith('VmLck:'))
        assert os.sched_getscheduler(p.pid) == os.SCHED_FIFO, text
        assert os.sched_getparam(p.pid).sched_priority == 7 and vmlck > 0, text
    finally:
        p.terminate()
        p.wait(30)
