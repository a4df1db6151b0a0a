"""Each package's package.xml declares what its code imports (rosdep keys, ROS packages).

Every module of a package is parsed (imports inside functions included: a lazy import is still
a dependency); each top-level module name outside the standard library must map, through
:data:`ROSDEP_KEYS`, to an ``<exec_depend>`` or ``<depend>`` of that package's package.xml.
"""

import ast
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ('hoist_msgs_py', 'hoist_plant', 'hoist_observers', 'hoist_control')

#: Import name -> rosdep key (python3-* as rosdistro spells them) or ROS package name.
ROSDEP_KEYS = {
    'numpy': 'python3-numpy', 'scipy': 'python3-scipy', 'yaml': 'python3-yaml',
    'matplotlib': 'python3-matplotlib', 'numba': 'python3-numba', 'tqdm': 'python3-tqdm',
    # pip-only libraries: rosdistro's '<name>-pip' convention
    'rosbags': 'python3-rosbags-pip', 'mcap': 'python3-mcap-pip',
    'pandas': 'python3-pandas', 'dask': 'python3-dask-pip', 'optuna': 'python3-optuna-pip',
    'foxglove': 'python3-foxglove-sdk-pip',
    'lz4': 'python3-lz4', 'zstandard': 'python3-zstandard',
    # ROS packages: their own names
    'rclpy': 'rclpy', 'rcl_interfaces': 'rcl_interfaces', 'sensor_msgs': 'sensor_msgs',
    'std_msgs': 'std_msgs', 'std_srvs': 'std_srvs', 'rosgraph_msgs': 'rosgraph_msgs',
    'diagnostic_msgs': 'diagnostic_msgs', 'builtin_interfaces': 'builtin_interfaces',
    'lifecycle_msgs': 'lifecycle_msgs',
    'ament_index_python': 'ament_index_python',
    **{p: p for p in PACKAGES},
}


def imported_top_level(pkg: str) -> set:
    names = set()
    for path in (ROOT / pkg / pkg).rglob('*.py'):
        for node in ast.walk(ast.parse(path.read_text(encoding='utf-8'), str(path))):
            if isinstance(node, ast.Import):
                names.update(a.name.partition('.')[0] for a in node.names)
            elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
                names.add(node.module.partition('.')[0])
    return {n for n in names if n not in sys.stdlib_module_names and n not in ('__future__', pkg)}


def declared(pkg: str) -> set:
    root = ET.parse(ROOT / pkg / 'package.xml').getroot()
    assert root.findtext('name') == pkg
    return {e.text.strip() for tag in ('depend', 'exec_depend') for e in root.iter(tag)}


@pytest.mark.parametrize('pkg', PACKAGES)
def test_package_xml_declares_every_import(pkg):
    imports = imported_top_level(pkg)
    unmapped = sorted(n for n in imports if n not in ROSDEP_KEYS)
    assert not unmapped, f'{pkg} imports {unmapped}: add their rosdep keys to ROSDEP_KEYS'
    missing = sorted({ROSDEP_KEYS[n] for n in imports} - declared(pkg))
    assert not missing, f'{pkg}/package.xml misses <exec_depend> for {missing}'


def test_the_check_sees_a_lazy_import():
    # hoist_control imports matplotlib only inside functions (figures.py)
    assert 'matplotlib' in imported_top_level('hoist_control')
