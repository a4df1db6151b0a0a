"""The real-rig path composed: rig_driver, tdo, cdo and controller in one ``hoist_container``
process, in real time, against ``fake_rig_target`` (its own process and watchdog).

What happens when the composed process dies is part of the contract: after kill -9 of the
container mid-profile no command reaches the target again, and the target's own watchdog puts
the valves at 0 V within its timeout + 25 ms. Timed from outside: the driver talks to the
target through a UDP tap in the test (tests/udp_tap.py), which stamps every datagram on
arrival (the kernel's receive stamp): the last COMMAND the host sent to the first MEASUREMENT
the target flagged TARGET_SAFE. The target's scheduling is raised to SCHED_RR where permitted,
as a real target's loop runs, and the host probe (hoist_msgs_py.host_probe) runs beside: a
stretch the hypervisor took meanwhile is added to the bound, and printed.
"""

import os
import signal
import time
from pathlib import Path

from rig_conformance.sessions import realtime_scheduling
from udp_tap import FLAG_TARGET_SAFE, UdpTap

from hoist_msgs_py.host_probe import HostProbe, overlap_s, stolen_gaps

#: The target's watchdog, s (the fake target's default).
TARGET_TIMEOUT_S = 0.1
#: The bound past the watchdog, s: the target's next 1 ms tick, and the two loopback hops.
SLACK_S = 0.025
#: SCHED_RR priority of the target (below the host probe's SCHED_FIFO 50).
TARGET_PRIORITY = 20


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
    from hoist_experiments.graph import start_fake_target
    from hoist_experiments.graph_params import node_parameters, write_params_file
    from hoist_experiments.graph_processes import (find_executable, graph_environment,
                                                   start_container, stop_nodes)
    from hoist_msgs_py import contract
    from hoist_msgs_py.scenario import load_scenario

    env = graph_environment(domain_id, base={k: v for k, v in os.environ.items()
                                             if k != 'ROS_DOMAIN_ID'})
    scenario = load_scenario()                       # 30 s: the kill comes long before its end
    ns = contract.DEFAULT_NAMESPACE
    target, target_port = start_fake_target(tmp_path, env, scenario, 'realtime',
                                            TARGET_TIMEOUT_S)
    tap = UdpTap(target_port)
    port = tap.port
    host = HostProbe(tmp_path)
    container = None
    try:
        assert host.wait_ready(), host.policies()
        sched = realtime_scheduling([target.popen.pid], priority=TARGET_PRIORITY)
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
        t_dead = time.monotonic()
        time.sleep(TARGET_TIMEOUT_S + SLACK_S + 1.0)
        assert target.popen.poll() is None, target.tail(30)   # the target lives on
    finally:
        if container is not None:
            stop_nodes([container])
        stop_nodes([target])
        tap.close()
        host.stop()
    commands = tap.commands()
    assert len(commands) >= 100, len(commands)               # the host did drive the target
    last = commands[-1]
    assert last.t <= t_dead, (last, t_dead)                  # none once it is dead
    # the target ran on the last command (a host that stalled at load may have let it go to
    # 0 V before: a fresh command takes it out again), then went to 0 V for good
    taken = next((d for d in tap.measurements()
                  if d.t > last.t and not d.flags & FLAG_TARGET_SAFE), None)
    assert taken is not None, 'no measurement without TARGET_SAFE after the last command'
    safe = tap.first_target_safe_after(taken.t)
    assert safe is not None, 'the target never flagged TARGET_SAFE after the last command'
    after = [d for d in tap.measurements() if d.t > safe.t]
    assert len(after) >= 100 and all(d.flags & FLAG_TARGET_SAFE for d in after)   # 0 V for good
    reaction_s = safe.t - last.t
    host_s = overlap_s(stolen_gaps(host.records()), last.t, safe.t)
    print(f'target ({sched}): 0 V (TARGET_SAFE, sample {safe.sample}) {reaction_s * 1e3:.1f} ms '
          f'after the last command (sample {last.sample}), as the tap received them, '
          f'{(last.t - t_kill) * 1e3:+.1f} ms from the kill; the hypervisor took '
          f'{host_s * 1e3:.1f} ms of it (host probe {"; ".join(host.policies())})')
    assert reaction_s >= TARGET_TIMEOUT_S - 0.002, reaction_s        # not before the watchdog
    assert reaction_s <= TARGET_TIMEOUT_S + SLACK_S + host_s, reaction_s
