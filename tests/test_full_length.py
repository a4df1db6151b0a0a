"""The lock-step graph over the whole paper profile, all six controllers, three ways.

The paper's 30 s profile (30 000 samples) runs composed with intra-process delivery on (the
default graph), composed with it off (every message through Fast DDS), and as five node
processes (``hoist-experiment --layout processes``, what a user types). The first equals the
offline run on every sample and column of every record; the other two recorded the same bags:
every message (topic, log time, bytes), /diagnostics aside, which carries wall-clock facts.
``tests/test_graph_lockstep.py`` checks more of the graph on a 750-sample profile.

The runs with intra-process delivery off and as processes go on in processes of their own
(``hoist-experiment``, what a user types) while the default one runs here: lock-step is
exact whatever the load, and the three use both CPUs.
"""

import os
import subprocess
import sys
import time

import pytest

from hoist_msgs_py import contract
from hoist_msgs_py.contract import RECORD_TOPICS, RIG_MEASUREMENT
from test_graph_lockstep import bag_messages, assert_equal_offline, resolved_name

#: Bound of each run's wait, s: the three take about five minutes on a quiet 2-core machine.
RUN_TIMEOUT_S = 1200


@pytest.fixture(scope='module')
def paper_runs(tmp_path_factory, new_domain_id):
    """Return ``(scenario, records of the run with intra-process on, {way: output dir})``."""
    from hoist_control.registry import CONTROLLERS
    from hoist_experiments.graph import GraphOptions, run_graph
    from hoist_msgs_py.scenario import load_scenario

    def env():
        return dict(os.environ, ROS_DOMAIN_ID=str(new_domain_id()),
                    ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')

    scenario = load_scenario()                  # the paper's rig and profile
    out = {way: tmp_path_factory.mktemp(f'full_{way}') for way in ('on', 'off', 'processes')}
    flags = {'off': ['--intra-process', 'off'], 'processes': ['--layout', 'processes']}
    lanes = {}
    try:
        for way, extra in flags.items():
            with open(out[way] / 'hoist-experiment.log', 'wb') as fh:
                lanes[way] = subprocess.Popen(
                    [sys.executable, '-m', 'hoist_experiments.experiment', '--mode', 'graph',
                     '--controllers', 'all', '--no-figures', '--out', str(out[way])] + extra,
                    env=env(), stdout=fh, stderr=subprocess.STDOUT)
        records, _ = run_graph(scenario, list(CONTROLLERS), out['on'],
                               GraphOptions(progress=False, env=env(), layout='composed'))
        t_end = time.monotonic() + RUN_TIMEOUT_S
        codes = {way: lane.wait(timeout=max(1.0, t_end - time.monotonic()))
                 for way, lane in lanes.items()}
    finally:
        for lane in lanes.values():
            if lane.poll() is None:
                lane.terminate()
                try:
                    lane.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    lane.kill()
    for way, rc in codes.items():
        assert rc == 0, (way, (out[way] / 'hoist-experiment.log').read_text()[-3000:])
    return scenario, records, out


@pytest.mark.timeout(RUN_TIMEOUT_S + 300)
def test_the_paper_profile_lockstep_equals_offline_for_every_controller(paper_runs):
    from hoist_control.registry import CONTROLLERS
    from hoist_experiments.offline import run_offline

    scenario, records, _ = paper_runs
    for controller in CONTROLLERS:
        graph = records[controller]
        assert 'aborted' not in graph.meta, controller
        offline = run_offline(scenario, controller)
        assert len(offline.series[RIG_MEASUREMENT.name].stamps_ns) >= 30_000
        assert_equal_offline(graph, offline)


def _assert_same_bags(out_a, out_b, topics=None):
    from hoist_control.registry import CONTROLLERS

    for controller in CONTROLLERS:
        a = bag_messages(out_a / 'bags' / controller)
        b = bag_messages(out_b / 'bags' / controller)
        assert len(a[resolved_name(RIG_MEASUREMENT)]) >= 30_000, controller
        for name in topics or sorted(set(a) | set(b)):
            if name != contract.DIAGNOSTICS.name:
                assert a.get(name) == b.get(name), (controller, name)


def test_intra_process_off_records_the_same_bags(paper_runs):
    _, _, out = paper_runs
    _assert_same_bags(out['on'], out['off'])


def test_the_processes_layout_records_the_same_bags(paper_runs):
    """Every channel record and /clock; each node's process ended with 0."""
    import json

    _, _, out = paper_runs
    _assert_same_bags(out['on'], out['processes'],
                      [resolved_name(t) for t in RECORD_TOPICS] + [contract.CLOCK.name])
    doc = json.loads((out['processes'] / 'metrics.json').read_text())
    assert {c['layout'] for c in doc['controllers'].values()} == {'processes'}
