"""Fault injection in the graph: ``kill -9`` of the controller mid-profile.

The graph runs as separate processes through :func:`hoist_experiments.graph.run_one` (what
``hoist-experiment --mode graph`` runs per controller). Mid-profile the controller process is
killed with SIGKILL. Required:

- the rig reaches the safe state (0 V, fault latched) within 25 ms of its watchdog time after
  the last command: the bag names the samples (the last one applied, the first at 0 V), a
  listener in this test (its own process's wall clock, not the rig's figure) times them;
- the run is reported as aborted with the reason (``record.meta['aborted']`` names the
  watchdog), not as a crash of the runner, and no metrics of a partial run pass for a result;
- every other node (recorder, tdo, cdo, rig) shuts down cleanly: the rig exits with its fault
  code 3, the others with 0 after SIGINT; the bag is complete and readable.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path
from typing import Any, List, Optional, Tuple

import numpy as np
import pytest

from hoist_msgs_py import contract
from hoist_msgs_py.contract import RIG_APPLIED, RIG_MEASUREMENT, VALVE_COMMAND
from toolkit import SpinThread

#: The rig's watchdog in this run, s (lock-step graph runs default to 2 s, see graph.py). Not
#: the rig's 20 ms: in lock-step the controller answers each sample as fast as it can, and on a
#: loaded 2-core machine one answer took 128 ms, which a 100 ms watchdog took for a death.
WATCHDOG_S = 0.25
#: Kill the controller once this test has seen the rig publish this sample (hoisting).
KILL_AT = 1200
#: The issue's bound: the watchdog trips within this of its setting, measured outside the rig.
WATCHDOG_BOUND_S = 0.025
#: Niceness of the listener's executor thread (best effort, as the conformance commander's): it
#: shares the test process and the 2 cores with the graph runner and the other engineers' jobs.
LISTENER_NICE = -5
I_SAFE = RIG_APPLIED.index('safe_state')
I_U = (RIG_APPLIED.index('valve_voltage_1'), RIG_APPLIED.index('valve_voltage_2'))


class Listener:
    """Subscribes to the rig's measurement and applied voltages; records arrival wall times."""

    def __init__(self, domain: int) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.experimental import EventsExecutor
        from sensor_msgs.msg import JointState

        from hoist_msgs_py.ros_qos import qos_profile

        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node('fault_listener', namespace=contract.DEFAULT_NAMESPACE,
                                      context=self.ctx)
        q = qos_profile(contract.SAMPLE_QOS)
        self.y: List[Tuple[float, int]] = []
        self.applied: List[Tuple[float, int, np.ndarray]] = []
        self.cmd: List[Tuple[float, int]] = []
        self.node.create_subscription(JointState, RIG_MEASUREMENT.name, self._on_y, q)
        self.node.create_subscription(JointState, RIG_APPLIED.name, self._on_applied, q)
        self.node.create_subscription(JointState, VALVE_COMMAND.name, self._on_cmd, q)
        self.executor = EventsExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self._spinner = SpinThread(self.executor, LISTENER_NICE)

    def _on_y(self, msg: Any) -> None:
        from hoist_msgs_py.records import sample_of
        self.y.append((time.monotonic(), sample_of(msg)))

    def _on_applied(self, msg: Any) -> None:
        from hoist_msgs_py.records import sample_of
        self.applied.append((time.monotonic(), sample_of(msg), np.asarray(msg.position)))

    def _on_cmd(self, msg: Any) -> None:
        from hoist_msgs_py.records import sample_of
        self.cmd.append((time.monotonic(), sample_of(msg)))

    def last_k(self) -> int:
        return self.y[-1][1] if self.y else -1

    def close(self) -> None:
        import rclpy
        self._spinner.stop()
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def log_tail(out: Path, node: str, n: int = 3000) -> str:
    path = out / 'logs' / 'pi' / f'{node}.log'
    return path.read_text(errors='replace')[-n:] if path.exists() else '(no log)'


def find_pid(marker: str) -> Optional[int]:
    """Return the pid of the process whose command line contains ``marker`` (a unique path)."""
    for entry in Path('/proc').iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmdline = (entry / 'cmdline').read_bytes().replace(b'\0', b' ').decode()
        except OSError:
            continue
        if marker in cmdline:
            return int(entry.name)
    return None


def long_scenario() -> Tuple[Any, Path]:
    """The paper's 30 s profile: the kill ends the run, so its length costs nothing, and the
    run cannot end before this process's listener (which may lag the lock-stepped graph by
    thousands of samples on a loaded machine) has seen sample :data:`KILL_AT`."""
    from hoist_msgs_py.scenario import load_scenario, packaged_scenario_path

    path = Path(packaged_scenario_path('paper_rig.yaml'))
    return load_scenario(path), path


