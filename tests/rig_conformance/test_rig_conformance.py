"""The rig conformance suite: every check runs on rig_sim and on rig_driver + fake_rig_target.

See sessions.py for the two scripted sessions (lock-step, and realtime with the recorder). A
rig driver for new hardware passes this suite against its target before it is used on oil.
"""

import math
import re
import subprocess
import time

import numpy as np
import pytest

from hoist_msgs_py import contract
from hoist_msgs_py.contract import (CLOCK, DIAGNOSTICS, RIG_APPLIED, RIG_MEASUREMENT,
                                    VALVE_COMMAND)
from hoist_msgs_py.host_probe import merge_gaps

from .commander import (BAD_KINDS, NS, Commander, HostStall, Seen, UnexpectedSafeState,
                        host_covered, loop_standstill_s, normal_v, rig_statuses, status_values)
from .sessions import (BAD_FROM, BAD_TO, BIN, CLAMP_FROM, CLAMP_TO, CLAMP_V, DOMAIN, END_AT,
                       EXTERNAL_TARGET, LOCKSTEP_WATCHDOG_S, NAN_FROM, NAN_TO, RT_BAD_AT,
                       RT_DRIVE_V, RT_SILENT_AT, RT_TENSION_DIFF_LIMIT_N, RT_WARMUP_SAMPLES,
                       RT_WATCHDOG_S, WATCHDOG_AT, read_bag, rig_params, ros_env, write_params)

I_U = (RIG_APPLIED.index('valve_voltage_1'), RIG_APPLIED.index('valve_voltage_2'))
I_AGE = RIG_APPLIED.index('command_age_samples')
I_SAFE = RIG_APPLIED.index('safe_state')
I_K = RIG_MEASUREMENT.index('sample_index')
I_T = (RIG_MEASUREMENT.index('tension_1'), RIG_MEASUREMENT.index('tension_2'))
DT = contract.SAMPLE_PERIOD_S
#: The issue's bound: valves at 0 V within 25 ms of the last command (of the watchdog's time).
WATCHDOG_BOUND_S = 0.025
#: How far the rig may be ahead of its 1 kHz schedule as the commander sees it, s (receive
#: jitter of the best-received sample of a window; a rig never steps before a tick is due).
SCHEDULE_LEAD_S = 0.005
#: Relative bound on the period the commander measures in real time (1 ms).
PERIOD_TOLERANCE = 0.05
#: Receive jitter allowed on the outside watchdog figures, s (two samples of one subscription).
RECEIVE_JITTER_S = 0.001
#: Realtime: the two DDS hops in the commander's own watchdog figure (last command sent ->
#: first 0 V received) on a loaded machine, s: seen 29.0 ms end to end at load 9.5 where the
#: bag put the rig's own reaction at 17.3-21.7 ms; a rig whose watchdog is 40 ms still fails.
RT_HOPS_S = 0.010
#: Jitter allowed on the lower one of the realtime window (:func:`rt_watchdog_window_s`), s:
#: the tick after the command's arrival can be late by the driver's round trip to its target,
#: and the commander receives a sample a few ms late now and then (seen: 18.0-22.1 ms at load
#: 11, 15.7-21.3 ms at load 3); a rig cutting off at 13 ms or earlier still fails. The bound
#: that matters for safety is the upper one (not later than 25 ms).
EARLY_JITTER_S = 0.005


def ns(topic):
    return topic.name if topic.name.startswith('/') else f'{NS}/{topic.name}'


def applied_by_k(run):
    """Return {k: values} of the last RIG_APPLIED per sample.

    After a fault at sample k the rig publishes a 0 V record of k, and after the reset it
    takes the command of k again: the last record is the one applied over the sample.
    """
    return {k: a for _, k, a in run.seen.applied}


# ------------------------------------------------------------------ 1. topics and types
def test_topics_types_and_services_of_the_contract(lockstep_run):
    g = lockstep_run.events['graph']
    for topic in (RIG_MEASUREMENT, RIG_APPLIED, CLOCK, DIAGNOSTICS):
        entry = g.get(ns(topic))
        assert entry is not None, f'{ns(topic)} missing from the graph'
        assert entry['types'] == [topic.msg_type], ns(topic)
        assert entry['rig_pub'] == 1, f'rig does not publish {ns(topic)}'
    cmd = g[ns(VALVE_COMMAND)]
    assert cmd['types'] == [VALVE_COMMAND.msg_type] and cmd['rig_sub'] == 1
    assert 'RELIABLE' in g[ns(RIG_MEASUREMENT)]['qos'][0]
    services = g['__services__']
    for name in (contract.RESET_FAULT_SERVICE, contract.ESTOP_SERVICE, contract.START_SERVICE):
        assert services.get(f'{NS}/{name}') == ['std_srvs/srv/Trigger'], services


# ------------------------------------------------------------- 2. records match the contract
def test_records_carry_contract_channels_and_sample_index(lockstep_run):
    seen = lockstep_run.seen
    assert seen.malformed == []
    assert len(seen.y) > END_AT
    for _, k, y in seen.y:
        assert np.all(np.isfinite(y)), k
        assert y[I_K] == k
    for _, k, a in seen.applied:
        assert np.all(np.isfinite(a[list(I_U)])), k


