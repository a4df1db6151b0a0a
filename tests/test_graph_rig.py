"""System tests of the rig node (``rig_sim`` as a real process, a probe node as controller)."""

import math
import os
from pathlib import Path

import numpy as np
import pytest
import yaml
from rig_conformance.sessions import realtime_scheduling
from rig_conformance.test_rig_conformance import first_receipts, rt_watchdog_window_s

from hoist_msgs_py import contract
from hoist_msgs_py.contract import RIG_APPLIED, RIG_MEASUREMENT

A_V1 = RIG_APPLIED.index('valve_voltage_1')
A_V2 = RIG_APPLIED.index('valve_voltage_2')
A_AGE = RIG_APPLIED.index('command_age_samples')
A_LAT = RIG_APPLIED.index('command_latency_s')
A_SAFE = RIG_APPLIED.index('safe_state')
#: The watchdog of the realtime test, s: far from the 20 ms default (a rig ignoring the
#: parameter fails the bound).
RT_WATCHDOG_S = 0.2


TINY = {}


@pytest.fixture(autouse=True)
def _tiny(tiny_overrides):
    TINY.clear()
    TINY.update(tiny_overrides)


def params_file(tmp_path: Path, **params) -> str:
    base = {'overrides': yaml.safe_dump(TINY, default_flow_style=True).strip(),
            'start.command_publishers': 1, 'start.settle_s': 0.3, 'start.timeout_s': 30.0,
            'diagnostics_period_s': 0.1,
            'command_timeout_s': 10.0}      # lock-step on a loaded machine; watchdog tests: less
    base.update(params)
    path = tmp_path / 'rig.yaml'
    path.write_text(yaml.safe_dump({'/hoist/rig': {'ros__parameters': base}}))
    return str(path)


def start_rig(procs, tmp_path, **params):
    return procs.start('rig_sim', '-r', '__ns:=/hoist', '--params-file',
                       params_file(tmp_path, **params))


def wait_exit(probe, p, timeout=30):
    """Spin the probe (it is the rig's controller) until the rig process exits."""
    probe.spin_until(lambda: p.poll() is not None, timeout)
    return p.poll()


def test_topics_types_qos_and_clock_match_the_contract(procs, probe, tmp_path):
    probe.policy = lambda k, y: [25.0, -3.0]                  # 25 V is clamped to 10 V
    rig = start_rig(procs, tmp_path, max_steps=40)
    assert probe.spin_until(lambda: len(probe.applied) >= 40, 60), procs.output(rig)
    node = probe.node
    resolved = {t: n for n, t in contract.topics_by_name('/hoist').items()}
    for topic in (contract.RIG_MEASUREMENT, contract.RIG_APPLIED, contract.CLOCK,
                  contract.DIAGNOSTICS):
        infos = [i for i in node.get_publishers_info_by_topic(resolved[topic])
                 if i.node_name == 'rig']
        assert infos, f'rig does not publish {resolved[topic]}'
        assert infos[0].topic_type == topic.msg_type
        rel = infos[0].qos_profile.reliability.name.lower()
        assert rel == topic.qos.reliability, (topic.name, rel)
    subs = [i for i in node.get_subscriptions_info_by_topic(resolved[contract.VALVE_COMMAND])
            if i.node_name == 'rig']
    assert subs and subs[0].topic_type == contract.VALVE_COMMAND.msg_type
    services = dict(node.get_service_names_and_types_by_node('rig', '/hoist'))
    assert services['/hoist/' + contract.RESET_FAULT_SERVICE] == ['std_srvs/srv/Trigger']
    assert services['/hoist/' + contract.ESTOP_SERVICE] == ['std_srvs/srv/Trigger']
    # Samples 0..39 in order, stamped k * dt, sample_index = k, /clock = k * dt.
    ks = [k for k, _ in probe.y]
    assert ks == list(range(40))
    assert all(y[RIG_MEASUREMENT.index('sample_index')] == k for k, y in probe.y)
    assert set(probe.clock) <= {contract.stamp_to_ns(k) for k in range(40)}
    assert len(probe.clock) >= 30
    # Every sample applied once, clamped, lock-step age 0.
    assert [k for k, _ in probe.applied] == list(range(40))
    a = np.array([v for _, v in probe.applied])
    assert np.all(a[:, A_V1] == 10.0) and np.all(a[:, A_V2] == -3.0)
    assert np.all(a[:, A_AGE] == 0) and np.all(a[:, A_SAFE] == 0)
    assert np.all(np.isnan(a[:, A_LAT]))            # lock-step: no wall-clock value recorded
    assert probe.spin_until(lambda: probe.rig_statistics().get('profile_complete') == 1, 10)
    assert probe.rig_statistics()['clamped'] == 40 and probe.rig_statistics()['safe_state'] == 0
    # /diagnostics shows the same for people
    assert probe.spin_until(lambda: probe.rig_values().get('message') == 'profile complete', 10)
    assert probe.rig_values()['clamped'] == '40'
    assert probe.errors[-1:] == ['']               # latched: never in error
    assert rig.poll() is None                      # exit_at_end false: the rig idles