def wait_sample(listener: Listener, k: int, alive: Any, timeout_s: float = 150.0,
                why: Any = lambda: '') -> None:
    t_end = time.monotonic() + timeout_s
    while listener.last_k() < k:
        assert alive(), (f'the run ended before the listener saw sample {k} (it saw '
                         f'{listener.last_k()}): {why()}')
        assert time.monotonic() < t_end, f'the rig never reached sample {k}'
        time.sleep(0.005)


def watchdog_reaction_s(k_safe: int, applied: List[Tuple[float, int, np.ndarray]]) -> float:
    """Return the wall time from the rig's last normal sample to its first safe one, s.

    ``k_safe`` is the first safe-state sample of the recorded bag; ``applied`` is what an
    independent listener received of ``RIG_APPLIED`` (receive time, sample, values). In
    lock-step the rig publishes the applied record of sample k_safe - 1 the moment it takes the
    last command (stamped k_safe - 1) and the 0 V record of k_safe the moment its watchdog
    trips: the time between the two arrivals at one subscription is the rig's reaction (the
    transport hop is in both and cancels). Nothing of it is the rig's own figure.
    """
    last = [t for t, k, a in applied if k == k_safe - 1 and a[I_SAFE] == 0.0]
    first_safe = [t for t, k, a in applied if k == k_safe and a[I_SAFE] == 1.0]
    assert last, f'the listener did not receive the applied record of sample {k_safe - 1}'
    assert first_safe, f'the listener did not receive the safe-state record of sample {k_safe}'
    return min(first_safe) - min(last)


def check_watchdog_timing(listener: Listener, bag_dir: Path, t_kill: float,
                          watchdog_s: float = WATCHDOG_S,
                          bound_s: float = WATCHDOG_BOUND_S) -> float:
    """Assert the watchdog tripped within ``bound_s`` of ``watchdog_s``; return the reaction.

    The first safe sample comes from the bag (:func:`check_bag`), its timing from the listener
    (:func:`watchdog_reaction_s`).
    """
    k_safe = check_bag(bag_dir)
    reaction_s = watchdog_reaction_s(k_safe, listener.applied)
    cmd = [t for t, k in listener.cmd if k == k_safe - 1]
    t_safe = min(t for t, k, a in listener.applied if k == k_safe and a[I_SAFE] == 1.0)
    via_cmd = (f', {(t_safe - cmd[0]) * 1e3:.1f} ms after it received the last command'
               if cmd else '')
    print(f'kill -9 at sample ~{KILL_AT}: first safe sample {k_safe} in the bag, 0 V '
          f'{reaction_s * 1e3:.1f} ms after the last normal sample at the listener{via_cmd}, '
          f'{(t_safe - t_kill) * 1e3:.1f} ms after the kill (watchdog {watchdog_s * 1e3:g} ms, '
          f'bound +-{bound_s * 1e3:g} ms; load {os.getloadavg()[0]:.2f})')
    assert abs(reaction_s - watchdog_s) <= bound_s, (reaction_s, watchdog_s)
    return reaction_s


def check_bag(bag_dir: Path) -> int:
    """Assert the bag shows the last command, then the 0 V safe sample, and nothing after it;
    return the first safe sample."""
    from hoist_bags.bag_reader import read_run

    bag = read_run(bag_dir, 'pi')
    applied = bag.series[RIG_APPLIED.name]
    k_of = np.rint(applied.stamps_ns / (contract.SAMPLE_PERIOD_S * 1e9)).astype(int)
    rows = np.flatnonzero(applied.values[:, I_SAFE] == 1.0)
    assert rows.size >= 1, 'the bag shows no safe state'
    k_safe = int(k_of[rows[0]])
    assert k_safe > KILL_AT - 10, 'the rig went safe before the kill'
    np.testing.assert_array_equal(applied.values[rows[0], list(I_U)], [0.0, 0.0])
    assert np.all(applied.values[k_of < k_safe, I_SAFE] == 0.0)
    cmd = bag.series[VALVE_COMMAND.name]
    # The rig applied commands up to k_safe - 1. One publish is one send per reader, and the
    # kill can fall between the two: the dying controller's command of k_safe may be in the
    # bag without having reached the rig, or its command of k_safe - 1 may have reached the rig
    # and not the recorder (seen with two busy loops beside the suite: bag up to 1200, safe at
    # 1202).
    k_cmd = int(np.rint(cmd.stamps_ns.max() / (contract.SAMPLE_PERIOD_S * 1e9)))
    assert k_safe - 2 <= k_cmd <= k_safe, (k_cmd, k_safe)
    y = bag.series[RIG_MEASUREMENT.name]
    assert int(np.rint(y.stamps_ns.max() / (contract.SAMPLE_PERIOD_S * 1e9))) == k_safe
    return k_safe


