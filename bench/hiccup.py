"""What this machine gives a real-time thread: the gaps in a busy loop that reads the clock.

A thread that never sleeps and never calls the kernel is only ever off its CPU when something
outside it takes the CPU: a thread of higher priority, an interrupt or softirq, the kernel's
real-time throttling (``/proc/sys/kernel/sched_rt_runtime_us`` of every
``sched_rt_period_us``: a CPU whose real-time threads used more than that is taken from them
for the rest of the period), or, in a virtual machine, the hypervisor running something else
on the physical CPU (the ``steal`` column of ``/proc/stat``). The rig's 1 kHz tick needs every
millisecond, so a gap of more than 1 ms here is a late tick there, whatever the graph costs,
and a gap of more than the watchdog's 20 ms is a fault.

Runs the loop for ``--duration-s`` under ``SCHED_FIFO`` at ``--rt-priority`` (0: normal
scheduling), with busy time capped at ``--duty`` of each 1 ms period (the rest asleep, as the
rig's thread is, so that real-time throttling, which needs > 95 % of a CPU, stays out of the
figure unless ``--duty 1``). Prints the gaps longer than 1 ms (inside the busy parts, and
wake-ups more than 1 ms late; the loop is :func:`hoist_msgs_py.host_probe.probe`, the one the
rig conformance suite runs beside its real-time sessions), the longest ones, the steal time of
the machine meanwhile, the throttling setting and the load.

It also prints the wake cost (:func:`wake_cost`): a fixed piece of pure Python timed back to
back, then once per 1 ms period after sleeping out the rest of the period, as the rig's thread
does. On a virtual machine whose vCPU is descheduled while it idles, the same work runs slower
after each sleep; that is part of what a real-time sample costs that a lock-step step does not
(docs/timing.md, Where a real-time sample goes).

    .venv/bin/python bench/hiccup.py [--duration-s 30] [--rt-priority 60] [--duty 0.8]
"""

import argparse
import os
import statistics
import time

from hoist_msgs_py.host_probe import probe, read_setting


def report(result: dict) -> list:
    """Return the lines that say what :func:`probe` saw."""
    gaps, duration_s = result['gaps_ms'], result['duration_s']
    steal = result['steal_ms']
    return [
        f'{result["policy"]}, busy {result["duty"]:.0%} of each ms, {duration_s:.0f} s, '
        f'{os.cpu_count()} cpus; real-time throttling '
        f'{read_setting("/proc/sys/kernel/sched_rt_runtime_us")} of '
        f'{read_setting("/proc/sys/kernel/sched_rt_period_us")} us; load '
        f'{result["load"][0]:.2f} -> {result["load"][1]:.2f}',
        f'gaps of the probe loop: {len(gaps)} > 1 ms, {sum(g > 5 for g in gaps)} > 5 ms, '
        f'{sum(g > 20 for g in gaps)} > 20 ms; longest (ms) '
        f'{", ".join(f"{g:.1f}" for g in gaps[:8]) or "none"}',
        f'steal time of the machine meanwhile: {steal:.0f} ms of CPU '
        f'({steal / (duration_s * 1e3 * os.cpu_count()) * 100:.2f} % of all)']


def _work(n: int) -> int:
    acc, table = 0, {}
    for i in range(n):
        table[i & 63] = acc
        acc += i * 3 % 7
    return acc


def wake_cost(work_us: float = 150.0, ticks: int = 2000, rt_priority: int = 60) -> dict:
    """Time ``work_us`` of pure Python back to back and after each sleep to the next 1 ms tick.

    Returns ``{'work_us', 'after_sleep_us', 'ratio', 'p90_us'}``: the medians of the wall
    time of the work, and the 90th percentile after a sleep. Runs at ``SCHED_FIFO``
    ``rt_priority`` where permitted (0: normal scheduling), restored afterwards.
    """
    clock = time.perf_counter_ns
    n = 200
    while True:                                 # calibrate n to about work_us
        t0 = clock()
        _work(n)
        if clock() - t0 >= work_us * 1e3 or n > 10 ** 7:
            break
        n *= 2
    n = max(1, int(n * work_us * 1e3 / max(1, clock() - t0)))
    hot = []
    for _ in range(ticks // 4):
        t0 = clock()
        _work(n)
        hot.append(clock() - t0)
    old = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        if rt_priority > 0:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(rt_priority))
    except PermissionError:
        pass
    cold = []
    try:
        tick = time.monotonic_ns()
        for _ in range(ticks):
            tick += 1_000_000
            delay = tick - time.monotonic_ns()
            if delay > 0:
                time.sleep(delay / 1e9)
            t0 = clock()
            _work(n)
            cold.append(clock() - t0)
    finally:
        try:
            os.sched_setscheduler(0, old[0], old[1])
        except PermissionError:
            pass
    hot_us, cold_us = statistics.median(hot) / 1e3, statistics.median(cold) / 1e3
    return {'work_us': hot_us, 'after_sleep_us': cold_us, 'ratio': cold_us / hot_us,
            'p90_us': sorted(cold)[int(0.9 * len(cold))] / 1e3}


def wake_report(result: dict) -> str:
    """Return the line that says what :func:`wake_cost` saw."""
    return (f'wake cost: pure Python taking {result["work_us"]:.0f} us back to back takes '
            f'{result["after_sleep_us"]:.0f} us (p90 {result["p90_us"]:.0f}) once per 1 ms '
            f'after a sleep, x{result["ratio"]:.2f}')


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--duration-s', type=float, default=30.0)
    ap.add_argument('--rt-priority', type=int, default=60)
    ap.add_argument('--duty', type=float, default=0.8,
                    help='busy share of each 1 ms period (1: never sleep)')
    args = ap.parse_args()
    if not 0 < args.duty <= 1:
        ap.error('--duty must be in (0, 1]')
    for line in report(probe(args.duration_s, args.rt_priority, args.duty)):
        print(line)
    print(wake_report(wake_cost(rt_priority=args.rt_priority)))


if __name__ == '__main__':
    main()
