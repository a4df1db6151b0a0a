"""Every node process a runner starts ends with it, and each graph keeps to its own domain.

Measured from outside the runner: its node processes are found in /proc by their command line
(the params files under ``OUT/graph/``) and their environment, and a witness node on the
graph's domain listens for samples after the runner is gone.

- SIGTERM (and SIGHUP) to ``hoist-experiment --mode graph --layout processes`` mid-run take
  the path of Ctrl-C: every node stopped, the bag closed, exit 128 + the signal.
- SIGKILL of the runner: its nodes get the parent-death signal and stop within their
  teardown bound.
- Two runners started together, neither given a domain, lease two ids from the machine-wide
  allocator, and each bag holds exactly its own run (each equals its offline run, seeds
  differ).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Dict, List

import numpy as np
import pytest
import yaml

from hoist_msgs_py.contract import RECORD_TOPICS

BIN = Path(sys.executable).parent
#: Longest wait for a graph's first samples (five node processes start and JIT), s.
START_S = 180.0
#: SIGTERM -> runner gone: stop_nodes' SIGINT, SIGTERM and SIGKILL rounds (STOP_TIMEOUT_S
#: each) plus its own watcher's teardown; a loaded machine meets it.
TERM_BOUND_S = 45.0
#: SIGKILL of the runner -> no node left: the nodes' teardown deadline plus slack.
KILL_BOUND_S = 15.0
#: How long the witness listens for samples after the runner is gone, s.
QUIET_S = 1.0


def node_processes(marker: str) -> Dict[int, str]:
    """Return ``{pid: ROS_DOMAIN_ID}`` of every live process whose command line has ``marker``.

    Read from /proc (zombies have no command line and are not counted).
    """
    found = {}
    for entry in os.listdir('/proc'):
        if not entry.isdigit():
            continue
        try:
            with open(f'/proc/{entry}/cmdline', 'rb') as fh:
                cmd = fh.read().decode(errors='replace')
            if marker not in cmd:
                continue
            with open(f'/proc/{entry}/environ', 'rb') as fh:
                env = dict(kv.split('=', 1) for kv in fh.read().decode(errors='replace')
                           .split('\0') if '=' in kv)
        except OSError:                 # gone meanwhile, or not ours to read
            continue
        found[int(entry)] = env.get('ROS_DOMAIN_ID', '')
    return found


def runner_env(domain_id: int = None) -> Dict[str, str]:
    drop = ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE')
    env = {k: v for k, v in os.environ.items() if k not in drop}
    if domain_id is not None:
        env.update(ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    env['PYTHONUNBUFFERED'] = '1'
    return env


def start_runner(out: Path, env: Dict[str, str], *args: str) -> subprocess.Popen:
    log = open(out.parent / f'{out.name}.log', 'w')
    try:
        return subprocess.Popen([str(BIN / 'hoist-experiment'), '--mode', 'graph', '--layout',
                                 'processes', '--controllers', 'pi', '--out', str(out), *args],
                                env=env, stdout=log, stderr=subprocess.STDOUT)
    finally:
        log.close()


def runner_log(out: Path) -> str:
    return (out.parent / f'{out.name}.log').read_text(errors='replace')[-4000:]


@pytest.mark.parametrize('sig', [signal.SIGTERM, signal.SIGKILL])
def test_a_signal_to_the_runner_mid_graph_leaves_no_node(sig, tmp_path, domain_id, make_probe):
    """The paper profile (30 000 lock-step samples: running long after the signal)."""
    out = tmp_path / 'run'
    marker = str(out / 'graph') + '/'
    witness = make_probe('witness')
    witness.policy = lambda k, y: None               # listens only: no command of its own
    runner = start_runner(out, runner_env(domain_id))
    try:
        assert witness.spin_until(lambda: len(witness.y) >= 100 or runner.poll() is not None,
                                  START_S), runner_log(out)
        assert runner.poll() is None, runner_log(out)
        nodes = node_processes(marker)
        assert len(nodes) == 5 and set(nodes.values()) == {str(domain_id)}, nodes
        t_sig = time.monotonic()
        runner.send_signal(sig)
        bound = TERM_BOUND_S if sig == signal.SIGTERM else KILL_BOUND_S
        left = nodes
        while time.monotonic() < t_sig + bound:
            witness.spin_until(lambda: False, 0.1)
            left = node_processes(marker)
            if not left and runner.poll() is not None:
                break
        t_gone = time.monotonic() - t_sig
        rc = runner.wait(5)
        assert not left, (f'{len(left)} node processes of the run left {bound:g} s after '
                          f'{signal.Signals(sig).name}: {left}')
        print(f'{signal.Signals(sig).name}: every node gone {t_gone:.1f} s after the signal')
        n_seen = (len(witness.y), len(witness.applied), len(witness.clock))
        witness.spin_until(lambda: False, QUIET_S)
        assert (len(witness.y), len(witness.applied), len(witness.clock)) == n_seen, \
            'samples arrived on the domain after every node had gone'
        if sig == signal.SIGTERM:
            log = runner_log(out)
            assert rc == 128 + signal.SIGTERM, log
            assert 'stopped by SIGTERM' in log, log
            assert 'Traceback' not in log, log
            # the recorder was stopped in order and closed its bag
            assert (out / 'bags' / 'pi' / 'metadata.yaml').is_file(), log
        else:
            assert rc == -signal.SIGKILL
    finally:
        if runner.poll() is None:
            runner.kill()
            runner.wait(10)
        for pid in node_processes(marker):           # never leave one behind, even on failure
            os.kill(pid, signal.SIGKILL)


def test_stop_on_signals_turns_sighup_and_sigterm_into_keyboardinterrupt():
    code = ('import os, signal\n'
            'from hoist_experiments.graph_processes import (Stopped, interrupted_exit_code,\n'
            '                                           stop_on_signals)\n'
            'stop_on_signals()\n'
            'for sig in (signal.SIGHUP, signal.SIGTERM):\n'
            '    try:\n'
            '        os.kill(os.getpid(), sig)\n'
            '        signal.pause()\n'
            '    except KeyboardInterrupt as exc:\n'
            '        assert isinstance(exc, Stopped) and exc.signum == sig\n'
            '        print(exc, interrupted_exit_code(exc))\n'
            '    import hoist_experiments.graph_processes as g\n'
            '    g._stop_signal.clear()\n'
            'print("done")\n')
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split('\n')[:3] == ['stopped by SIGHUP 129', 'stopped by SIGTERM 143',
                                           'done'], proc.stdout


def test_a_second_stop_signal_does_not_cut_the_stop_short():
    code = ('import os, signal, time\n'
            'from hoist_experiments.graph_processes import stop_on_signals\n'
            'stop_on_signals()\n'
            'try:\n'
            '    os.kill(os.getpid(), signal.SIGTERM)\n'
            '    signal.pause()\n'
            'except KeyboardInterrupt:\n'
            '    os.kill(os.getpid(), signal.SIGTERM)   # while stopping: ignored\n'
            '    time.sleep(0.2)\n'
            '    print("stopped in order")\n')
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0 and proc.stdout.strip() == 'stopped in order', proc.stderr
    assert 'SIGTERM: already stopping' in proc.stderr


def test_a_child_whose_runner_died_before_prctl_ends_itself():
    """The race of PR_SET_PDEATHSIG: a parent that died before the setting took hold is seen
    from the child (its parent pid changed) and the child exits 125 before exec."""
    code = ('import os, subprocess, sys\n'
            'from hoist_experiments import graph_processes as graph\n'
            'real = os.getpid\n'
            'os.getpid = lambda: -1          # the runner the child will not find\n'
            'setup = graph.child_setup()\n'
            'os.getpid = real\n'
            'p = subprocess.run([sys.executable, "-c", "print(1)"], preexec_fn=setup,\n'
            '                   capture_output=True, text=True)\n'
            'print(p.returncode, repr(p.stdout))\n')
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr
    from hoist_experiments.graph_processes import EXIT_ORPHANED
    assert proc.stdout.strip() == f"{EXIT_ORPHANED} ''", proc.stdout


def test_a_child_forked_from_another_thread_outlives_that_thread(tmp_path):
    """PR_SET_PDEATHSIG fires when the forking *thread* ends: a node started from a worker
    thread (a test's runner thread) must not die with it, so it is not set there."""
    import threading

    from hoist_experiments.graph_processes import start_process, stop_nodes

    box = {}
    t = threading.Thread(target=lambda: box.update(p=start_process(
        'sleeper', [sys.executable, '-c', 'import time; time.sleep(60)'],
        tmp_path / 'sleeper.log', dict(os.environ))))
    t.start()
    t.join(30)
    try:
        time.sleep(1.0)
        assert box['p'].popen.poll() is None, 'the child died with the thread that forked it'
    finally:
        stop_nodes([box['p']], timeout_s=5)


def test_two_graphs_at_once_on_one_machine_each_record_only_their_own(tmp_path,
                                                                      tiny_scenario):
    """Two runners, no ROS_DOMAIN_ID given: distinct leased domains, and each bag equals the
    offline run of its own seed, sample for sample."""
    from hoist_bags.bag_reader import read_run
    from hoist_experiments.offline import run_offline

    scen = tmp_path / 'tiny.yaml'
    scen.write_text(yaml.safe_dump(tiny_scenario.to_dict(), sort_keys=False))
    outs = [tmp_path / f'run{i}' for i in (1, 2)]
    seeds = (11, 12)
    runners = [start_runner(o, runner_env(), '--scenario', str(scen), '--seed', str(s))
               for o, s in zip(outs, seeds)]
    domains: List[set] = [set(), set()]
    try:
        t_end = time.monotonic() + START_S + 120
        while any(r.poll() is None for r in runners) and time.monotonic() < t_end:
            for i, o in enumerate(outs):
                domains[i] |= set(node_processes(str(o / 'graph') + '/').values())
            time.sleep(0.1)
        rcs = [r.wait(30) for r in runners]
    finally:
        for r in runners:
            if r.poll() is None:
                r.kill()
                r.wait(10)
    assert rcs == [0, 0], [runner_log(o) for o in outs]
    assert all(len(d) == 1 for d in domains) and not domains[0] & domains[1], domains
    for o, seed in zip(outs, seeds):
        graph = read_run(o / 'bags' / 'pi', 'pi')
        offline = run_offline(tiny_scenario, 'pi', seed=seed)
        for topic in RECORD_TOPICS:
            g, f = graph.series[topic.name], offline.series[topic.name]
            assert len(g.stamps_ns) == 750, (o.name, topic.name, len(g.stamps_ns))
            assert np.array_equal(g.stamps_ns, f.stamps_ns), (o.name, topic.name)
            assert np.array_equal(g.values, f.values, equal_nan=True), (o.name, topic.name)
    a = read_run(outs[0] / 'bags' / 'pi', 'pi').series[RECORD_TOPICS[0].name].values
    b = read_run(outs[1] / 'bags' / 'pi', 'pi').series[RECORD_TOPICS[0].name].values
    assert not np.array_equal(a, b, equal_nan=True)      # the seeds made two distinct runs