def kill_one(tmp_path: Path, domain: int, params: dict, victim: str, rig_wait_s: float
             ) -> Tuple[Listener, dict, float, Optional[int], dict]:
    """Start the graph's processes as run_graph does, kill ``victim`` once this test has seen
    sample :data:`KILL_AT`; return (listener, processes, kill time, rig exit code, the exit
    codes of the others but the victim)."""
    from hoist_experiments.graph import NODES
    from hoist_experiments.graph_params import write_params_file
    from hoist_experiments.graph_processes import (find_executable, graph_environment,
                                                   start_node, stop_nodes)

    env = graph_environment(domain, base={k: v for k, v in os.environ.items()
                                          if k != 'ROS_DOMAIN_ID'})
    ns = contract.DEFAULT_NAMESPACE
    listener = Listener(domain)
    procs: dict = {}
    try:
        for name, package, exe in NODES:
            pfile = write_params_file(tmp_path / f'{name}.yaml', f'{ns}/{name}', params[name])
            procs[name] = start_node(name, find_executable(package, exe), ns, pfile,
                                     tmp_path / f'{name}.log', env)
        wait_sample(listener, KILL_AT, lambda: procs['rig'].popen.poll() is None,
                    why=lambda: (f"rig exit {procs['rig'].popen.poll()}: "
                                 f"{procs['rig'].tail(30)}"))
        procs[victim].popen.send_signal(signal.SIGKILL)
        t_kill = time.monotonic()
        rig_rc = procs['rig'].popen.wait(rig_wait_s)
        codes = stop_nodes([p for n, p in procs.items() if n not in ('rig', victim)])
    finally:
        time.sleep(0.2)
        listener.close()
        stop_nodes(procs.values())
    return listener, procs, t_kill, rig_rc, codes


def test_kill_9_of_the_controller_rig_goes_safe_and_nodes_stop_cleanly(tmp_path, monkeypatch,
                                                                       domain_id):
    """The graph's processes started here (as run_graph starts them), the controller killed."""
    from hoist_experiments.graph_params import node_parameters

    scenario, path = long_scenario()
    bag_dir = tmp_path / 'bag'
    params = node_parameters('pi', scenario, path, bag_dir, None, 'lockstep')
    params['rig']['command_timeout_s'] = WATCHDOG_S
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    # the rig exits on its own fault
    listener, procs, t_kill, rig_rc, codes = kill_one(tmp_path, domain_id, params,
                                                      'controller', 10.0)
    codes['controller'] = procs['controller'].popen.returncode
    logs = {n: p.tail(5) for n, p in procs.items()}
    assert rig_rc == 3, logs['rig']                       # EXIT_FAULT after the linger
    assert 'watchdog' in procs['rig'].tail(20)
    assert codes['controller'] == -signal.SIGKILL
    for name in ('recorder', 'tdo', 'cdo'):
        assert codes[name] == 0, (name, codes, logs[name])
    check_watchdog_timing(listener, bag_dir, t_kill)


def test_kill_9_of_the_controller_run_graph_reports_the_run_aborted(tmp_path, monkeypatch,
                                                                    domain_id):
    """What hoist-experiment --mode graph runs per controller reports the abort and why."""
    from hoist_experiments.graph import GraphOptions, run_one
    from hoist_experiments.graph_processes import GraphError, graph_environment

    monkeypatch.setenv('ROS_DOMAIN_ID', str(domain_id))
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    scenario, _ = long_scenario()
    out = tmp_path / 'run'
    controller_params = out / 'graph' / 'pi' / 'controller.yaml'
    listener = Listener(domain_id)
    result: dict = {}

    def run() -> None:
        try:
            result['value'] = run_one('pi', scenario, out, GraphOptions(
                timing='lockstep', progress=False, env=graph_environment(domain_id),
                rig_overrides={'command_timeout_s': WATCHDOG_S},
                layout='processes'))   # one node to kill
        except GraphError as exc:
            result['error'] = exc

    runner = threading.Thread(target=run, daemon=True)
    runner.start()
    try:
        wait_sample(listener, KILL_AT, runner.is_alive, why=lambda: result)
        pid = find_pid(str(controller_params))
        assert pid is not None, 'controller process not found'
        os.kill(pid, signal.SIGKILL)
        t_kill = time.monotonic()
        runner.join(120.0)
        assert not runner.is_alive(), 'run_one did not return after the kill'
    finally:
        time.sleep(0.2)
        listener.close()
    assert 'error' not in result, (
        f'run_one raised instead of reporting the run as aborted: {result.get("error")}')
    record, wall_s, facts = result['value']
    aborted = record.meta.get('aborted', '')
    print(f'run_one reported: aborted = {aborted!r}')
    assert 'watchdog' in aborted
    codes = facts['exit_codes']
    assert codes['controller'] == -signal.SIGKILL and codes['rig'] == 3, codes
    for name in ('recorder', 'tdo', 'cdo'):
        assert codes[name] == 0, codes
    check_watchdog_timing(listener, Path(facts['bag']), t_kill)


