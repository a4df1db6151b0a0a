"""``hoist_container``: the node list, the factories by name, each node's own ``--ros-args``."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hoist_msgs_py.container import (NODE_FACTORIES, ContainerError, resolve_factory,
                                     split_node_args)

CONTAINER = str(Path(sys.executable).parent / 'hoist_container')


def test_split_gives_each_node_the_arguments_after_its_name():
    own, nodes = split_node_args(['--gc', 'off', '--node', 'tdo', '--ros-args', '-r',
                                  '__ns:=/a', '--node', 'cdo', '--ros-args', '-p', 'x:=1'])
    assert own == ['--gc', 'off']
    assert nodes == [('tdo', ['--ros-args', '-r', '__ns:=/a']),
                     ('cdo', ['--ros-args', '-p', 'x:=1'])]


@pytest.mark.parametrize('argv,words', [
    ([], 'no node given'),
    (['--node'], 'needs a node name'),
    (['--node', '--ros-args'], 'needs a node name'),
])
def test_split_refuses_a_list_without_nodes(argv, words):
    with pytest.raises(ContainerError, match=words):
        split_node_args(argv)


def test_every_factory_of_the_table_resolves_to_a_callable():
    for name in NODE_FACTORIES:
        assert callable(resolve_factory(name)), name
    assert resolve_factory('hoist_bags.recorder_node:Recorder') is \
        resolve_factory('recorder')


@pytest.mark.parametrize('spec,words', [
    ('no_such_node', "unknown node 'no_such_node'"),
    ('no_such_module:make', "cannot import 'no_such_module'"),
    ('hoist_msgs_py.contract:no_such_factory', "has no 'no_such_factory'"),
    ('hoist_msgs_py.contract:DEFAULT_NAMESPACE', 'is not callable'),
])
def test_resolve_names_what_is_wrong(spec, words):
    with pytest.raises(ContainerError, match=words):
        resolve_factory(spec)


def _env(domain_id):
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', PYTHONUNBUFFERED='1')
    return env


def test_a_bad_node_name_or_parameter_is_refused_with_exit_2(tmp_path, domain_id):
    p = subprocess.run([CONTAINER, '--node', 'rig_simm'], env=_env(domain_id), capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 2 and "unknown node 'rig_simm'" in p.stderr, p.stderr
    p = subprocess.run([CONTAINER, '--node', 'cdo', '--node', 'tdo', '--ros-args', '-p',
                        'dt_s:=-1.0'], env=_env(domain_id), capture_output=True, text=True,
                       timeout=120)
    out = p.stdout + p.stderr
    assert p.returncode == 2, out
    assert 'hoist_container: tdo: ' in out and 'dt_s' in out, out


def test_two_recorders_in_two_namespaces_take_their_own_ros_args(tmp_path, domain_id):
    """Each node gets only its own arguments (namespace, parameters); SIGINT closes both bags
    and the process exits 0."""
    bags = {ns: tmp_path / ns for ns in ('a', 'b')}
    argv = [CONTAINER]
    for ns, bag in bags.items():
        argv += ['--node', 'recorder', '--ros-args', '-r', f'__ns:=/{ns}', '-p',
                 f'output:={bag}', '-p', f'label:=run_{ns}']
    log = tmp_path / 'container.log'
    with open(log, 'w') as fh:
        p = subprocess.Popen(argv, stdout=fh, stderr=subprocess.STDOUT, env=_env(domain_id))
    try:
        t_end = time.monotonic() + 60
        while time.monotonic() < t_end and log.read_text().count('recording ') < 2:
            assert p.poll() is None, log.read_text()
            time.sleep(0.1)
        text = log.read_text()
        assert f'topics of /a to {bags["a"]}' in text and f'topics of /b to {bags["b"]}' in text
        p.send_signal(signal.SIGINT)
        assert p.wait(30) == 0, log.read_text()
    finally:
        if p.poll() is None:
            p.kill()
    for ns, bag in bags.items():
        meta = (bag / 'metadata.yaml').read_text()
        assert f'run_{ns}' in meta and f'/{ns}/rig/measurement' in meta, meta


def test_shared_sim_time_one_clock_subscription_drives_every_node_s_clock(domain_id):
    """``share_sim_time``: one ``/clock`` subscription per process, every clock follows it."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rosgraph_msgs.msg import Clock

    from hoist_msgs_py.container import share_sim_time

    def clock_subs(nodes):
        return [s for n in nodes for s in n.subscriptions if s.topic_name == '/clock']

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id)
    sim = [Parameter('use_sim_time', value=True)]
    nodes = [Node(f'n{i}', context=context, parameter_overrides=sim) for i in range(3)]
    wall = Node('wall', context=context)
    source = Node('source', context=context)
    try:
        assert len(clock_subs(nodes)) == 3          # each node on its own
        assert share_sim_time([wall, *nodes]) == nodes
        assert len(clock_subs(nodes + [wall])) == 1
        assert all(n.get_parameter('use_sim_time').value for n in nodes)
        pub = source.create_publisher(Clock, '/clock', 10)
        executor = SingleThreadedExecutor(context=context)
        for n in (*nodes, wall, source):
            executor.add_node(n)
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = 12, 345
        end = time.monotonic() + 30
        while time.monotonic() < end and any(
                n.get_clock().now().nanoseconds != 12_000_000_345 for n in nodes):
            pub.publish(msg)
            executor.spin_once(timeout_sec=0.05)
        assert [n.get_clock().now().nanoseconds for n in nodes] == [12_000_000_345] * 3
        assert wall.get_clock().now().nanoseconds > 10**18      # still wall time
        # A node set back to wall time leaves the shared source (its own time source).
        nodes[2].set_parameters([Parameter('use_sim_time', value=False)])
        assert nodes[2].get_clock().now().nanoseconds > 10**18
        executor.shutdown()
    finally:
        for n in (*nodes, wall, source):
            n.destroy_node()
        rclpy.try_shutdown(context=context)