# ----------------------------------------------------------------- 3. lock-step rate/stamps
def test_lockstep_one_sample_per_command_and_clock_matches(lockstep_run):
    ks = [k for _, k, _ in lockstep_run.seen.y]
    distinct = sorted(set(ks))
    assert distinct == list(range(distinct[-1] + 1))     # no sample skipped
    repeats = len(ks) - len(distinct)
    assert repeats == 2                      # y[k] is published again after each reset
    # /clock is best effort (contract.CLOCK_QOS): every value is a published sample's time
    clock_k = {contract.ns_to_sample(t) for t in lockstep_run.seen.clock_ns}
    # The two are separate readers: at the end of the session the /clock of the last sample
    # can be taken before its y[k], which the closing commander then never takes (seen once
    # with two busy loops beside the suite: clock 611, y up to 610).
    assert clock_k - set(distinct) <= {distinct[-1] + 1}
    assert len(clock_k) >= 0.5 * len(distinct)
    applied = applied_by_k(lockstep_run)
    for k in range(1, WATCHDOG_AT - 1):
        if not (CLAMP_FROM <= k < CLAMP_TO):
            np.testing.assert_array_equal(applied[k][list(I_U)], normal_v(k), err_msg=str(k))
            assert applied[k][I_AGE] == 0
            assert applied[k][I_SAFE] == 0


# ----------------------------------------------------------------- 4. realtime 1 kHz rate
def first_receipts(samples, k_from=-math.inf, k_to=math.inf):
    """Return [(k, wall)] of the first receipt of each sample k_from <= k < k_to, by k."""
    first = {}
    for t, k, *_ in samples:
        if k_from <= k < k_to and k not in first:
            first[k] = t
    return sorted(first.items())


def schedule_from_receipts(receipts, dt=DT, n_edge=100):
    """Return (period, lead) of a real-time rig from the wall times its samples arrived.

    The rig steps sample k on the tick due at T0 + k dt, never before and later when starved
    of CPU (it then catches up), so each arrival is t_k = T0 + k dt + lag_k + hop_k with
    lag_k >= 0. The best-received sample (least lag and hop) of the first and of the last
    ``n_edge`` samples lie on the schedule: the slope between them is the period. ``lead`` is
    how far any sample came before the first edge's schedule (a rig faster than dt leads by
    dt - period per sample). Both are measured from the outside: sample stamps and the
    receiver's clock only.
    """
    ks = np.array([k for k, _ in receipts], dtype=float)
    off = np.array([t for _, t in receipts]) - ks * dt
    a = int(np.argmin(off[:n_edge]))
    b = len(off) - n_edge + int(np.argmin(off[-n_edge:]))
    period = dt + (off[b] - off[a]) / (ks[b] - ks[a])
    return period, float(off[a] - off.min())


def host_stall_samples(gaps, dt=DT):
    """Return how many samples the host probe's ``gaps`` can leave unread: per stretch of the
    union, its length in samples (rounded up) and one."""
    return sum(math.ceil(round((b - a) / dt, 6)) + 1 for a, b in merge_gaps(gaps))


def test_realtime_runs_at_1khz_without_gaps_in_the_bag(realtime_run):
    bag = read_bag(realtime_run.bag)
    y = bag[ns(RIG_MEASUREMENT)]
    ks = [contract.ns_to_sample(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec)
          for _, m in y]
    distinct = sorted(set(ks))
    missing = sorted(set(range(ks[0], ks[-1] + 1)) - set(ks))
    if realtime_run.rig == 'rig_driver':
        # The target keeps its own clock: after a late host tick it has moved on, the driver
        # takes its newest sample and counts the ones it never got (a 59-sample gap once with
        # two busy loops beside the suite). Every other tick is recorded.
        # The driver's own count excuses no more than the host probe saw the host stand still
        # (a stall of g s leaves at most g / dt + 1 samples unread).
        skipped = int(max([b.get('skipped_samples', 0) for _, b in realtime_run.seen.backend]
                          or [0]))
        host = host_stall_samples(realtime_run.host_gaps)
        print(f'[rig_driver] realtime: {len(missing)} samples missing from the bag, '
              f"{skipped} skipped by the driver's count, {host} by the host probe's "
              f'({len(realtime_run.host_gaps)} gaps > 1 ms)')
        assert len(missing) <= min(skipped, host), (missing[:10], len(missing), skipped, host)
    else:
        assert missing == [], missing[:10]                         # every tick recorded
    assert all(b >= a for a, b in zip(ks, ks[1:]))                 # in order
    dups = sorted(k for k in distinct if ks.count(k) > 1)
    assert dups == []                      # no reset before the realtime watchdog trip
    assert len(ks) > RT_SILENT_AT
    clock = bag[ns(CLOCK)]
    assert len(clock) >= 0.9 * len(ks)
    # the period, from the wall times the commander received the samples of the normal phase
    receipts = first_receipts(realtime_run.seen.y, RT_WARMUP_SAMPLES + 1, RT_SILENT_AT)
    period_s, lead_s = schedule_from_receipts(receipts)
    (k0, t0), (k1, t1) = receipts[0], receipts[-1]
    print(f'[{realtime_run.rig}] realtime: period {period_s * 1e3:.4f} ms from the arrivals of '
          f'samples {k0}-{k1} ({(k1 - k0) / (t1 - t0):.0f} samples/s on average), at most '
          f'{lead_s * 1e3:.2f} ms ahead of the schedule; load {realtime_run.events["load"]}; '
          f'{realtime_run.events["scheduling"]}')
    assert abs(period_s / DT - 1.0) <= PERIOD_TOLERANCE, (period_s, realtime_run.events['load'])
    assert lead_s <= SCHEDULE_LEAD_S, lead_s


# ---------------------------------------------------------------------------- 5. clamping
def test_commands_beyond_10v_are_clamped(lockstep_run):
    applied = applied_by_k(lockstep_run)
    for k in range(CLAMP_FROM, CLAMP_TO):
        np.testing.assert_array_equal(applied[k][list(I_U)], np.clip(CLAMP_V, -10, 10))
    assert lockstep_run.events['final_statistics']['clamped'] == CLAMP_TO - CLAMP_FROM
    v = status_values(lockstep_run.events['final_status'])   # shown to people the same
    assert v['clamped'] == str(CLAMP_TO - CLAMP_FROM)


