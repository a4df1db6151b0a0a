"""Cold numba compile of the closed loop: the first offline run and the first batch run.

Each repetition is a fresh interpreter with a fresh, empty ``NUMBA_CACHE_DIR`` (as on CI, which
has no cache): it times the imports, the first ``run_offline`` on the ``short`` scenario (its
``meta['compile_s']``: compiling the loop and every kernel in it, before sample 0), the first
``run_rig_metrics`` after it (what compiling the batch adds), and a second call of each (run
time only), each in wall and in CPU seconds of the process (CPU time is less disturbed by a
loaded machine). Prints each repetition and the median, with the load average (the machine is
shared).

    .venv/bin/python bench/cold_compile.py [--repeat 3]
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile

CHILD = r"""
import json, time
out = {}


def timed(key, fn):
    w, c = time.perf_counter(), time.process_time()
    res = fn()
    out[key + '_s'] = time.perf_counter() - w
    out[key + '_cpu_s'] = time.process_time() - c
    return res


timed('import', lambda: __import__('hoist_experiments.batch')
      and __import__('hoist_experiments.offline'))
from hoist_msgs_py.scenario import load_scenario, packaged_scenario_path
from hoist_experiments.offline import run_offline
from hoist_experiments.batch import run_rig_metrics
scen = load_scenario(packaged_scenario_path('short.yaml'))
rec = timed('offline_first', lambda: run_offline(scen, 'mdobc'))
out['offline_compile_s'] = rec.meta['compile_s']
timed('batch_first', lambda: run_rig_metrics(scen, ['mdobc'], 0))
timed('offline_again', lambda: run_offline(scen, 'pi'))
timed('batch_again', lambda: run_rig_metrics(scen, ['pi'], 0))
print('COLD ' + json.dumps(out))
"""

KEYS = ('import_s', 'offline_first_s', 'offline_first_cpu_s', 'offline_compile_s',
        'batch_first_s', 'batch_first_cpu_s', 'offline_again_s', 'batch_again_s')


def main() -> None:
    """Run the repetitions and print them."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--repeat', type=int, default=3)
    args = parser.parse_args()
    rows = []
    print(' '.join(f'{k:>19s}' for k in KEYS) + '  load average (1 min)')
    for _ in range(args.repeat):
        with tempfile.TemporaryDirectory() as cache:
            env = dict(os.environ, NUMBA_CACHE_DIR=cache)
            proc = subprocess.run([sys.executable, '-c', CHILD], env=env, capture_output=True,
                                  text=True, check=True, cwd=tempfile.gettempdir())
        line = next(ln for ln in proc.stdout.splitlines() if ln.startswith('COLD '))
        row = json.loads(line[len('COLD '):])
        rows.append(row)
        print(' '.join(f'{row[k]:19.2f}' for k in KEYS) + f'  {os.getloadavg()[0]:.2f}')
    print(' '.join(f'{statistics.median(r[k] for r in rows):19.2f}' for k in KEYS)
          + '  (median)')


if __name__ == '__main__':
    main()
