"""What the host gives a real-time thread: the gaps of a probe loop that reads the clock.

A thread under ``SCHED_FIFO`` above every other real-time thread of the machine is kept off
its CPU only by what is outside it: an interrupt or softirq, the kernel's real-time
throttling, or, in a virtual machine, the hypervisor running something else on the physical
CPU. The probe loop (:func:`probe`) runs a busy part of each 1 ms period (nothing but clock
reads) and sleeps the rest; a clock read more than ``threshold_s`` after the one before, or a
wake-up more than ``threshold_s`` late, is a gap: the CPU was taken from the probe for that
long. Gaps carry their start and end on ``CLOCK_MONOTONIC`` (``time.monotonic``), the clock
every test process times its receipts on, so a test can ask whether the host stood still when
its rig did (:class:`HostProbe`, one probe process per CPU, each pinned to its CPU).

A gap alone does not tell the hypervisor from real-time throttling, which the machine's own
real-time threads cause (a rig spinning under ``SCHED_RR`` would stop the probe too). A
pinned probe therefore also reads its CPU's steal time (``/proc/stat``) every
:data:`STEAL_READ_S` and after each gap: what the hypervisor took meanwhile
(:func:`stolen_gaps` keeps the gaps it accounts for).

``bench/hiccup.py`` prints what the loop sees; the rig conformance suite runs
:class:`HostProbe` beside its real-time sessions (docs/timing.md).

    python -m hoist_msgs_py.host_probe --cpu 0 --out gaps.txt [--rt-priority 50] [--duty 0.05]
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence, Tuple

__all__ = ['Gap', 'HostProbe', 'merge_gaps', 'overlap_s', 'probe', 'read_setting',
           'steal_ticks', 'stolen_gaps']

#: A stretch the probe did not run: (start, end), s on ``CLOCK_MONOTONIC``.
Gap = Tuple[float, float]
#: Shortest stretch off the CPU counted as a gap, s (the rig's sample period).
THRESHOLD_S = 1e-3
#: How often a pinned probe reads its CPU's steal time, s.
STEAL_READ_S = 0.01
#: What the steal counter may fall short of a stretch the hypervisor took, s: one USER_HZ
#: tick of ``/proc/stat`` (10 ms), and the reading interval.
STEAL_SHORTFALL_S = 0.011


def steal_ticks(cpu: Optional[int] = None) -> int:
    """Return the steal time so far of the machine, or of ``cpu``, in USER_HZ ticks."""
    name = 'cpu' if cpu is None else f'cpu{cpu}'
    with open('/proc/stat', encoding='ascii') as fh:
        for line in fh:
            fields = line.split()
            if fields and fields[0] == name:
                return int(fields[8]) if len(fields) > 8 else 0
    return 0


def read_setting(path: str) -> str:
    """Return the stripped text of a ``/proc`` setting, or ``'?'``."""
    try:
        with open(path, encoding='ascii') as fh:
            return fh.read().strip()
    except OSError:
        return '?'


def probe(duration_s: float = 30.0, rt_priority: int = 60, duty: float = 0.8,
          stop: Optional[threading.Event] = None,
          on_gap: Optional[Callable[[Gap, float], None]] = None,
          threshold_s: float = THRESHOLD_S, cpu: Optional[int] = None) -> Dict:
    """Run the probe loop on the calling thread; return what it saw.

    Parameters
    ----------
    duration_s : float
        How long to run, s (``math.inf``: until ``stop`` is set).
    rt_priority : int
        ``SCHED_FIFO`` priority (0: normal scheduling); refused without the permission.
    duty : float
        Busy share of each 1 ms period, in (0, 1]; the rest is asleep.
    stop : threading.Event, optional
        Ends the loop when set (checked once a period).
    on_gap : callable, optional
        Called with each gap as it is seen, and the steal time of ``cpu`` meanwhile (s; nan
        without ``cpu``).
    threshold_s : float
        Shortest gap recorded, s.
    cpu : int, optional
        The CPU the thread is pinned to: its steal time is read (see the module docstring).

    Returns
    -------
    dict
        ``policy`` (text), ``gaps`` ((start, end) in order), ``gaps_ms`` (lengths, longest
        first), ``steal_ms`` (the machine's, meanwhile), ``load`` (before, after) and the
        arguments. The thread's scheduling is put back as it was.
    """
    if not 0 < duty <= 1:
        raise ValueError('duty must be in (0, 1]')
    policy = 'normal scheduling'
    old = os.sched_getscheduler(0), os.sched_getparam(0)
    if rt_priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(rt_priority))
            policy = f'SCHED_FIFO {rt_priority}'
        except (OSError, PermissionError) as exc:
            policy = f'normal scheduling (SCHED_FIFO refused: {exc})'
    clock = time.monotonic
    busy_s, period_s = 1e-3 * duty, 1e-3
    gaps: List[Gap] = []
    tick_s = 1.0 / os.sysconf('SC_CLK_TCK')
    steal = {'t': clock(), 'ticks': steal_ticks(cpu) if cpu is not None else 0}

    def read_steal(now: float) -> None:
        if cpu is not None and now - steal['t'] >= STEAL_READ_S:
            steal['t'], steal['ticks'] = now, steal_ticks(cpu)

    def gap(a: float, b: float) -> None:
        gaps.append((a, b))
        stolen = math.nan
        if cpu is not None:
            before = steal['ticks']
            steal['t'] = -math.inf
            read_steal(b)
            stolen = (steal['ticks'] - before) * tick_s
        if on_gap is not None:
            on_gap((a, b), stolen)

    load0, steal0 = os.getloadavg()[0], steal_ticks()
    try:
        t_end = clock() + duration_s
        next_period = clock()
        while True:
            start = last = clock()
            while True:                         # the busy part: nothing but the clock
                now = clock()
                if now - last > threshold_s:
                    gap(last, now)
                    now = clock()               # the steal read is no gap
                last = now
                if now - start >= busy_s:
                    break
            if now > t_end or (stop is not None and stop.is_set()):
                break
            next_period += period_s
            read_steal(now)
            pause = next_period - clock()
            if pause > 0:
                time.sleep(pause)
                woke = clock()
                if woke - next_period > threshold_s:   # off the CPU when it was due
                    gap(next_period, woke)
            else:
                next_period = clock()
    finally:
        os.sched_setscheduler(0, *old)
    steal = steal_ticks() - steal0
    return {'policy': policy, 'duty': duty, 'duration_s': duration_s, 'gaps': gaps,
            'gaps_ms': sorted(((b - a) * 1e3 for a, b in gaps), reverse=True),
            'steal_ms': steal * 1000.0 / os.sysconf('SC_CLK_TCK'),
            'load': (load0, os.getloadavg()[0])}


def stolen_gaps(records: Sequence[Tuple[float, float, float]]) -> List[Gap]:
    """Return the gaps of ``records`` (start, end, steal s) the hypervisor accounts for.

    Its steal time meanwhile covers all of the gap but :data:`STEAL_SHORTFALL_S`.
    """
    return [(a, b) for a, b, st in records if st >= (b - a) - STEAL_SHORTFALL_S]


def merge_gaps(gaps: Sequence[Gap]) -> List[Gap]:
    """Return the union of ``gaps`` as disjoint (start, end), in order."""
    out: List[Gap] = []
    for a, b in sorted(gaps):
        if out and a <= out[-1][1]:
            out[-1] = (out[-1][0], max(out[-1][1], b))
        else:
            out.append((a, b))
    return out


def overlap_s(gaps: Sequence[Gap], t0: float, t1: float) -> float:
    """Return how long, s, the union of ``gaps`` covers of [t0, t1]."""
    return sum(max(0.0, min(b, t1) - max(a, t0)) for a, b in merge_gaps(gaps))


class HostProbe:
    """Probe processes, one per CPU (each pinned to it), writing their gaps to files.

    Parameters
    ----------
    out_dir : Path
        Where each probe writes ``host_probe_<cpu>.txt``: a first line naming its policy,
        then one ``start end steal`` line per gap (s, ``CLOCK_MONOTONIC``; the CPU's steal
        time meanwhile, s).
    rt_priority : int
        ``SCHED_FIFO`` priority of the probes: above every real-time thread they watch.
    duty : float
        Busy share of each 1 ms period (small: the probes share the CPUs they watch).
    """

    def __init__(self, out_dir: Path, rt_priority: int = 50, duty: float = 0.05) -> None:
        self.files: List[Path] = []
        self.procs: List[subprocess.Popen] = []
        self.t_start = time.monotonic()
        self.t_stop: Optional[float] = None
        for cpu in sorted(os.sched_getaffinity(0)):
            path = Path(out_dir) / f'host_probe_{cpu}.txt'
            self.files.append(path)
            self.procs.append(subprocess.Popen(
                [sys.executable, '-m', 'hoist_msgs_py.host_probe', '--cpu', str(cpu),
                 '--out', str(path), '--rt-priority', str(rt_priority), '--duty', str(duty)],
                stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT))

    def wait_ready(self, timeout_s: float = 20.0) -> bool:
        """Wait until every probe runs (wrote its policy line); return whether all do."""
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            if all(p.exists() and p.read_text().count('\n') >= 1 for p in self.files):
                return True
            if any(p.poll() is not None for p in self.procs):
                return False
            time.sleep(0.02)
        return False

    def policies(self) -> List[str]:
        """Return each probe's first line: its CPU and scheduling policy."""
        out = []
        for path in self.files:
            lines = path.read_text().splitlines() if path.exists() else []
            out.append(lines[0] if lines else f'{path.name}: not started')
        return out

    def realtime(self) -> bool:
        """Return whether every probe runs under ``SCHED_FIFO`` (a witness of the host)."""
        return bool(self.files) and all('SCHED_FIFO' in p and 'refused' not in p
                                        for p in self.policies())

    def records(self) -> List[Tuple[float, float, float]]:
        """Return (start, end, steal s) of every gap the probes have written so far."""
        out = []
        for path in self.files:
            if not path.exists():
                continue
            for line in path.read_text().splitlines()[1:]:
                parts = line.split()
                if len(parts) == 3:                 # a line being written is skipped
                    out.append((float(parts[0]), float(parts[1]), float(parts[2])))
        return sorted(out)

    def gaps(self) -> List[Gap]:
        """Return every gap the probes have written so far, by start."""
        return [(a, b) for a, b, _ in self.records()]

    def alive(self) -> bool:
        """Return whether every probe still runs."""
        return all(p.poll() is None for p in self.procs)

    def stop(self) -> None:
        """Stop the probes (SIGTERM, then SIGKILL); idempotent."""
        for p in self.procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in self.procs:
            try:
                p.wait(5.0)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5.0)
        if self.t_stop is None:
            self.t_stop = time.monotonic()


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--cpu', type=int, required=True, help='the CPU to pin the probe to')
    ap.add_argument('--out', required=True, help='file for the policy line and the gaps')
    ap.add_argument('--rt-priority', type=int, default=50)
    ap.add_argument('--duty', type=float, default=0.05)
    ap.add_argument('--duration-s', type=float, default=float('inf'))
    args = ap.parse_args(argv)
    if not 0 < args.duty <= 1:
        ap.error('--duty must be in (0, 1]')
    if args.cpu not in os.sched_getaffinity(0):
        ap.error(f"--cpu {args.cpu}: not one of this process's CPUs "
                 f'{sorted(os.sched_getaffinity(0))}')
    os.sched_setaffinity(0, {args.cpu})
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    with open(args.out, 'w', encoding='ascii', buffering=1) as fh:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.rt_priority))
            policy = f'SCHED_FIFO {args.rt_priority}'
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        except (OSError, PermissionError) as exc:
            policy = f'normal scheduling (SCHED_FIFO refused: {exc})'
        fh.write(f'cpu {args.cpu}: {policy}, busy {args.duty:.0%} of each ms\n')
        probe(args.duration_s, args.rt_priority, args.duty, stop,
              lambda g, st: fh.write(f'{g[0]:.6f} {g[1]:.6f} {st:.3f}\n'), cpu=args.cpu)
    return 0


if __name__ == '__main__':
    sys.exit(main())