# ----------------------------------------------------------------------- 6. NaN rejection
def test_nonfinite_commands_are_rejected_counted_never_applied(lockstep_run):
    applied = applied_by_k(lockstep_run)
    for k in range(NAN_FROM, NAN_TO):
        np.testing.assert_array_equal(applied[k][list(I_U)], normal_v(k))
    st = lockstep_run.events['final_statistics']
    # the scripted NaN and inf commands, and those of the bad-input bursts
    assert st['rejected_nonfinite'] == \
        2 * (NAN_TO - NAN_FROM) + _bad_counts(lockstep_run)['rejected_nonfinite']
    assert all(np.all(np.isfinite(a[list(I_U)])) for _, _, a in lockstep_run.seen.applied)


# --------------------------------------------------------------------------- 7. watchdog
def lockstep_reaction_s(applied, k_cmd, k_safe):
    """Return the wall time from the rig taking the command stamped ``k_cmd`` to its 0 V record
    of ``k_safe``, from the receive times of RIG_APPLIED at one subscription.

    In lock-step the rig publishes RIG_APPLIED of sample k the moment it takes the command
    stamped k, and the 0 V record the moment its watchdog trips: the time between the two
    arrivals is the rig's reaction (the transport hop is in both and cancels).
    """
    t_taken = min(t for t, k, a in applied if k == k_cmd and a[I_SAFE] == 0.0)
    t_safe = min(t for t, k, a in applied if k == k_safe and a[I_SAFE] == 1.0)
    return t_safe - t_taken


def longest_host_stretch_s(gaps, t0, t1):
    """Return the longest of the stretches ``gaps`` the host took, clipped to [t0, t1], s."""
    return max([min(b, t1) - max(a, t0) for a, b in merge_gaps(gaps) if b > t0 and a < t1]
               or [0.0])


def test_watchdog_zero_volts_within_25ms_lockstep_wall_time(lockstep_run):
    """Lock-step: sample time stands still while the rig waits, so this is on wall time, seen
    by the commander (:func:`lockstep_reaction_s`); the session's watchdog is
    LOCKSTEP_WATCHDOG_S, far from the 20 ms default."""
    ev = lockstep_run.events
    t_safe, k_safe, a = ev['watchdog_safe']
    t_cmd, k_cmd, _ = ev['watchdog_last_sent']
    assert (k_cmd, k_safe) == (WATCHDOG_AT - 1, WATCHDOG_AT)
    np.testing.assert_array_equal(a[list(I_U)], [0.0, 0.0])
    reaction_s = lockstep_reaction_s(lockstep_run.seen.applied, k_cmd, k_safe)
    # the rig's own figure, in the fault it published on /diagnostics (printed only)
    reason = [st.message for _, st in rig_statuses(lockstep_run.seen)
              if f'stamped {k_cmd})' in st.message and 'no fresh command' in st.message]
    assert reason, 'no watchdog fault naming the last command on /diagnostics'
    host_s = longest_host_stretch_s(lockstep_run.host_gaps, t_cmd, t_safe)
    print(f'[{lockstep_run.rig}] lock-step watchdog ({LOCKSTEP_WATCHDOG_S * 1e3:g} ms): '
          f'commander: 0 V {reaction_s * 1e3:.1f} ms after the rig took the last command '
          f'({(t_safe - t_cmd) * 1e3:.1f} ms after it was sent); the rig reports "{reason[0]}"; '
          f"the hypervisor's longest stretch in it {host_s * 1e3:.1f} ms; load {ev['load']}")
    assert LOCKSTEP_WATCHDOG_S - 2 * RECEIVE_JITTER_S <= reaction_s
    assert reaction_s <= LOCKSTEP_WATCHDOG_S + WATCHDOG_BOUND_S + host_s, (reaction_s, host_s)
    # and from the commander alone: last command sent -> first 0 V received (two hops in it)
    assert t_safe - t_cmd <= LOCKSTEP_WATCHDOG_S + WATCHDOG_BOUND_S + host_s, t_safe - t_cmd


def rt_watchdog_window_s(receipts, applied_bag, c, onset):
    """Return (lo, up): bounds on the wall time from the rig's receipt of its last command
    (stamped ``c``) to the watchdog trip at the tick after sample ``onset``, s.

    The bag says when the command arrived in sample terms: ``j``, the first sample whose
    applied record carries it (age j - c), so it came between the ticks that published y[j]
    and y[j+1]. The trip happened at the tick that published y[onset + 1]. The wall times of
    those ticks are the listener's receive times of those samples (one subscription: the hop
    cancels). So ``lo`` = t(y[onset+1]) - t(y[j+1]) <= reaction <= t(y[onset+1]) - t(y[j]) =
    ``up``; neither is the rig's own figure. ``receipts``: [(k, wall)] of the first receipt of
    each sample (:func:`first_receipts`).
    """
    j = min(k for k, a in applied_bag if k >= c and k - a[I_AGE] == c and a[I_SAFE] == 0.0)
    t = dict(receipts)
    # A sample lost in transport is replaced by its received neighbour on the safe side: the
    # bounds widen by a tick per lost sample, and stay bounds.
    before = [k for k in t if k <= j]
    after = [k for k in t if k >= j + 1]
    trip = [k for k in t if k >= onset + 1]
    assert before and after and trip, f'the listener received no samples around {j}, {onset}'
    t_trip = t[min(trip)]
    return t_trip - t[min(after)], t_trip - t[max(before)]


