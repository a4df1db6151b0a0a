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

    .venv/bin/python bench/hiccup.py [--duration-s 30] [--rt-priority 60] [--duty 0.8]
"""

import argparse
import os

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


if __name__ == '__main__':
    main()
