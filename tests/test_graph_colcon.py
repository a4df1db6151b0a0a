"""SLOW (~30 s): colcon builds the workspace; every executable starts from the ament index.

This is what ``ros2 run <package> <executable>`` does on a ROS install: find
``<prefix>/lib/<package>/<executable>`` through the ament index and run it. ros2cli is not
available here, so the test uses ``ament_index_python`` (what ros2cli uses) directly.
"""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from layers import NODE_PACKAGES as PACKAGES

REPO = Path(__file__).resolve().parents[1]
EXECUTABLES = (('hoist_plant', 'rig_sim', 'rig'), ('hoist_observers', 'tdo', 'tdo'),
               ('hoist_observers', 'cdo', 'cdo'), ('hoist_control', 'controller', 'controller'),
               ('hoist_bags', 'recorder', 'recorder'))


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_colcon_build_and_start_each_executable_from_the_ament_index(
        tmp_path, procs, make_probe, monkeypatch):
    colcon = Path(sys.executable).parent / 'colcon'
    build = subprocess.run(
        [str(colcon), 'build', '--base-paths', *(str(REPO / p) for p in PACKAGES)],
        cwd=tmp_path, capture_output=True, text=True, timeout=90)
    assert build.returncode == 0, build.stdout[-3000:] + build.stderr[-3000:]
    install = tmp_path / 'install'
    prefixes = [str(install / p) for p in PACKAGES]
    site = [str(install / p / 'lib' / f'python{sys.version_info[0]}.{sys.version_info[1]}'
                / 'site-packages') for p in PACKAGES]
    monkeypatch.setenv('AMENT_PREFIX_PATH', os.pathsep.join(prefixes))
    procs.env['AMENT_PREFIX_PATH'] = os.pathsep.join(prefixes)
    procs.env['PYTHONPATH'] = os.pathsep.join(site)

    from ament_index_python.packages import get_packages_with_prefixes

    from hoist_experiments.graph_processes import find_executable
    found = get_packages_with_prefixes()
    for pkg in PACKAGES:
        assert found.get(pkg) == str(install / pkg), (pkg, found.get(pkg))
    started = {}
    for pkg, exe, node in EXECUTABLES:
        path = find_executable(pkg, exe, prefer='ament')
        assert path == str(install / pkg / 'lib' / pkg / exe)
        args = ['-r', '__ns:=/hoist']
        if exe == 'recorder':
            args += ['-p', f'output:={tmp_path / "bag"}']
        started[node] = procs.start(path, *args, name=exe)

    probe = make_probe('colcon_probe')

    def all_up():
        names = {n for n, ns in probe.node.get_node_names_and_namespaces() if ns == '/hoist'}
        return set(started) <= names

    ok = probe.spin_until(all_up, 60)
    dead = {n: procs.output(p)[-2000:] for n, p in started.items() if p.poll() is not None}
    assert ok and not dead, dead
    # With that environment the packages import from the install space, not the sources.
    where = subprocess.run([sys.executable, '-c', 'import hoist_plant, hoist_control; '
                            'print(hoist_plant.__file__); print(hoist_control.__file__)'],
                           env=procs.env, capture_output=True, text=True, check=True)
    assert all(line.startswith(str(install)) for line in where.stdout.split()), where.stdout
