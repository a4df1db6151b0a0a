"""Wall time of a small hoist-tune run on the embedded LocalCluster.

Runs ``hoist-tune --controller C --train-rigs N --test-rigs M --trials T`` into a temporary
directory and prints the wall time, the seconds per trial, the real-time factor (simulated
seconds of every trial and the test runs over wall seconds) and the load average.

    .venv/bin/python bench/tune.py [--controller mdobc] [--train-rigs 4] [--test-rigs 4]
                                   [--trials 8] [--workers 2]
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--controller', default='mdobc')
    parser.add_argument('--train-rigs', type=int, default=4)
    parser.add_argument('--test-rigs', type=int, default=4)
    parser.add_argument('--trials', type=int, default=8)
    parser.add_argument('--workers', type=int, default=2)
    args = parser.parse_args()
    bindir = Path(sys.executable).parent
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        subprocess.run([str(bindir / 'hoist-tune'), '--controller', args.controller,
                        '--train-rigs', str(args.train_rigs), '--test-rigs',
                        str(args.test_rigs), '--trials', str(args.trials), '--out', tmp,
                        '--workers', str(args.workers)], check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        wall = time.perf_counter() - t0
        rep = json.loads((Path(tmp) / 'tuning.json').read_text())
    print(f'hoist-tune {args.controller}: {args.trials} trials x {args.train_rigs} training '
          f'rigs + 2 x {args.test_rigs} test rigs in {wall:.1f} s wall '
          f'({wall / args.trials:.1f} s per trial, {rep["sim_s"] / wall:.0f}x real time); '
          'load average %.2f, %.2f, %.2f' % os.getloadavg())


if __name__ == '__main__':
    main()