def test_watchdog_zero_volts_within_25ms_measured_from_the_bag(realtime_run):
    """The bag shows 0 V at most 25 ms after the rig received the last command, timed from the
    outside: the bag's stamps name the samples, the commander's receive times time them
    (:func:`rt_watchdog_window_s`)."""
    bag = read_bag(realtime_run.bag)

    def k_of(m):
        return contract.ns_to_sample(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec)

    silent_t = realtime_run.events['silent_t']
    t_sent, c, _ = max(s for s in realtime_run.seen.sent if s[0] < silent_t + 0.05)
    commands = {k_of(m) for _, m in bag[ns(VALVE_COMMAND)]}
    assert c in commands, f'the last command ({c}) is not in the bag'
    applied = sorted((k_of(m), np.asarray(m.position)) for _, m in bag[ns(RIG_APPLIED)])
    onset = next(k for k, a in applied if k > c and a[I_SAFE] == 1.0)
    # the rig was running normally when the last command came
    at_c = [a for k, a in applied if k == c]
    assert at_c and at_c[-1][I_SAFE] == 0.0, f'rig in the safe state at sample {c}'
    receipts = first_receipts(realtime_run.seen.y)
    lo_s, up_s = rt_watchdog_window_s(receipts, applied, c, onset)
    # the same from the commander's wall clock: last command sent -> first 0 V received
    t_safe = min(t for t, k, a in realtime_run.seen.applied if k == onset)
    host_s = longest_host_stretch_s(realtime_run.host_gaps, t_sent, t_safe)
    print(f'[{realtime_run.rig}] realtime watchdog ({RT_WATCHDOG_S * 1e3:g} ms): last command '
          f'stamped {c}, first 0 V sample {onset} ({(onset - c) * DT * 1e3:.0f} samples on); '
          f'the rig reacted in {lo_s * 1e3:.1f}-{up_s * 1e3:.1f} ms (commander receive times '
          f'of the samples); commander: 0 V received {(t_safe - t_sent) * 1e3:.1f} ms after it '
          f"sent the last command (incl. two hops), the hypervisor's longest stretch in it "
          f'{host_s * 1e3:.1f} ms; load {realtime_run.events["load"]}')
    assert up_s <= WATCHDOG_BOUND_S + RECEIVE_JITTER_S, up_s
    # the commander's own figure, bounded as the rig's plus the hops and what the host took
    assert t_safe - t_sent <= WATCHDOG_BOUND_S + RT_HOPS_S + host_s, (t_safe - t_sent, host_s)
    assert lo_s >= RT_WATCHDOG_S - DT - EARLY_JITTER_S, lo_s      # the rig did not cut early
    held = [a for k, a in applied if k >= onset and a[I_SAFE] == 1.0]
    assert len(held) >= 100                      # the rig kept ticking at 0 V
    assert all(a[I_U[0]] == 0.0 and a[I_U[1]] == 0.0 for a in held)
    st = realtime_run.events['watchdog_status']
    assert st.level == st.ERROR and status_values(st)['fault_kind'] == 'watchdog'


# ---------------------------------------------------------------------------- 8. latch
def test_fault_stays_latched_until_reset(lockstep_run):
    late_k, k_after, _ = lockstep_run.events['latched_last_k']
    assert late_k == k_after == WATCHDOG_AT              # a late command does not restart it
    st = lockstep_run.events['latched_status']
    v = status_values(st)
    assert st.level == st.ERROR and v['fault_kind'] == 'watchdog' and v['safe_state'] == '1'
    assert 'watchdog' in st.message


# ---------------------------------------------------------------------------- 9. reset
def test_reset_service_clears_the_latch_and_the_rig_resumes(lockstep_run):
    ev = lockstep_run.events
    assert ev['reset_1'].success and 'fault cleared' in ev['reset_1'].message
    assert ev['resumed_first_k'] == WATCHDOG_AT           # y[k] published again
    resumed = [a for t, k, a in lockstep_run.seen.applied
               if t > ev['reset_1_t'] and k == WATCHDOG_AT + 5]
    np.testing.assert_array_equal(resumed[0][list(I_U)], normal_v(WATCHDOG_AT + 5))
    assert ev['reset_twice'].success and 'no fault' in ev['reset_twice'].message


# ---------------------------------------------------------------------------- 10. e-stop
def test_estop_service_goes_safe_at_once_and_latches(lockstep_run):
    ev = lockstep_run.events
    assert ev['estop'].success
    safe = [a for a in lockstep_run.seen.applied
            if a[2][I_SAFE] == 1.0 and a[0] > ev['estop_t']]
    assert safe
    host_s = longest_host_stretch_s(lockstep_run.host_gaps, ev['estop_t'], safe[0][0])
    assert safe[0][0] - ev['estop_t'] < 0.1 + host_s, (safe[0][0] - ev['estop_t'], host_s)
    np.testing.assert_array_equal(safe[0][2][list(I_U)], [0.0, 0.0])
    k_stop, k_later = ev['estop_hold']
    assert k_later == k_stop                              # no step while e-stopped
    v = status_values(ev['estop_status'])
    assert v['fault_kind'] == 'estop' and ev['estop_status'].level == ev['estop_status'].ERROR
    assert ev['reset_2'].success


