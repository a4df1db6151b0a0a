"""Long sessions: analysis time and peak memory of hoist-analyze on 30 s, 300 s and 3600 s bags.

    .venv/bin/python bench/long_session.py [--seconds 30 300 3600] [--dir /tmp/hoist_long]
                                           [--keep] [--no-figures-only]

1. One run is recorded as a bag (the offline MDOBC run of the default scenario, one hoisting
   cycle of 30 s; a synthetic run if the offline runner is unavailable).
2. A long bag is made by repeating that run back to back: each repetition's messages are the
   recorded bytes with the header stamp (all topics), the ``sample_index`` channel
   (``rig/measurement``) and the log time shifted by the run's duration, written with mcap's
   writer in chunks of the recorder's size, with the base bag's schemas, channels (QoS),
   metadata record and a ``metadata.yaml`` of the new counts. So an hour's bag is 120
   identical hoisting cycles: every cycle's peak must equal the base run's (their RMSEs differ
   a little, since a cycle runs from one hoist start to the next and so takes the idle at the
   end of one repetition and the start of the next).
3. ``hoist-analyze`` runs on each bag in a fresh process, with and without figures; printed:
   wall time, CPU time (user + system of the child), real-time factor (recorded seconds per
   wall second), peak resident memory (``ru_maxrss`` of the child) and the load average, and
   whether the whole-session and per-cycle figures equal the base run's.

Targets (issue 12): peak memory <= 500 MB whatever the length; >= 60x real time.
"""

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]

from hoist_msgs_py import contract as c  # noqa: E402
from hoist_bags.bag_writer import write_run  # noqa: E402
from hoist_msgs_py.cdr import decode_joint_state  # noqa: E402
from hoist_msgs_py.channels import Y_K  # noqa: E402

NS = 1_000_000_000
#: Chunk size of the long bags (the recorder's chunks hold 0.1 s: about 140 kB).
CHUNK_BYTES = 140_000

_MEASURE = r"""
import resource, subprocess, sys, time
t0 = time.perf_counter()
proc = subprocess.run(sys.argv[1:], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                      text=True)
wall = time.perf_counter() - t0
use = resource.getrusage(resource.RUSAGE_CHILDREN)
print(wall, use.ru_maxrss, proc.returncode, use.ru_utime + use.ru_stime)
sys.stderr.write(proc.stderr[-2000:])
"""


def load_avg() -> str:
    return ', '.join(f'{x:.2f}' for x in os.getloadavg())


def base_run():
    try:
        from hoist_experiments.offline import run_offline
        from hoist_msgs_py.scenario import load_scenario
        return run_offline(load_scenario(), 'mdobc'), 'offline MDOBC run, default scenario'
    except Exception as err:  # noqa: BLE001 - fall back to the synthetic run
        print(f'(offline runner unavailable: {err})')
        from hoist_bags.synthetic import synthetic_run
        return synthetic_run(30_000, 'mdobc'), 'synthetic run'