pytestmark = pytest.mark.timeout(300)


def _applied(*rows: Tuple[float, int, float]) -> List[Tuple[float, int, np.ndarray]]:
    out = []
    for t, k, safe in rows:
        a = np.zeros(len(RIG_APPLIED.channels))
        a[I_SAFE] = safe
        out.append((t, k, a))
    return out


def test_the_watchdog_timing_check_fails_a_rig_that_ignores_its_setting():
    """The check of the kill tests fails a rig whose watchdog keeps its 20 ms default, one that
    is 30 ms late, and a listener that saw no safe state; a 250 ms reaction passes."""
    def check(reaction_s: float) -> bool:
        rows = _applied((10.0, 1199, 0.0), (10.0 + reaction_s, 1200, 1.0))
        return abs(watchdog_reaction_s(1200, rows) - WATCHDOG_S) <= WATCHDOG_BOUND_S

    assert check(0.250) and check(0.272) and check(0.23)
    assert not check(0.020) and not check(0.280) and not check(0.2)
    with pytest.raises(AssertionError, match='safe-state record of sample 1200'):
        watchdog_reaction_s(1200, _applied((10.0, 1199, 0.0), (10.3, 1200, 0.0)))
    with pytest.raises(AssertionError, match='applied record of sample 1199'):
        watchdog_reaction_s(1200, _applied((10.3, 1200, 1.0)))


@pytest.mark.parametrize('victim', ['tdo', 'cdo', 'recorder'])
def test_kill_9_of_another_peer_never_stalls_the_rig(victim, tmp_path, monkeypatch, domain_id):
    """kill -9 of a reader of the rig's samples other than the controller: the run goes on.

    Over Fast DDS's shared-memory transport a reader killed at the wrong moment held its port's
    lock and every ``publish()`` to it blocked for 1 s (docs/real-rig.md), so the rig's
    watchdog fired on a living controller. With the graph's UDP transport the rig must finish
    the run: exit 0, no fault, its watchdog (250 ms, lock-step) never tripped; the controller
    carries on without the dead observer (zero estimates, a warning).
    """
    from hoist_experiments.graph_params import node_parameters

    scenario, path = long_scenario()
    domain = domain_id
    params = node_parameters('mdobc', scenario, path, tmp_path / 'bag', None, 'lockstep',
                             max_steps=KILL_AT + 2500)
    params['rig']['command_timeout_s'] = WATCHDOG_S
    params['controller']['estimate_timeout_s'] = 0.05     # < the watchdog: go on without it
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    # the rig exits at the profile's end
    _, procs, _, rig_rc, codes = kill_one(tmp_path, domain, params, victim, 120.0)
    rig_log = procs['rig'].tail(200)
    print(f'kill -9 of {victim} at sample ~{KILL_AT}: rig exit {rig_rc}; '
          f'{rig_log.strip().splitlines()[-1][:200]}')
    ctrl_log = procs['controller'].tail(40)
    # A second graph on this ROS_DOMAIN_ID (another checkout's run of these tests) shows as
    # commands far ahead of the rig's sample or a controller joining a run at sample > 0.
    foreign = ('rig at sample 0' in rig_log and 'future' in rig_log) or \
        'joining a run in progress' in ctrl_log
    assert 'fault' not in rig_log and rig_rc == 0, (
        ('cross-talk suspected (another graph on this domain): ' if foreign else '')
        + f'{rig_log[-3000:]}\n--- controller (load {os.getloadavg()[0]:.2f}):\n{ctrl_log}')
    assert 'profile complete' in rig_log
    assert procs[victim].popen.returncode == -signal.SIGKILL
    for name, rc in codes.items():
        assert rc == 0, (name, codes, procs[name].tail(10))
    if victim != 'recorder':
        assert victim in procs['controller'].tail(200)      # the silent observer is named
