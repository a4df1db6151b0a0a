"""The lock-step graph equals the offline run over the whole paper profile, all six controllers.

``tests/test_graph_lockstep.py`` checks the same on a 750-sample profile with more layouts;
this is the paper's 30 s profile (30 000 samples) composed, intra-process delivery on, the
default graph: every sample, every column of every recorded topic.
"""

import os

import pytest

from hoist_msgs_py.contract import RIG_MEASUREMENT
from test_graph_lockstep import assert_equal_offline


@pytest.mark.timeout(900)
def test_the_paper_profile_lockstep_equals_offline_for_every_controller(tmp_path,
                                                                        new_domain_id):
    from hoist_control.registry import CONTROLLERS
    from hoist_experiments.graph import GraphOptions, run_graph
    from hoist_experiments.offline import run_offline
    from hoist_msgs_py.scenario import load_scenario

    scenario = load_scenario()                  # the paper's rig and profile
    env = dict(os.environ, ROS_DOMAIN_ID=str(new_domain_id()),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    records, _ = run_graph(scenario, list(CONTROLLERS), tmp_path,
                           GraphOptions(progress=False, env=env, layout='composed'))
    for controller in CONTROLLERS:
        graph = records[controller]
        assert 'aborted' not in graph.meta, controller
        offline = run_offline(scenario, controller)
        assert len(offline.series[RIG_MEASUREMENT.name].stamps_ns) >= 30_000
        assert_equal_offline(graph, offline)