def repeat_bag(base: Path, out: Path, seconds: float) -> dict:
    """Write ``out``: the base bag repeated back to back for ``seconds`` of sample time."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    mcap = next(base.glob('*.mcap'))
    with mcap.open('rb') as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        metadata = [(m.name, dict(m.metadata)) for m in reader.iter_metadata()]
        msgs = [(ch.id, m.log_time, m.data) for _, ch, m in reader.iter_messages()]
    cids = np.array([m[0] for m in msgs])
    log = np.array([m[1] for m in msgs], dtype=np.int64)
    topic_of = {cid: ch.topic for cid, ch in summary.channels.items()}
    meas = next(cid for cid, t in topic_of.items() if t.endswith(c.RIG_MEASUREMENT.name))
    n_samples = int(np.sum(cids == meas))
    period_ns = n_samples * int(round(c.SAMPLE_PERIOD_S * NS))
    groups = {}
    for cid in np.unique(cids).tolist():
        pos = np.flatnonzero(cids == cid)
        rows = np.frombuffer(b''.join(msgs[i][2] for i in pos), dtype=np.uint8)
        groups[cid] = (pos, rows.reshape(pos.size, -1))
    k_off = decode_joint_state(msgs[int(np.flatnonzero(cids == meas)[0])][2])[3] + 8 * Y_K
    stop_ns = int(round(seconds * NS))
    out.mkdir(parents=True)
    counts = {t: 0 for t in topic_of.values()}
    with (out / f'{out.name}.mcap').open('wb') as f:
        writer = Writer(f, chunk_size=CHUNK_BYTES, compression=CompressionType.NONE)
        writer.start(profile='ros2', library='hoist bench/long_session.py')
        sid = {s.id: writer.register_schema(s.name, s.encoding, s.data)
               for s in summary.schemas.values()}
        cid_new = {ch.id: writer.register_channel(ch.topic, ch.message_encoding,
                                                  sid[ch.schema_id], dict(ch.metadata))
                   for ch in summary.channels.values()}
        for name, data in metadata:
            writer.add_metadata(name, data)
        rep = 0
        while rep * period_ns < stop_ns:
            shift = rep * period_ns
            datas = [None] * len(msgs)
            for cid, (pos, rows) in groups.items():
                rows = rows.copy()
                stamp = (rows[:, 4:8].copy().view('<i4').ravel().astype(np.int64) * NS
                         + rows[:, 8:12].copy().view('<u4').ravel()) + shift
                rows[:, 4:8] = (stamp // NS).astype('<i4').view(np.uint8).reshape(-1, 4)
                rows[:, 8:12] = (stamp % NS).astype('<u4').view(np.uint8).reshape(-1, 4)
                if cid == meas:
                    k = rows[:, k_off:k_off + 8].copy().view('<f8').ravel() + rep * n_samples
                    rows[:, k_off:k_off + 8] = k.view(np.uint8).reshape(-1, 8)
                blob = rows.tobytes()
                size = rows.shape[1]
                for j, i in enumerate(pos.tolist()):
                    datas[i] = blob[j * size:(j + 1) * size]
            t_new = (log + shift).tolist()
            for i, (cid, t) in enumerate(zip(cids.tolist(), t_new)):
                if t >= stop_ns:
                    continue
                writer.add_message(cid_new[cid], t, datas[i], t)
                counts[topic_of[cid]] += 1
            rep += 1
        writer.finish()
    meta = yaml.safe_load((base / 'metadata.yaml').read_text())
    info = meta['rosbag2_bagfile_information']
    total = sum(counts.values())
    end = min(stop_ns, rep * period_ns) - int(round(c.SAMPLE_PERIOD_S * NS))
    info['duration']['nanoseconds'] = end
    info['message_count'] = total
    info['relative_file_paths'] = [f'{out.name}.mcap']
    info['files'] = [{'path': f'{out.name}.mcap', 'starting_time': info['starting_time'],
                      'duration': {'nanoseconds': end}, 'message_count': total}]
    for entry in info['topics_with_message_count']:
        entry['message_count'] = counts.get(entry['topic_metadata']['name'], 0)
    info['custom_data']['hoist.label'] = out.name
    (out / 'metadata.yaml').write_text(yaml.safe_dump(meta, sort_keys=False))
    return {'repetitions': rep, 'messages': total, 'period_s': period_ns / NS}


def measure(bag: Path, out: Path, figures: bool) -> dict:
    cmd = [sys.executable, '-m', 'hoist_experiments.analyze', str(bag), '--out', str(out),
           '--no-progress'] + ([] if figures else ['--no-figures'])
    load = load_avg()
    proc = subprocess.run([sys.executable, '-c', _MEASURE, *cmd], capture_output=True,
                          text=True)
    wall, rss_kb, rc, cpu = proc.stdout.split()
    if int(rc) != 0:
        raise RuntimeError(f'hoist-analyze failed: {proc.stderr}')
    return {'wall_s': float(wall), 'rss_mb': int(rss_kb) / 1024, 'cpu_s': float(cpu),
            'load': load, 'load_after': load_avg()}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--seconds', nargs='+', type=float, default=[30, 300, 3600])
    parser.add_argument('--dir', default='/tmp/hoist_long', help='where the bags go')
    parser.add_argument('--keep', action='store_true', help='keep the bags')
    parser.add_argument('--no-figures-only', action='store_true',
                        help='time only hoist-analyze --no-figures')
    args = parser.parse_args()
    work = Path(args.dir)
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    print(f'load average at start: {load_avg()} ({os.cpu_count()} cores)')
    t0 = time.perf_counter()
    record, what = base_run()
    write_run(work / 'base', record)
    print(f'base bag: {what}, {len(record.series[c.RIG_MEASUREMENT.name])} samples, made in '
          f'{time.perf_counter() - t0:.1f} s')
    base_out = work / 'out_base'
    measure(work / 'base', base_out, figures=False)
    base_metrics = next(iter(json.loads((base_out / 'metrics.json').read_text())
                             ['controllers'].values()))
    modes = [False] if args.no_figures_only else [False, True]
    for seconds in args.seconds:
        bag = work / f'long_{int(seconds)}s'
        t0 = time.perf_counter()
        made = repeat_bag(work / 'base', bag, seconds)
        size = sum(f.stat().st_size for f in bag.iterdir())
        print(f'\n{seconds:g} s bag: {made["repetitions"]} repetitions of '
              f'{made["period_s"]:g} s, {made["messages"]} messages, {size / 1e6:.0f} MB, '
              f'made in {time.perf_counter() - t0:.1f} s (load {load_avg()})')
        for figures in modes:
            out = work / f'out_{int(seconds)}s_{"fig" if figures else "nofig"}'
            m = measure(bag, out, figures)
            label = 'with figures' if figures else '--no-figures'
            print(f'  hoist-analyze {label:13s}: {m["wall_s"]:7.2f} s wall, '
                  f'{m["cpu_s"]:6.2f} s CPU, '
                  f'{seconds / m["wall_s"]:6.1f}x real time, peak RSS {m["rss_mb"]:6.0f} MB '
                  f'(load average before {m["load"]}; after {m["load_after"]})')
        got = next(iter(json.loads((out / 'metrics.json').read_text())['controllers'].values()))
        cycles = (out / 'cycles.csv').read_text().splitlines()[1:]
        same_peak = got['peak_n'] == base_metrics['peak_n']
        rel = abs(got['rmse_n'] - base_metrics['rmse_n']) / base_metrics['rmse_n']
        peaks = [float(line.split(',')[5]) for line in cycles]
        rmses = [float(line.split(',')[6]) for line in cycles]
        print(f'  session peak == base run peak: {same_peak}; session RMSE relative '
              f'difference to the base run {rel:.1e}; cycles {len(cycles)}, every cycle peak '
              f'== base peak: {all(p == base_metrics["peak_n"] for p in peaks)}, cycle RMSE '
              f'{min(rmses):.3f} .. {max(rmses):.3f} N (base {base_metrics["rmse_n"]:.3f}; '
              'cycle 1 holds two idle stretches, the last one none)')
        if not args.keep:
            shutil.rmtree(bag)
    if not args.keep:
        shutil.rmtree(work)
    return 0


if __name__ == '__main__':
    sys.exit(main())
