"""Throughput of hoist-sweep on the embedded LocalCluster, and the warm hoist-experiment.

Runs ``hoist-sweep --rigs N --controllers all`` (default 200 rigs x 6 controllers) into a
fresh temporary directory, timed from the command's start (cluster start-up and worker imports
included) to its end, and prints the aggregate real-time factor (simulated seconds of all
controllers over wall seconds; targets >= 300x, stretch 600x; 200 x 6 in under 2 min), then
times a second ``hoist-experiment --mode offline --controllers mdobc`` (numba's disk cache
warm; target <= 2 s). The load average is printed beside every figure: the machine is shared.

    .venv/bin/python bench/sweep.py [--rigs N] [--workers N] [--batch B] [--seed S]
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def load() -> str:
    """Return the 1, 5 and 15 min load averages as text."""
    return 'load average %.2f, %.2f, %.2f' % os.getloadavg()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--rigs', type=int, default=200)
    parser.add_argument('--workers', type=int, default=2)
    parser.add_argument('--batch', type=int, default=4)
    parser.add_argument('--seed', type=int, default=12345)
    args = parser.parse_args()
    bindir = Path(sys.executable).parent
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / 'sweep'
        print(f'before: {load()}', flush=True)
        t0 = time.perf_counter()
        subprocess.run([str(bindir / 'hoist-sweep'), '--rigs', str(args.rigs),
                        '--controllers', 'all', '--seed', str(args.seed), '--out', str(out),
                        '--workers', str(args.workers), '--batch', str(args.batch),
                        '--no-figures'], check=True, stdout=subprocess.DEVNULL)
        wall = time.perf_counter() - t0
        s = json.loads((out / 'summary.json').read_text())
        print(f'hoist-sweep {args.rigs} rigs x {len(s["controllers"])} controllers, '
              f'{args.workers} workers: {s["sim_s"]:.0f} s simulated in {wall:.1f} s wall '
              f'(command) = {s["sim_s"] / wall:.0f}x real time; inside run_sweep '
              f'{s["this_run"]["realtime_factor"]:.0f}x; {load()}', flush=True)
        exp = Path(tmp) / 'exp'
        cmd = [str(bindir / 'hoist-experiment'), '--mode', 'offline', '--controllers',
               'mdobc', '--out', str(exp)]
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        for _ in range(3):
            t0 = time.perf_counter()
            subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL,
                           stderr=subprocess.DEVNULL)
            print(f'warm hoist-experiment --mode offline --controllers mdobc: '
                  f'{time.perf_counter() - t0:.2f} s wall; {load()}', flush=True)


if __name__ == '__main__':
    main()