# ---------------------------------------------------------------------------- 11. limits
def test_crossing_a_limit_goes_to_the_safe_state(realtime_run):
    st = realtime_run.events['limit_status']
    v = status_values(st)
    assert st.level == st.ERROR and v['fault_kind'] == 'limit', st.message
    assert 'tension difference' in st.message
    bag = read_bag(realtime_run.bag)
    ys = [np.asarray(m.position) for _, m in bag[ns(RIG_MEASUREMENT)]]
    diff = [abs(y[I_T[0]] - y[I_T[1]]) for y in ys]
    assert max(diff) > RT_TENSION_DIFF_LIMIT_N
    i_cross = next(i for i, d in enumerate(diff) if d > RT_TENSION_DIFF_LIMIT_N)
    k_cross = int(ys[i_cross][I_K])
    k_drive = min(k for _, k, a in realtime_run.seen.applied
                  if tuple(a[list(I_U)]) == RT_DRIVE_V)
    before = [d for d, y in zip(diff, ys) if y[I_K] < k_drive]
    print(f'[{realtime_run.rig}] tension difference: at most {max(before):.0f} N before the '
          f'drive (from sample {k_drive}), {diff[i_cross]:.0f} N at sample {k_cross} (limit '
          f'{RT_TENSION_DIFF_LIMIT_N:g} N)')
    applied = {contract.ns_to_sample(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec):
               np.asarray(m.position) for _, m in bag[ns(RIG_APPLIED)]}
    later = [applied[k] for k in range(k_cross + 1, k_cross + 50) if k in applied]
    assert later and all(a[I_SAFE] == 1.0 and a[I_U[0]] == 0.0 and a[I_U[1]] == 0.0
                         for a in later)
    drive = [applied[k] for k in range(k_cross - 20, k_cross - 2) if k in applied]
    assert any(tuple(a[list(I_U)]) == RT_DRIVE_V for a in drive)


# ----------------------------------------------------------------------- 12. diagnostics
def test_diagnostics_present_periodic_and_meaningful(lockstep_run):
    statuses = rig_statuses(lockstep_run.seen)
    assert len(statuses) >= 10
    final = lockstep_run.events['final_status']
    v = status_values(final)
    for key in ('state', 'timing', 'sample_index', 'safe_state', 'commands',
                'rejected_nonfinite', 'clamped', 'faults'):
        assert key in v, key
    assert final.level == final.OK and v['safe_state'] == '0'
    assert v['timing'] == 'lockstep'                     # the params file is honoured
    st = lockstep_run.events['final_statistics']           # the same facts, typed
    assert st['sample_index'] >= END_AT and st['safe_state'] == 0
    assert st['faults'] == 2                             # the watchdog and the e-stop
    t_final = lockstep_run.events['final_statistics_t']
    sent_before = sum(1 for t, _, _ in lockstep_run.seen.sent if t < t_final - 0.05)
    sent_all = len(lockstep_run.seen.sent) + 1           # + the late command while latched
    # the bad commands that reach the safety layer (well-formed, stamped out of the window)
    bad = [(t, kind) for t, _, kind in lockstep_run.seen.bad_sent
           if BAD_KINDS[kind] != 'rejected_malformed']
    sent_before += sum(1 for t, _ in bad if t < t_final - 0.05)
    sent_all += len(bad)
    assert sent_before <= st['commands'] <= sent_all     # every command counted
    gaps = np.diff([t for t, _ in statuses])
    assert np.median(gaps) < 0.3                        # diagnostics_period_s = 0.1 s
    # The backend's counters are merged into the rig's status (RigBackend.diagnostics).
    b = lockstep_run.events['final_backend']               # and typed on rig/backend
    if lockstep_run.rig == 'rig_driver':
        assert b['timeouts'] == 0 and b['rx_accepted'] > END_AT
        assert (b['rx_rejected'] > 0) != bool(EXTERNAL_TARGET)   # injected faults seen
        assert 'rx_accepted' in v                        # and shown to people
    else:
        assert 'rx_rejected' not in v and 'timeouts' not in v     # the simulation has no link
        assert b == {}


# ---------------------------------------------------------------------- 12b. bad input
def _bad_counts(run, until_t=math.inf):
    """Return {counter: how many bad commands sent (before ``until_t``) must raise it}."""
    out = {c: 0 for c in set(BAD_KINDS.values())}
    for t, _, kind in run.seen.bad_sent:
        if t < until_t:
            out[BAD_KINDS[kind]] += 1
    return out


def _kinds_of(counter):
    """Return how many kinds of one bad-input burst raise ``counter``."""
    return sum(1 for c in BAD_KINDS.values() if c == counter)


def test_bad_input_is_refused_counted_exactly_and_never_locks_the_controller_out(lockstep_run):
    """A negative stamp, stamps 10 s, 28 h and 2^31-1 s ahead, wrong or duplicated names,
    wrong counts, empty messages, NaN and infinite values (the refused kinds of
    ``tests/bad_input.py``) before each normal command of BAD_FROM..BAD_TO: nothing of them is
    applied, the normal command right after each is (no lock-out, no watchdog trip), and the
    rig's counters match what was sent exactly."""
    run = lockstep_run
    answered = sorted({k for _, k, _ in run.seen.bad_sent})
    assert answered[:1] == [BAD_FROM] and set(range(BAD_FROM, BAD_TO)) <= set(answered)
    applied = applied_by_k(run)
    for k in range(BAD_FROM, BAD_TO + 1):               # the one after the last burst too
        a = applied[k]
        np.testing.assert_array_equal(a[list(I_U)], normal_v(k))
        assert a[I_SAFE] == 0.0 and a[I_AGE] == 0.0, (k, a)
    # no safe state between the first bad burst and the scripted watchdog trip
    trips = [k for _, k, a in run.seen.applied if a[I_SAFE] == 1.0 and BAD_FROM <= k < WATCHDOG_AT]
    assert trips == [], f'safe state at samples {trips} after bad input'
    ages = [a[I_AGE] for _, k, a in run.seen.applied if BAD_FROM <= k < WATCHDOG_AT]
    assert max(ages) <= 1 and min(ages) >= 0             # no -2e12 age from a rogue stamp
    # the counters at the end of the session: exactly what was sent (the final status came
    # after the last bad command: the bursts end at BAD_TO, long before END_AT)
    st = run.events['final_statistics']
    expected = _bad_counts(run)
    scripted = {'rejected_nonfinite': 2 * (NAN_TO - NAN_FROM)}   # the NaN and inf commands
    for counter, n in expected.items():
        assert st[counter] == n + scripted.get(counter, 0), (counter, st[counter], n)
    bursts = len(run.seen.bad_sent) // len(BAD_KINDS)
    assert expected['future'] == 3 * bursts and expected['stale'] == bursts
    # and the rig said so in its log, in the rate-limited summary
    assert 'valve commands' in run.rig_log and 'refused' in run.rig_log, run.rig_log[-2000:]
    assert re.search(r'\d+ future', run.rig_log) and re.search(r'\d+ malformed', run.rig_log)


