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

from layers import NODE_PACKAGES, PACKAGES

ROOT = Path(__file__).resolve().parents[1]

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


#: (package, import) -> what needs it: imported only inside ``try: ... except ImportError``
#: with a clear refusal, so that the package works without it and does not declare it.
OPTIONAL = {('hoist_bags', 'foxglove'): "the live view (live_view, the recorder's port)"}
#: What a rig computer must not get by installing the node packages.
LAB_ONLY = ('python3-dask-pip', 'python3-optuna-pip', 'python3-pandas', 'python3-pyarrow-pip',
            'python3-matplotlib', 'python3-tqdm', 'python3-foxglove-sdk-pip')


def _names(node: ast.AST) -> set:
    if isinstance(node, ast.Import):
        return {a.name.partition('.')[0] for a in node.names}
    if isinstance(node, ast.ImportFrom) and not node.level and node.module:
        return {node.module.partition('.')[0]}
    return set()


def _guarded(tree: ast.AST) -> set:
    """Return the top-level names imported in a ``try`` whose handlers catch ImportError."""
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Try) and any(
                isinstance(h.type, ast.Name) and h.type.id in ('ImportError',
                                                               'ModuleNotFoundError')
                for h in node.handlers):
            for stmt in node.body:
                out |= _names(stmt)
    return out


def imported_top_level(pkg: str, optional: bool = False) -> set:
    """Return the non-standard top-level names ``pkg`` imports (``optional``: only those
    imported under an ImportError guard, and nowhere else)."""
    names, guarded = set(), set()
    for path in (ROOT / pkg / pkg).rglob('*.py'):
        tree = ast.parse(path.read_text(encoding='utf-8'), str(path))
        found = set().union(*(_names(n) for n in ast.walk(tree)))
        guard = _guarded(tree)
        names |= found - guard if not optional else found
        guarded |= guard
    if optional:
        names = guarded - imported_top_level(pkg)
    return {n for n in names if n not in sys.stdlib_module_names and n not in ('__future__', pkg)}


def declared(pkg: str) -> set:
    root = ET.parse(ROOT / pkg / 'package.xml').getroot()
    assert root.findtext('name') == pkg
    return {e.text.strip() for tag in ('depend', 'exec_depend') for e in root.iter(tag)}


@pytest.mark.parametrize('pkg', PACKAGES)
def test_package_xml_declares_every_import(pkg):
    imports = imported_top_level(pkg) | {
        n for n in imported_top_level(pkg, optional=True) if (pkg, n) not in OPTIONAL}
    unmapped = sorted(n for n in imports if n not in ROSDEP_KEYS)
    assert not unmapped, f'{pkg} imports {unmapped}: add their rosdep keys to ROSDEP_KEYS'
    missing = sorted({ROSDEP_KEYS[n] for n in imports} - declared(pkg))
    assert not missing, f'{pkg}/package.xml misses <exec_depend> for {missing}'


def test_the_check_sees_a_lazy_import_and_an_optional_one():
    # hoist_experiments imports matplotlib only inside functions (figures.py)
    assert 'matplotlib' in imported_top_level('hoist_experiments')
    assert {n for p, n in OPTIONAL if p == 'hoist_bags'} == imported_top_level(
        'hoist_bags', optional=True)


@pytest.mark.parametrize('pkg', NODE_PACKAGES)
def test_a_node_package_depends_on_no_lab_tool(pkg):
    """What runs at the rig installs without the lab's tools, directly or through another."""
    seen, todo = set(), [pkg]
    while todo:
        p = todo.pop()
        if p in seen:
            continue
        seen.add(p)
        deps = declared(p)
        lab = sorted(d for d in deps if d in LAB_ONLY)
        assert not lab, f'{pkg} (through {p}) depends on {lab}'
        todo += [d for d in deps if d in PACKAGES]
    assert pkg in seen
