"""Two graph runners at once on one machine: each records its own graph and nothing else.

Two ``hoist-experiment --mode graph --layout processes`` runs (five node processes each, DDS
between them) start together with different seeds. Each leases its own domain
(:mod:`hoist_msgs_py.domains`); a graph that heard the other's nodes would record samples of
the other seed, or twice as many. Each bag must equal the offline run of its own seed on
every sample and column.
"""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hoist_msgs_py.contract import RIG_MEASUREMENT
from test_graph_lockstep import assert_equal_offline

SEEDS = (11, 12)


@pytest.mark.timeout(600)
def test_two_runners_at_once_record_only_their_own_samples(tmp_path):
    from hoist_bags.bag_reader import read_run
    from hoist_experiments.offline import run_offline
    from hoist_msgs_py.scenario import load_scenario, packaged_scenario_path

    short = packaged_scenario_path('short.yaml')
    env = {k: v for k, v in os.environ.items() if k != 'ROS_DOMAIN_ID'}
    exe = Path(sys.executable).parent / 'hoist-experiment'
    runs = {}
    for seed in SEEDS:
        out = tmp_path / f'seed{seed}'
        log = open(tmp_path / f'seed{seed}.log', 'w')
        runs[seed] = (out, subprocess.Popen(
            [str(exe), '--mode', 'graph', '--controllers', 'pi', '--layout', 'processes',
             '--scenario', short, '--seed', str(seed), '--out', str(out)],
            stdout=log, stderr=subprocess.STDOUT, env=env, cwd=tmp_path))
        log.close()
    for seed, (_, proc) in runs.items():
        try:
            proc.wait(480)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    logs = {s: (tmp_path / f'seed{s}.log').read_text(errors='replace')[-3000:] for s in SEEDS}
    assert all(p.returncode == 0 for _, p in runs.values()), logs
    scenario = load_scenario(short)
    measured = []
    for seed, (out, _) in runs.items():
        graph = read_run(out / 'bags' / 'pi')
        assert_equal_offline(graph, run_offline(scenario, 'pi', seed=seed))
        measured.append(graph.series[RIG_MEASUREMENT.name].values)
    # the seeds make the two graphs' samples differ, so a sample heard across would show
    assert measured[0].shape == measured[1].shape and not np.array_equal(*measured)
