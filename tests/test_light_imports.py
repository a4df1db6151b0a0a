"""The science cores import without rclpy; the bag analysis also runs without numba.

Each check runs in a fresh interpreter whose ``sys.meta_path`` starts with a finder that
refuses the blocked top-level packages (as on a machine without ROS, or without numba and the
control stack), so nothing already imported by the test session can hide a dependency. It
starts outside the repository, so the installed packages (their ``__init__`` included) are
imported, not the ament package directories of the repository root as namespace packages.
"""

import json
import subprocess
import tempfile
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FIXTURE = ROOT / 'bags' / 'fixtures' / 'tiny'

ROS = ('rclpy', 'rcl_interfaces', 'sensor_msgs', 'rosgraph_msgs', 'diagnostic_msgs',
       'std_msgs', 'std_srvs', 'builtin_interfaces', 'ament_index_python')
CONTROL_STACK = ('numba', 'scipy', 'hoist_observers', 'hoist_plant')

SCIENCE_CORES = (
    'hoist_msgs_py.contract', 'hoist_msgs_py.channels', 'hoist_msgs_py.cdr',
    'hoist_msgs_py.records', 'hoist_bags.run_record', 'hoist_bags.bag_reader',
    'hoist_bags.bag_writer', 'hoist_msgs_py.scenario', 'hoist_plant.profile',
    'hoist_plant.sensors', 'hoist_plant.rig', 'hoist_plant.safety', 'hoist_plant.udp_protocol',
    'hoist_observers.design_model', 'hoist_observers.tdo', 'hoist_observers.cdo',
    'hoist_control.registry', 'hoist_control.gains', 'hoist_control.controllers',
    'hoist_control.tuning', 'hoist_experiments.closed_loop', 'hoist_experiments.offline')
ANALYSIS = ('hoist_control.registry', 'hoist_experiments.metrics', 'hoist_experiments.results',
            'hoist_experiments.figures', 'hoist_experiments.analyze', 'hoist_experiments.session',
            'hoist_bags.bag_reader', 'hoist_bags.bag_stream', 'hoist_bags.mcap_chunks')

_BLOCKER = """
import sys
BLOCKED = set({blocked!r})


class Blocker:
    def find_spec(self, name, path=None, target=None):
        if name.partition('.')[0] in BLOCKED:
            raise ImportError(f'{{name}} is made unimportable by the test')
        return None


sys.meta_path.insert(0, Blocker())
"""


def _run(blocked, body, timeout=300, cwd=None):
    code = _BLOCKER.format(blocked=tuple(blocked)) + body
    return subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          timeout=timeout, cwd=cwd or tempfile.gettempdir())


def _import_all(blocked, modules):
    body = f"""
import importlib
for m in {tuple(modules)!r}:
    importlib.import_module(m)
for b in BLOCKED:
    assert b not in sys.modules, b
print('ok')
"""
    return _run(blocked, body)


def test_the_blocker_blocks():
    proc = _import_all(('numba',), ('hoist_observers.tdo',))
    assert proc.returncode != 0 and 'made unimportable by the test' in proc.stderr


def test_the_science_cores_import_without_rclpy():
    proc = _import_all(ROS, SCIENCE_CORES)
    assert proc.returncode == 0 and proc.stdout.strip() == 'ok', proc.stderr


def test_the_bag_analysis_imports_without_rclpy_numba_or_the_control_stack():
    proc = _import_all(ROS + CONTROL_STACK, ANALYSIS)
    assert proc.returncode == 0 and proc.stdout.strip() == 'ok', proc.stderr


def test_hoist_analyze_runs_without_rclpy_numba_or_the_control_stack(tmp_path):
    bags = [str(FIXTURE)]
    out = tmp_path / 'out'
    body = f"""
from hoist_experiments.analyze import main
status = main({bags!r} + ['--out', {str(out)!r}])
for b in BLOCKED:
    assert b not in sys.modules, b
sys.exit(status)
"""
    proc = _run(ROS + CONTROL_STACK, body)
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads((out / 'metrics.json').read_text())
    assert metrics['controllers'] and all(
        v['rmse_n'] is not None for v in metrics['controllers'].values())
    assert (out / 'table3.md').is_file() and any((out / 'figures').glob('*.png'))
    assert (out / 'cycles.csv').read_text().count('\n') == 2          # header and one cycle
    assert (out / 'figures' / 'cycle_trend.png').is_file()