def test_the_cpu_report_times_every_garbage_collection_by_generation():
    import gc

    from hoist_msgs_py.container import CpuAccount

    account = CpuAccount()
    account.watch_gc()
    try:
        gc.collect(0)
        gc.collect()
    finally:
        account.unwatch_gc()
    report = account.report()['gc']
    assert report['0']['count'] >= 1 and report['2']['count'] >= 1, report
    assert 0 <= report['2']['max_ms'] <= report['2']['total_ms']
    gc.collect()                                    # no longer counted
    assert account.report()['gc']['2']['count'] == report['2']['count']


def test_the_cpu_report_counts_the_page_faults_of_the_spin_only():
    import numpy as np

    from hoist_msgs_py.container import CpuAccount

    account = CpuAccount()
    assert account.report()['page_faults'] == {}       # no spin yet: nothing counted
    account.begin_spin()
    fresh = np.ones(4 << 20)                           # 32 MB, every page touched
    account.end_spin()
    after = np.ones(4 << 20)                           # after the spin: not counted
    faults = account.report()['page_faults']
    assert set(faults) == {'minor', 'major', 'executor_thread_minor', 'executor_thread_major'}
    assert faults['executor_thread_minor'] >= 1 and faults['minor'] >= faults[
        'executor_thread_minor'] and faults['major'] >= 0, faults
    assert account.report()['page_faults'] == faults
    del fresh, after


def _scheduling(pid):
    """Return (policy, priority) of a process's main thread and its locked memory, kB."""
    with open(f'/proc/{pid}/status') as fh:
        vmlck = next(int(ln.split()[1]) for ln in fh if ln.startswith('VmLck:'))
    return os.sched_getscheduler(pid), os.sched_getparam(pid).sched_priority, vmlck


@pytest.mark.parametrize('timing, flags, want', [
    ('realtime', [], (os.SCHED_FIFO, 50, True)),
    ('realtime', ['--rt-priority', '0'], (os.SCHED_OTHER, 0, False)),
    ('lockstep', [], (os.SCHED_OTHER, 0, False)),
])
def test_a_real_time_rig_gets_sched_fifo_50_and_locked_memory_by_default(tmp_path, timing,
                                                                         flags, want,
                                                                         domain_id):
    """Default: SCHED_FIFO 50 and mlockall where a node runs in real time; 0 turns it off;
    lock-step keeps normal scheduling. Skipped where the machine refuses them (a warning)."""
    argv = [CONTAINER, *flags, '--node', 'rig_sim', '--ros-args', '-r', '__ns:=/rt', '-p',
            f'timing:={timing}', '-p', 'max_steps:=600000']
    log = tmp_path / 'container.log'
    with open(log, 'w') as fh:
        p = subprocess.Popen(argv, stdout=fh, stderr=subprocess.STDOUT, env=_env(domain_id))
    try:
        t_end = time.monotonic() + 60
        while time.monotonic() < t_end and 'activated' not in log.read_text():
            assert p.poll() is None, log.read_text()
            time.sleep(0.1)
        text = log.read_text()
        assert 'activated' in text, text
        if want[0] == os.SCHED_FIFO and 'refused' in text:
            pytest.skip(f'not permitted on this machine: {text}')
        policy, priority, vmlck = _scheduling(p.pid)
        assert (policy, priority, vmlck > 0) == want, text
        p.send_signal(signal.SIGINT)
        assert p.wait(30) == 0, log.read_text()
    finally:
        if p.poll() is None:
            p.kill()