def test_bad_input_in_real_time_with_the_recorder(realtime_run):
    """One burst of bad input at RT_BAD_AT: refused and counted, the next command applied,
    the recorder recorded the messages and closed a readable bag."""
    run = realtime_run
    assert run.events['start'].success, run.events['start'].message
    k_bad = run.seen.bad_sent[0][1]
    assert k_bad >= RT_BAD_AT and {k for _, k, _ in run.seen.bad_sent} == {k_bad}
    # counters: the last status of the session came after the burst
    t_last, st = run.seen.statistics[-1]
    assert t_last > run.seen.bad_sent[-1][0]
    expected = _bad_counts(run)
    assert st['future'] == expected['future'] == 3
    assert st['rejected_malformed'] == expected['rejected_malformed'] == \
        _kinds_of('rejected_malformed') > 0
    assert st['rejected_nonfinite'] == expected['rejected_nonfinite'] == \
        _kinds_of('rejected_nonfinite') > 0
    assert st['stale'] >= expected['stale'] == 1         # late commands may add to it
    # nothing refused was applied (the bad commands carry 0.25 V, no normal one does)
    assert (0.25, -0.25) not in {tuple(a[list(I_U)]) for _, _, a in run.seen.applied}
    # no rogue stamp was taken as the newest command: every fault after the burst names a
    # sample of the session as the last command (a lock-out would name the rogue one and
    # then refuse every correct command as stale), and no age is beyond the session
    k_max = max(k for _, k, _ in run.seen.y)
    for t, status in rig_statuses(run.seen):
        m = re.search(r'last command stamped (-?\d+)', status.message)
        if t > run.seen.bad_sent[0][0] and m:
            assert 0 <= int(m.group(1)) <= k_max, status.message
    assert all(-1 <= a[I_AGE] <= k_max for _, _, a in run.seen.applied)
    # the commands right after the burst were applied: no safe state within 50 samples of it
    after = [(k, a) for _, k, a in run.seen.applied if k_bad <= k <= k_bad + 50]
    assert len(after) >= 50
    assert all(a[I_SAFE] == 0.0 for _, a in after), [k for k, a in after if a[I_SAFE] == 1.0]
    assert all(0 <= a[I_AGE] <= 20 for _, a in after)
    # the recorder kept running and closed a readable bag holding the bad messages
    assert run.events['recorder_rc'] == 0
    bag = read_bag(run.bag)
    cmds = [m for _, m in bag[ns(VALVE_COMMAND)]]
    broken = [m for m in cmds if tuple(m.name) != VALVE_COMMAND.channel_names
              or len(m.position) != len(VALVE_COMMAND.channels)]
    assert len(broken) == _kinds_of('rejected_malformed'), \
        [(list(m.name), list(m.position)) for m in broken]

    def k_of(m):
        return contract.ns_to_sample(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec)
    rogue = sorted(k_of(m) for m in cmds if not 0 <= k_of(m) <= k_max)
    assert len(rogue) == 4 and rogue[0] < 0, rogue


# ------------------------------------------------------------------- 13. the bag and exit
def test_bag_holds_the_rig_topics_and_every_process_exits_cleanly(realtime_run, lockstep_run):
    bag = read_bag(realtime_run.bag)
    types = dict(bag['__types__'])
    for topic in (RIG_MEASUREMENT, RIG_APPLIED, VALVE_COMMAND, CLOCK, DIAGNOSTICS):
        assert types.get(ns(topic)) == topic.msg_type
        assert len(bag.get(ns(topic), [])) > 0, ns(topic)
    for run in (lockstep_run, realtime_run):
        assert run.rig_rc == 0, run.rig_log[-2000:]
        if run.rig == 'rig_driver':
            assert run.events['target_rc'] == 0, run.target_log[-2000:]
            if not EXTERNAL_TARGET:                     # one handshake (session) per run
                sessions = set(re.findall(r'RESET session (0x[0-9a-f]+)', run.target_log))
                assert len(sessions) == 1, run.target_log[-2000:]
    assert realtime_run.events['recorder_rc'] == 0


