"""The host probe: gap arithmetic, and a probe process that is stopped reports the stretch."""

import os
import signal
import time

import pytest

from hoist_msgs_py.host_probe import HostProbe, merge_gaps, overlap_s, probe, stolen_gaps


def test_merge_and_overlap():
    gaps = [(3.0, 4.0), (1.0, 2.0), (1.5, 2.5)]
    assert merge_gaps(gaps) == [(1.0, 2.5), (3.0, 4.0)]
    assert overlap_s(gaps, 0.0, 10.0) == pytest.approx(2.5)
    assert overlap_s(gaps, 2.0, 3.5) == pytest.approx(1.0)
    assert overlap_s([], 0.0, 1.0) == 0.0
    # a gap is the hypervisor's if the steal time meanwhile covers it but one 10 ms tick
    assert stolen_gaps([(1.0, 1.03, 0.02), (2.0, 2.03, 0.01), (3.0, 3.005, 0.0)]) == [
        (1.0, 1.03), (3.0, 3.005)]


def test_probe_loop_gaps_are_wall_time_stretches_inside_the_run():
    """In process, at normal scheduling: every gap is a (start, end) on the caller's
    monotonic clock, within the run."""
    t0 = time.monotonic()
    out = probe(0.2, rt_priority=0, duty=0.1)
    t1 = time.monotonic()
    assert out['policy'] == 'normal scheduling' and out['duration_s'] == 0.2
    for a, b in out['gaps']:
        assert t0 <= a < b <= t1
    assert len(out['gaps_ms']) == len(out['gaps'])
    with pytest.raises(ValueError):
        probe(0.1, 0, duty=0.0)


def test_a_stopped_probe_process_reports_the_stretch(tmp_path):
    """SIGSTOP takes the CPU from a probe as the host would: its file then holds a gap that
    covers the stretch, on the test's monotonic clock, and says the hypervisor did not take
    it (no steal time meanwhile)."""
    hp = HostProbe(tmp_path, rt_priority=50, duty=0.05)
    try:
        assert hp.wait_ready(), hp.policies()
        assert len(hp.policies()) == len(os.sched_getaffinity(0))
        time.sleep(0.2)
        victim = hp.procs[0]
        victim.send_signal(signal.SIGSTOP)
        t_stop = time.monotonic()
        time.sleep(0.08)
        t_cont = time.monotonic()
        victim.send_signal(signal.SIGCONT)
        time.sleep(0.2)
        assert hp.alive()
    finally:
        hp.stop()
    covered = overlap_s(hp.gaps(), t_stop, t_cont)
    assert covered >= 0.9 * (t_cont - t_stop), (hp.gaps(), t_stop, t_cont)
    assert overlap_s(stolen_gaps(hp.records()), t_stop, t_cont) < 0.5 * (t_cont - t_stop)
    assert hp.t_stop is not None and not hp.alive()
