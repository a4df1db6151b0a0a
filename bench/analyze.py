"""Bag benchmarks: analysis time of a 30 s, 1 kHz bag; optionally the recorder at 1 kHz.

    .venv/bin/python bench/analyze.py [--seconds 30] [--recorder 20] [--kill]

1. A 30 s run (the offline MDOBC run of the default scenario; a synthetic one if the offline
   runner is unavailable) is written as a bag, then timed: ``read_run`` alone, and
   ``hoist-analyze`` without and with figures (target: <= 3 s for the analysis).
2. ``--recorder S``: a fake graph publishes every contract topic at 1 kHz for S seconds into a
   ``recorder`` process; prints the messages received per topic against those published, and
   the recorder's resident memory every second (flat over a long run?).
3. ``--kill``: the same, but the recorder is killed with SIGKILL halfway; prints the share of
   the published samples that ``read_run`` recovers.
"""

import argparse
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

from hoist_experiments.analyze import analyze  # noqa: E402
from hoist_msgs_py import contract as c  # noqa: E402
from hoist_bags.bag_reader import read_run  # noqa: E402
from hoist_bags.bag_writer import write_run  # noqa: E402


def make_run(seconds: float):
    try:
        from hoist_experiments.offline import run_offline
        from hoist_msgs_py.scenario import load_scenario
        record = run_offline(load_scenario(), 'mdobc')
        n = int(round(seconds / c.SAMPLE_PERIOD_S))
        if len(record.series[c.RIG_MEASUREMENT.name]) >= n:
            for name, s in record.series.items():
                s.stamps_ns, s.values = s.stamps_ns[:n], s.values[:n]
            return record, 'offline mdobc run of the default scenario'
    except Exception as err:  # noqa: BLE001 - fall back to the synthetic run
        print(f'(offline runner unavailable: {err})')
    from hoist_bags.synthetic import synthetic_run
    return synthetic_run(int(round(seconds / c.SAMPLE_PERIOD_S)), 'mdobc'), 'synthetic run'


def best_of(n, fn):
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times), times


def bench_analysis(tmp: Path, seconds: float) -> None:
    record, what = make_run(seconds)
    bag = tmp / 'bench_bag'
    t0 = time.perf_counter()
    counts = write_run(bag, record)
    size = sum(f.stat().st_size for f in bag.iterdir())
    print(f'bag: {what}, {len(record.series[c.RIG_MEASUREMENT.name])} samples, '
          f'{sum(counts.values())} messages, {size / 1e6:.1f} MB, written in '
          f'{time.perf_counter() - t0:.2f} s')
    best, times = best_of(3, lambda: read_run(bag))
    print(f'read_run:                  best {best:.2f} s  (runs: '
          f'{", ".join(f"{t:.2f}" for t in times)})')
    k = iter(range(100))
    best, times = best_of(3, lambda: analyze([str(bag)], tmp / f'out{next(k)}', figures=False))
    print(f'hoist-analyze --no-figures: best {best:.2f} s  (runs: '
          f'{", ".join(f"{t:.2f}" for t in times)})  target <= 3 s')
    best, times = best_of(2, lambda: analyze([str(bag)], tmp / f'out{next(k)}', figures=True))
    print(f'hoist-analyze with figures: best {best:.2f} s  (runs: '
          f'{", ".join(f"{t:.2f}" for t in times)})  (2 PNGs)')


def rss_kb(pid: int) -> int:
    try:
        text = Path(f'/proc/{pid}/status').read_text()
    except OSError:
        return -1            # gone (killed)
    for line in text.splitlines():
        if line.startswith('VmRSS:'):
            return int(line.split()[1])
    return -1


def cpu_s(pid: int) -> float:
    try:
        fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    except OSError:
        return float('nan')
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def bench_recorder(tmp: Path, seconds: float, kill: bool) -> None:
    from hoist_experiments.graph_processes import child_setup, pick_domain_id
    env = dict(os.environ, ROS_DOMAIN_ID=str(pick_domain_id()),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', PYTHONUNBUFFERED='1')
    bag = tmp / ('killed' if kill else 'recorded')
    samples = int(seconds * 1000)
    log = open(tmp / 'recorder.log', 'w')
    rec = subprocess.Popen([str(Path(sys.executable).parent / 'recorder'), '--ros-args', '-p',
                            f'output:={bag}'], env=env, stdout=log, stderr=subprocess.STDOUT,
                           preexec_fn=child_setup())
    graph = subprocess.Popen([sys.executable, str(ROOT / 'tests/fake_graph.py'),
                              '--samples', str(samples), '--wait-subscribers', '1'], env=env,
                             stdout=subprocess.PIPE, text=True, preexec_fn=child_setup())
    rss, published = [], 0
    t_next = time.monotonic()
    try:
        for line in graph.stdout:
            parts = line.split()
            if parts and parts[0] == 'published':
                published = int(parts[1])
            if time.monotonic() >= t_next:
                rss.append((published, rss_kb(rec.pid)))
                t_next += 1.0
            if kill and published >= samples // 2 and rec.poll() is None:
                rec.send_signal(signal.SIGKILL)
                killed_at = published + 50      # upper bound: the next count line
        graph.wait(30)
        cpu = cpu_s(rec.pid)
    finally:
        if rec.poll() is None:
            rec.send_signal(signal.SIGINT)
        rec.wait(30)
        log.close()
    print('recorder RSS [MB] by samples published: '
          + ', '.join(f'{k}: {m / 1024:.0f}' for k, m in rss if m > 0))
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')
        run = read_run(bag)
    got = run.meta['messages']
    if kill:
        n = got[c.RIG_MEASUREMENT.name]
        print(f'kill -9 after <= {killed_at} samples published: recovered {n} '
              f'({100.0 * n / killed_at:.1f} %), all topics: {got}')
    else:
        print(f'published {samples} samples x 6 topics; recorded: {got}; '
              f'missing sample_index values: {run.meta["missing_samples"]}; recorder CPU '
              f'{cpu:.1f} s over {seconds:.0f} s of publishing (with start-up)')
        print((tmp / 'recorder.log').read_text().strip().splitlines()[-8:])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--seconds', type=float, default=30.0)
    parser.add_argument('--recorder', type=float, default=0.0, metavar='S')
    parser.add_argument('--kill', action='store_true')
    args = parser.parse_args()
    from hoist_experiments.graph_processes import stop_on_signals
    stop_on_signals()            # SIGTERM / SIGHUP stop the recorder as Ctrl-C does
    tmp = Path(tempfile.mkdtemp(prefix='bench_analyze_'))
    try:
        bench_analysis(tmp, args.seconds)
        if args.recorder > 0:
            bench_recorder(tmp, args.recorder, kill=False)
        if args.kill:
            bench_recorder(tmp, max(args.recorder, 10.0), kill=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