# --------------------------------------------------------------------- 14. bad parameters
def test_bad_parameters_are_refused_by_name(rig, tmp_path):
    bad = {'command_timeout_s': -1.0}
    if rig == 'rig_driver':
        bad = {'target_port': 0}
    params = write_params(tmp_path / 'bad.yaml', rig_params(rig, 'lockstep', 25000, bad))
    r = subprocess.run([str(BIN / rig), '--ros-args', '--params-file', str(params)],
                       env=ros_env(DOMAIN[(rig, 'lockstep')]), capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2, r.stderr[-2000:]
    assert next(iter(bad)) in r.stderr


def test_driver_counts_the_targets_malformed_datagrams_by_reason(lockstep_run):
    v = lockstep_run.events['final_backend']                  # the link counters, typed
    if lockstep_run.rig == 'rig_sim':
        assert v == {}                                   # no link, no link counters
        assert 'rx_accepted' not in status_values(lockstep_run.events['final_status'])
        return
    if EXTERNAL_TARGET:                                  # a real target injects nothing
        assert v['rx_rejected'] == 0 and v['timeouts'] == 0, v
        return
    n_meas = int(v['rx_accepted'])
    # exactly what the test's UDP tap injected, reason by reason (none of kind: the tap sends
    # no kind the host does not take), and each reason at least once
    injected = lockstep_run.events['injected']
    reasons = ('checksum', 'length', 'version', 'sequence', 'session', 'magic')
    assert set(injected) == set(reasons), injected
    for reason in reasons + ('kind',):
        assert v[f'rx_rejected_{reason}'] == injected.get(reason, 0), (reason, injected)
    assert v['rx_rejected'] == sum(injected.values()), (v['rx_rejected'], injected)
    assert v['timeouts'] == 0 and v['skipped_samples'] == 0
    by_reason = ', '.join(f'{r}={v["rx_rejected_" + r]:.0f}' for r in
                          ('checksum', 'length', 'version', 'sequence', 'session', 'magic'))
    print(f'[rig_driver] link: {n_meas} datagrams accepted, {v["rx_rejected"]:.0f} malformed '
          f'rejected ({by_reason}), rtt mean {v["rtt_mean_s"] * 1e3:.3f} ms')
    assert math.isfinite(v['rtt_mean_s'])


def test_driver_without_a_target_exits_with_a_clear_error(tmp_path):
    import socket

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(('127.0.0.1', 0))
    port = s.getsockname()[1]
    s.close()                                            # nothing listens there now
    params = write_params(tmp_path / 'nobody.yaml', rig_params(
        'rig_driver', 'lockstep', port, {'open_timeout_s': 0.5, 'timeout_s': 0.05}))
    t0 = time.monotonic()
    r = subprocess.run([str(BIN / 'rig_driver'), '--ros-args', '--params-file', str(params)],
                       env=ros_env(DOMAIN[('rig_driver', 'lockstep')]), capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 4, r.stderr[-2000:]          # EXIT_BACKEND_ERROR
    assert f'127.0.0.1:{port} did not answer RESET' in r.stderr
    assert time.monotonic() - t0 < 30.0


# ------------------------------------------------- 15. the checks fail the cases they exclude
def _arrivals(n, period_s, k0=50, t0=100.0, starve=(), seed=0):
    """Synthetic first receipts of samples k0..k0+n-1 of a rig stepping every ``period_s``,
    with 0.1-0.4 ms hops; ``starve``: (k, ms) the rig got no CPU for that long before sample k,
    and then caught up two samples per 1 ms tick, as RigLoop does."""
    rng = np.random.default_rng(seed)
    out, lag = [], 0.0
    stalls = dict(starve)
    for i in range(n):
        k = k0 + i
        lag = max(0.0, lag - 0.5 * period_s) + stalls.get(k, 0.0) * 1e-3
        out.append((k, t0 + i * period_s + lag + rng.uniform(1e-4, 4e-4)))
    return out


def test_the_1khz_check_fails_a_2khz_and_a_500hz_rig_and_passes_a_starved_1khz_one():
    ok = _arrivals(1250, DT, starve=[(300, 30.0), (700, 15.0), (1000, 40.0)])
    period, lead = schedule_from_receipts(ok)
    assert abs(period / DT - 1.0) <= PERIOD_TOLERANCE and lead <= SCHEDULE_LEAD_S
    for wrong in (0.5 * DT, 2.0 * DT):
        period, _ = schedule_from_receipts(_arrivals(1250, wrong))
        assert abs(period / DT - 1.0) > PERIOD_TOLERANCE, wrong
    # 1 kHz on average, but ahead of its schedule for a while (a 2 kHz burst)
    fast = _arrivals(300, DT) + [(350 + i, 100.3 + i * 0.5 * DT) for i in range(100)]
    fast += [(450 + i, 100.4 + i * DT) for i in range(850)]
    assert schedule_from_receipts(fast)[1] > SCHEDULE_LEAD_S


def test_the_realtime_watchdog_check_fails_a_rig_that_ignores_its_setting():
    """The rig took command c during sample c; a rig tripping 20-23 ms later passes, one
    tripping after 5, 12, 26 or 40 ms fails the bounds of the bag check."""
    receipts = _arrivals(200, DT, k0=1000)
    c = 1100

    def window(onset):
        applied = [(k, np.array([0.2, -0.2, float(k - min(k, c)), 0.0, float(k >= onset)]))
                   for k in range(1000, 1200)]
        return rt_watchdog_window_s(receipts, applied, c, onset)

    def passes(lo, up):
        return up <= WATCHDOG_BOUND_S + RECEIVE_JITTER_S and \
            lo >= RT_WATCHDOG_S - DT - EARLY_JITTER_S
    assert passes(*window(c + 20)) and passes(*window(c + 23))
    for onset in (c + 5, c + 12, c + 26, c + 40):
        assert not passes(*window(onset)), onset


def test_the_lockstep_watchdog_check_fails_the_20ms_default_an_early_and_a_late_rig():
    def applied(reaction_s):
        a0, a1 = np.zeros(len(RIG_APPLIED.channels)), np.zeros(len(RIG_APPLIED.channels))
        a1[I_SAFE] = 1.0
        return [(5.0, WATCHDOG_AT - 1, a0), (5.0 + reaction_s, WATCHDOG_AT, a1)]

    def passes(r):
        return LOCKSTEP_WATCHDOG_S - 2 * RECEIVE_JITTER_S <= r <= \
            LOCKSTEP_WATCHDOG_S + WATCHDOG_BOUND_S
    for r, ok in ((LOCKSTEP_WATCHDOG_S + 0.004, True), (0.02, False),
                  (LOCKSTEP_WATCHDOG_S + 0.03, False), (LOCKSTEP_WATCHDOG_S - 0.01, False)):
        assert passes(lockstep_reaction_s(applied(r), WATCHDOG_AT - 1, WATCHDOG_AT)) == ok, r


def test_an_unexpected_safe_state_fails_the_wait_and_names_its_cause():
    """Commander.wait_for on what a commander saw (no ROS): a safe state the script did not
    cause ends the wait with the rig's fault text; the one it caused does not."""
    from types import SimpleNamespace as NS_

    from .commander import Commander, Seen, UnexpectedSafeState

    def record(safe):
        a = np.zeros(len(RIG_APPLIED.channels))
        a[I_SAFE] = safe
        return a

    cmd = Commander.__new__(Commander)            # its checks only: no node, no executor
    cmd.seen = Seen()
    t = time.monotonic()
    cmd.seen.applied = [(t - 0.5, 10, record(0.0)), (t - 0.4, 11, record(1.0))]
    status = NS_(name=contract.RIG_STATUS.name,
                 message='fault: watchdog: no fresh command for 20.4 ms',
                 values=[NS_(key='fault_kind', value='watchdog')])
    cmd.seen.diag = [(t - 0.39, NS_(status=[status]))]
    with pytest.raises(UnexpectedSafeState, match='at sample 11 .*no fresh command for 20.4'):
        cmd.wait_for(lambda: False, 5.0, 'sample 500', expected=0)
    cmd.wait_for(lambda: True, 5.0, 'sample 500', expected=0)            # met: no check
    with pytest.raises(AssertionError, match='timed out'):
        cmd.wait_for(lambda: False, 0.05, 'sample 500', expected=1)     # the one expected


def _tripped_commander(gap_s: float, cause: str, probe_gap_s: float = 0.0,
                       steal_s: float = 0.0) -> Commander:
    """A commander (no rclpy) that saw 1 kHz measurements, each answered, then a gap of
    ``gap_s`` before the rig's first 0 V record, whose fault text is ``cause``; its host
    probe was off its CPU for ``probe_gap_s`` from 0.5 ms into that gap, with ``steal_s`` of
    steal time meanwhile."""
    from types import SimpleNamespace as NS_

    cmd = Commander.__new__(Commander)
    cmd.seen = Seen()
    t = 100.0
    for k in range(100):
        cmd.seen.y.append((t, k, np.zeros(len(RIG_MEASUREMENT.channels))))
        cmd.seen.sent.append((t + 1e-4, k, (0.0, 0.0)))
        t += DT
    t_safe = t - DT + gap_s
    for k, safe in ((98, 0.0), (99, 1.0)):
        a = np.zeros(len(RIG_APPLIED.channels))
        a[I_SAFE] = safe
        cmd.seen.applied.append((t_safe if safe else t - 2 * DT, k, a))
    cmd.fault_cause = lambda after_t, procs=(): cause
    g0 = t - DT + 0.0005
    records = [(g0, g0 + probe_gap_s, steal_s)] if probe_gap_s else []
    cmd.host_probe = NS_(records=lambda: records, policies=lambda: ['cpu 0: SCHED_FIFO 50'])
    return cmd


WD = 'watchdog: no fresh command for 23.8 ms'


@pytest.mark.parametrize('gap_s, cause, probe_gap_s, steal_s, host', [
    (0.022, WD, 0.021, 0.02, True),
    (0.2, 'watchdog: no fresh command for 201 ms', 0.2, 0.2, True),   # a long one, seen
    (0.022, WD, 0.021, 0.0, False),   # off its CPU, but not to the hypervisor: RT throttling
    (0.022, WD, 0.0, 0.0, False),     # the host ran on
    (0.022, WD, 0.012, 0.01, False),  # for part of it only
    (0.001, WD, 0.001, 0.001, False),  # the commander was silent
    (0.022, 'limit: tension difference 1300 N', 0.021, 0.02, False),  # not the watchdog
    (0.6, 'watchdog: no fresh command for 601 ms', 0.6, 0.6, False),  # a blocked loop
])
def test_an_unexpected_safe_state_is_put_on_the_host_only_after_a_hiccup(gap_s, cause,
                                                                         probe_gap_s, steal_s,
                                                                         host):
    """Only a watchdog trip right after a 10-500 ms standstill of the measurements that the
    host probe saw the hypervisor take is a HostStall (the realtime session is then run once
    more); every other unexpected safe state fails the session as it is."""
    cmd = _tripped_commander(gap_s, cause, probe_gap_s, steal_s)
    with pytest.raises(UnexpectedSafeState) as err:
        cmd.wait_for(lambda: False, 5.0, 'sample 1300')
    assert isinstance(err.value, HostStall) is host, str(err.value)
    assert cause in str(err.value) and 'host probe was off its CPU' in str(err.value)


def test_host_stall_samples_per_stretch():
    assert host_stall_samples([]) == 0
    assert host_stall_samples([(1.0, 1.0105)]) == 12
    assert host_stall_samples([(1.0, 1.0105), (1.01, 1.02)]) == 21     # one stretch
    assert host_stall_samples([(1.0, 1.002), (2.0, 2.002)]) == 6


def test_host_cover_is_the_silence_but_the_slack():
    assert host_covered([(1.0, 1.016)], 1.0, 1.02)                  # 16 of 20 ms
    assert not host_covered([(1.0, 1.014)], 1.0, 1.02)              # 14 of 20 ms
    assert host_covered([(0.9, 1.0051), (1.0049, 1.01)], 1.0, 1.01)  # merged, 10 of 10 ms
    assert not host_covered([(1.0, 1.004)], 1.0, 1.01)              # 4 of 10 ms: less than half
    assert not host_covered([], 1.0, 1.01)


def test_loop_standstill_is_the_longest_gap_before_the_trip():
    receipts = [1.0 + i * DT for i in range(50)] + [1.0 + 49 * DT + 0.03]
    assert loop_standstill_s(receipts, receipts[-1] + 0.0005) == pytest.approx(0.03)
    assert loop_standstill_s(receipts, receipts[-1] + 0.05) == pytest.approx(0.05)
    assert loop_standstill_s([1.0], 1.5) == pytest.approx(0.5)      # none in the window
    assert loop_standstill_s([], 5.0) == math.inf
