"""SLOW (~1.5 min): what a rig computer installs runs the graph without the lab's tools.

A fresh venv gets ``requirements-rig.txt`` and the node packages (:data:`layers.NODE_PACKAGES`)
only, as a rig computer would install them. It has no dask, optuna, pandas, matplotlib, tqdm or
foxglove, and the five nodes of the README's by-hand commands, started from it, record a
complete run of the short profile.
"""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from layers import NODE_PACKAGES

REPO = Path(__file__).resolve().parents[1]
LAB_TOOLS = ('dask', 'distributed', 'optuna', 'pandas', 'pyarrow', 'matplotlib', 'tqdm',
             'foxglove', 'hoist_experiments')


def _pip(python: Path, *args: str) -> None:
    proc = subprocess.run([str(python), '-m', 'pip', 'install', '--quiet',
                           '--disable-pip-version-check', *args],
                          capture_output=True, text=True, timeout=600, cwd=REPO)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]


@pytest.fixture(scope='module')
def rig_venv(tmp_path_factory):
    """A venv with the node packages and their pinned dependencies only."""
    venv = tmp_path_factory.mktemp('rig_venv')
    subprocess.run([sys.executable, '-m', 'venv', str(venv)], check=True, timeout=120)
    python = venv / 'bin' / 'python'
    _pip(python, '-r', str(REPO / 'requirements-rig.txt'))
    # from copies: an in-tree build would leave build/ directories in the checkout
    src = tmp_path_factory.mktemp('rig_src')
    for p in NODE_PACKAGES:
        shutil.copytree(REPO / p, src / p, ignore=shutil.ignore_patterns(
            'build', '*.egg-info', '__pycache__', 'test'))
    _pip(python, *(str(src / p) for p in NODE_PACKAGES))
    return venv


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_the_node_packages_install_without_the_lab_tools(rig_venv, tmp_path):
    code = ('import importlib.util, json\n'
            f'print(json.dumps({{m: importlib.util.find_spec(m) is not None '
            f'for m in {LAB_TOOLS + NODE_PACKAGES!r}}}))\n')
    proc = subprocess.run([str(rig_venv / 'bin' / 'python'), '-c', code], cwd=tmp_path,
                          capture_output=True, text=True, timeout=60, check=True)
    import json
    found = json.loads(proc.stdout)
    assert [m for m in LAB_TOOLS if found[m]] == []
    assert all(found[p] for p in NODE_PACKAGES), found


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_the_readme_by_hand_graph_runs_from_the_rig_venv(rig_venv, procs, tmp_path):
    """The five commands of the README (Each node runs on its own), their parameter files,
    the short profile; the rig exits at its end, and the bag holds every sample."""
    from hoist_bags.bag_reader import read_run
    from hoist_experiments.graph_params import LOCKSTEP_WATCHDOG_S
    from hoist_msgs_py import contract as c
    from hoist_msgs_py.scenario import packaged_scenario_path

    short = packaged_scenario_path('short.yaml')
    bin_dir = rig_venv / 'bin'
    ns = ['-r', '__ns:=/hoist']
    bag = tmp_path / 'bag'
    procs.env = {**procs.env, 'PATH': f'{bin_dir}{os.pathsep}{procs.env.get("PATH", "")}'}
    started = {
        'tdo': procs.start(str(bin_dir / 'tdo'), *ns, '--params-file',
                           str(REPO / 'hoist_observers/config/tdo.yaml')),
        'cdo': procs.start(str(bin_dir / 'cdo'), *ns, '--params-file',
                           str(REPO / 'hoist_observers/config/cdo.yaml')),
        'controller': procs.start(str(bin_dir / 'controller'), *ns, '--params-file',
                                  str(REPO / 'hoist_control/config/controller.yaml'),
                                  '-p', 'controller:=mdobc'),
        'recorder': procs.start(str(bin_dir / 'recorder'), *ns, '-p', f'output:={bag}'),
    }
    rig = procs.start(str(bin_dir / 'rig_sim'), *ns, '--params-file',
                      str(REPO / 'hoist_plant/config/rig_sim.yaml'),
                      '-p', f'scenario:={short}', '-p', 'exit_at_end:=true',
                      '-p', 'exit_on_fault:=true',
                      # lock-step on a busy machine: the graph runner's watchdog, not 20 ms
                      '-p', f'command_timeout_s:={LOCKSTEP_WATCHDOG_S}')
    try:
        code = rig.wait(300)
    except subprocess.TimeoutExpired:
        code = None
    dead = {n: procs.output(p)[-1500:] for n, p in started.items() if p.poll() is not None}
    assert code == 0 and not dead, (code, procs.output(rig)[-2000:], dead)
    procs.stop_all()
    assert started['recorder'].returncode == 0, procs.output(started['recorder'])[-2000:]
    run = read_run(bag)
    stamps = run.series[c.RIG_MEASUREMENT.name].stamps_ns
    assert len(stamps) > 1000
    assert (stamps == np.arange(len(stamps)) * round(c.SAMPLE_PERIOD_S * 1e9)).all()
    for topic in (c.TDO_ESTIMATE, c.CDO_ESTIMATE, c.VALVE_COMMAND, c.RIG_APPLIED):
        assert (run.series[topic.name].stamps_ns == stamps).all(), topic.name
