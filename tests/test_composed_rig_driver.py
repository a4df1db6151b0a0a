"""The real-rig path composed: rig_driver, tdo, cdo and controller in one ``hoist_container``
process, in real time, against ``fake_rig_target`` (its own process and watchdog).

What happens when the composed process dies is part of the contract: after kill -9 of the
container mid-profile no command reaches the target again, and the target's own watchdog puts
the valves at 0 V within its timeout (asserted from the target's own log: the moment and the
age of the last command it reports, on the machine's monotonic clock).
"""

import os
import signal
import time
from pathlib import Path

#: The target's watchdog, s (the fake target's default).
TARGET_TIMEOUT_S = 0.1
#: What a loaded machine may add to it: the target's own tick loop is a Python process too.
SLACK_S = 0.4


def _wait_for_text(path: Path, text: str, alive, timeout_s: float) -> bool:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if path.exists() and text in path.read_text(errors='replace'):
            return True
        if not alive():
            return False
        time.sleep(0.05)
    return False


def test_kill_9_of_the_composed_process_puts_the_target_at_0_v_within_its_watchdog(tmp_path,
                                                                                   domain_id):
    from hoist_experiments.graph import (find_executable, graph_environment, node_parameters,
                                         start_container, start_fake_target, stop_nodes,
                                         write_params_file)
    from hoist_msgs_py import contract
    from hoist_msgs_py.scenario import load_scenario

    env = graph_environment(domain_id, base={k: v for k, v in os.environ.items()
                                             if k != 'ROS_DOMAIN_ID'})
    scenario = load_scenario()                       # 30 s: the kill comes long before its end
    ns = contract.DEFAULT_NAMESPACE
    target, port = start_fake_target(tmp_path, env, scenario, 'realtime', TARGET_TIMEOUT_S)
    container = None
    try:
        params = node_parameters('pi', scenario, tmp_path / 'unused.yaml', tmp_path / 'bag',
                                 None, 'realtime')
        rig = params['rig']
        for key in ('scenario', 'seed', 'overrides'):
            rig.pop(key)
        # The host's own watchdog is lenient here: this test is about the target's, once the
        # host is gone; a loaded machine must not end the run before the kill.
        rig.update({'target_port': port, 'open_timeout_s': 20.0, 'command_timeout_s': 2.0,
                    'exit_on_fault': False, 'start.measurement_subscribers': 3,
                    'start.settle_s': 0.2})
        nodes = []
        for name, exe in (('tdo', 'tdo'), ('cdo', 'cdo'), ('controller', 'controller'),
                          ('rig', 'rig_driver')):
            nodes.append((exe, ns, write_params_file(tmp_path / f'{name}.yaml', f'{ns}/{name}',
                                                     params[name])))
        container = start_container('container', find_executable('hoist_msgs_py',
                                                                 'hoist_container'),
                                    nodes, tmp_path / 'container.log', env)
        alive = lambda: container.popen.poll() is None             # noqa: E731
        assert _wait_for_text(container.log_path, 'running realtime', alive, 90.0), \
            container.tail(30)
        time.sleep(1.0)                                          # mid-profile, commands flowing
        assert alive(), container.tail(30)
        container.popen.send_signal(signal.SIGKILL)
        t_kill = time.monotonic()
        assert container.popen.wait(10) == -signal.SIGKILL
        time.sleep(TARGET_TIMEOUT_S + SLACK_S + 1.0)
        assert target.popen.poll() is None, target.tail(30)   # the target lives on
    finally:
        if container is not None:
            stop_nodes([container])
        stop_nodes([target])
    lines = target.log_path.read_text(errors='replace').splitlines()
    transitions = [ln for ln in lines if 'watchdog:' in ln]
    assert transitions and 'valves at 0 V' in transitions[-1], '\n'.join(lines[-20:])
    last = transitions[-1]
    t_safe = float(last.split(' t=')[1].split(' s')[0])
    age_ms = float(last.split('no command for ')[1].split(' ms')[0])
    stopped = next(ln for ln in lines if 'stopped:' in ln)
    counts = dict(kv.split('=') for kv in stopped.split('stopped: ')[1].split(', '))
    print(f'target: 0 V {t_safe - t_kill:+.3f} s after the kill, last command {age_ms:.1f} ms '
          f'before; {stopped}')
    assert int(counts['commands']) >= 100, stopped          # the host did drive the target
    assert int(counts['target_safe_ticks']) > 0, stopped
    # At 0 V no later than the target's watchdog after the kill (the last command came at or
    # before the kill), with a loaded machine's slack; and 0 V for good: no command after it.
    assert t_safe - t_kill <= TARGET_TIMEOUT_S + SLACK_S, (t_safe - t_kill, last)
    assert age_ms <= (TARGET_TIMEOUT_S + SLACK_S) * 1e3, last