def test_params_file_is_honoured(procs, probe, tmp_path):
    probe.policy = lambda k, y: [7.0, 7.0]
    rig = start_rig(procs, tmp_path, max_steps=25, exit_at_end=True,
                    **{'limits.voltage_max_v': 4.0})
    assert wait_exit(probe, rig) == 0, procs.output(rig)
    probe.spin_until(lambda: len(probe.applied) >= 25, 2)
    assert [k for k, _ in probe.y] == list(range(25))
    assert all(v[A_V1] == 4.0 and v[A_V2] == 4.0 for _, v in probe.applied)
    assert 'profile complete: 25 samples' in procs.output(rig)


@pytest.mark.parametrize('name,value,words', [
    ('timing', 'fast', ['timing', 'lockstep, realtime']),
    ('command_timeout_s', -0.5, ['command_timeout_s', '> 0']),
    ('command_timeout_s', 5, ['command_timeout_s', 'DOUBLE']),
    ('limits.stroke_max_m', 0.0, ['limits.stroke_max_m']),
    ('seed', -7, ['seed']),
    ('overrides', '{sim.dt_s: -1.0}', ['sim.dt_s']),
])
def test_bad_parameter_is_refused(procs, tmp_path, name, value, words):
    rig = start_rig(procs, tmp_path, **{name: value})
    assert rig.wait(30) == 2
    out = procs.output(rig)
    for w in words:
        assert w in out, out


def test_nan_rejected_then_watchdog_latches_until_reset(procs, probe, tmp_path):
    state = {'stall': True}

    def policy(k, y):
        if k == 5 and state['stall']:
            return [math.nan, 1.0]                  # rejected; then nothing: the watchdog
        return [1.0, 1.0]
    probe.policy = policy
    rig = start_rig(procs, tmp_path, max_steps=12, exit_at_end=True, command_timeout_s=0.2)
    assert probe.spin_until(lambda: any(v[A_SAFE] == 1 for _, v in probe.applied), 60), \
        procs.output(rig)
    k_fault, v_fault = next((k, v) for k, v in probe.applied if v[A_SAFE] == 1)
    assert k_fault == 5 and v_fault[A_V1] == 0.0 and v_fault[A_V2] == 0.0
    assert all(np.all(np.isfinite(v[[A_V1, A_V2]])) for _, v in probe.applied)
    probe.spin_until(lambda: 'watchdog' in probe.rig_values().get('message', ''), 5)
    vals = probe.rig_values()
    assert vals['rejected_nonfinite'] == '1' and vals['fault_kind'] == 'watchdog'
    assert probe.spin_until(lambda: 'watchdog' in (probe.errors or [''])[-1], 5), probe.errors
    assert probe.errors[-1] == vals['message']      # rig/error: the ERROR status's message
    st = probe.rig_statistics()
    assert st['rejected_nonfinite'] == 1 and st['safe_state'] == 1 and st['faults'] == 1
    # Latched: nothing moves until the reset.
    probe.spin_until(lambda: False, 0.5)
    assert max(k for k, _ in probe.y) == 5 and rig.poll() is None
    state['stall'] = False
    res = probe.call('/hoist/' + contract.RESET_FAULT_SERVICE)
    assert res.success, res.message
    assert wait_exit(probe, rig) == 0, procs.output(rig)
    probe.spin_until(lambda: probe.applied[-1][0] == 11, 2)
    applied = dict(probe.applied[-7:])
    assert sorted(applied) == list(range(5, 12))
    assert all(v[A_V1] == 1.0 and v[A_SAFE] == 0 for v in applied.values())


def test_estop_latches_and_exit_on_fault(procs, probe, tmp_path):
    probe.policy = lambda k, y: None if k >= 8 else [2.0, 2.0]
    rig = start_rig(procs, tmp_path, max_steps=50, command_timeout_s=5.0, exit_on_fault=True)
    assert probe.spin_until(lambda: len(probe.y) >= 9, 60), procs.output(rig)
    res = probe.call('/hoist/' + contract.ESTOP_SERVICE)
    assert res.success
    assert wait_exit(probe, rig) == 3, procs.output(rig)
    probe.spin_until(lambda: probe.applied and probe.applied[-1][1][A_SAFE] == 1, 2)
    k, v = probe.applied[-1]
    assert k == 8 and v[A_SAFE] == 1 and v[A_V1] == 0.0
    assert 'e-stop' in procs.output(rig)


def test_realtime_ages_latency_and_watchdog(procs, probe, tmp_path):
    # Semantics only (speed is bench/realtime.py's business): ages, latencies, watchdog.
    probe.policy = lambda k, y: [3.0, 3.0] if k < 300 else None
    rig = start_rig(procs, tmp_path, timing='realtime', max_steps=750, exit_at_end=True,
                    command_timeout_s=RT_WATCHDOG_S)
    # Once the rig is up, it and this process (the probe) run under SCHED_RR where permitted,
    # as in the conformance suite's realtime sessions: at load 11 the probe, at the default
    # policy, received the samples around the last command 53 ms late.
    assert probe.spin_until(lambda: len(probe.y) >= 1, 60), procs.output(rig)
    scheduling = realtime_scheduling([rig.pid, os.getpid()])
    try:
        assert wait_exit(probe, rig, 60) == 0, procs.output(rig)
    finally:
        realtime_scheduling([os.getpid()], on=False)
    probe.spin_until(lambda: len(probe.applied) >= 750, 2)
    a = np.array([v for _, v in probe.applied])
    ks = np.array([k for k, _ in probe.applied])
    # In order; in real time a record was once lost in transport under load (reliable,
    # keep-last, 1 kHz), so a few gaps are tolerated here.
    assert np.all(np.diff(ks) > 0) and len(ks) >= 700 and ks[-1] == 749
    ages, lat = a[:, A_AGE], a[:, A_LAT]
    first = int(np.argmax(ages >= 0))              # -1 until the first command has come
    assert ks[first] < 300 and np.all(ages[:first] == -1) and np.all(ages[first:] >= 0)
    # Age 0 <=> command k was in before its tick <=> its latency is in the record of k.
    assert np.array_equal(ages == 0, np.isfinite(lat))
    assert np.all(lat[np.isfinite(lat)] > 0)
    # The controller fell silent after sample 299: 0 V and the safe state after the watchdog.
    safe = np.flatnonzero(a[:, A_SAFE] == 1)
    assert safe.size and ks[safe[0]] > 300, ks[safe[:3]]
    # How long after the last command the rig went safe, from the outside: the applied
    # records name the samples, the probe's receive times of the measurements time them. The
    # setting is 10 times the 20 ms default, and the bound excludes the default (a rig left at
    # 20 ms: 20.5-20.9 ms, failed).
    lo_s, up_s = rt_watchdog_window_s(first_receipts(probe.y_t), list(zip(ks, a)), 299,
                                      int(ks[safe[0]]))
    load = os.getloadavg()[0]
    print(f'realtime watchdog {RT_WATCHDOG_S * 1e3:g} ms: the rig went safe {lo_s * 1e3:.1f}-'
          f'{up_s * 1e3:.1f} ms after it received the last command (probe receive times; '
          f'{scheduling}; load {load:.2f})')
    assert RT_WATCHDOG_S - 0.01 <= lo_s and up_s <= RT_WATCHDOG_S + 0.025, (lo_s, up_s, load)
    assert np.all(a[safe[0]:, A_V1] == 0.0) and np.all(a[safe[0]:, A_SAFE] == 1)
    assert np.all(a[first:safe[0], A_V1] == 3.0)
    vals = probe.rig_values()
    assert vals['fault_kind'] == 'watchdog'
    for key in ('latency_p50_ms', 'latency_p99_ms', 'share_age_ge_1', 'share_age_ge_2',
                'overruns'):
        assert key in vals, key


@pytest.mark.parametrize('timing,stall_at', [('lockstep', 30), ('lockstep', None),
                                             ('realtime', None)])
def test_sigint_exits_0_without_a_traceback(procs, probe, tmp_path, timing, stall_at):
    """SIGINT while the rig waits for a command, while it steps, and in real time: exit 0."""
    import signal

    probe.policy = lambda k, y: None if stall_at is not None and k >= stall_at else [1.0, 1.0]
    extra = {'overrides': ''} if timing == 'realtime' else {}   # the paper profile: 30 s
    rig = start_rig(procs, tmp_path, timing=timing, command_timeout_s=10.0, **extra)
    n = stall_at + 1 if stall_at is not None else 200
    assert probe.spin_until(lambda: len(probe.y) >= n, 60), procs.output(rig)
    probe.spin_until(lambda: False, 0.2)
    assert rig.poll() is None, procs.output(rig)
    rig.send_signal(signal.SIGINT)
    assert wait_exit(probe, rig, 20) == 0, procs.output(rig)
    out = procs.output(rig)
    assert 'Traceback' not in out and 'Error' not in out, out
