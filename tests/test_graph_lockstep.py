"""The lock-step graph (five real node processes) computes what the offline runner computes."""

import numpy as np
import pytest

from hoist_msgs_py import contract
from hoist_msgs_py.contract import RIG_APPLIED, RECORD_TOPICS


@pytest.fixture(scope='module')
def graph_run(tmp_path_factory, tiny_overrides, new_domain_id):
    """One lock-step graph run (rig, tdo, cdo, controller, recorder) on 750 samples of each of
    the six controllers."""
    import os

    from hoist_control.graph import run_graph
    from hoist_control.registry import CONTROLLERS
    from hoist_plant.scenario import load_scenario

    out = tmp_path_factory.mktemp('graph')
    scenario = load_scenario(overrides=tiny_overrides)
    env = dict(os.environ, ROS_DOMAIN_ID=str(new_domain_id()),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    records, wall = run_graph(scenario, list(CONTROLLERS), out, progress=False, env=env)
    return scenario, out, records, wall


@pytest.mark.parametrize('controller', ['none', 'pi', 'bc', 'tdo_bc', 'cdo_bc', 'mdobc'])
def test_graph_equals_offline_on_every_sample_and_column(graph_run, controller):
    from hoist_control.metrics import compute_metrics
    from hoist_control.offline import run_offline

    scenario, _, records, wall = graph_run
    graph = records[controller]
    offline = run_offline(scenario, controller)
    mg, mo = compute_metrics(graph), compute_metrics(offline)
    assert mg.steps == mo.steps == 750
    for key in ('peak_n', 'rmse_n', 'sim_s'):
        a, b = getattr(mg, key), getattr(mo, key)
        assert abs(a - b) <= 1e-9 * max(abs(b), 1e-300), (key, a, b)
    # Stronger: every recorded sample equals the offline one.
    for topic in RECORD_TOPICS:
        g, o = graph.series[topic.name], offline.series[topic.name]
        assert np.array_equal(g.stamps_ns, o.stamps_ns), topic.name
        cols = slice(0, 2) if topic is RIG_APPLIED else slice(None)
        assert np.array_equal(g.values[:, cols], o.values[:, cols]), topic.name
    assert wall[controller] > 0
    assert 'aborted' not in graph.meta


def test_bag_opens_with_anyreader_and_holds_every_contract_topic(graph_run):
    from rosbags.highlevel import AnyReader

    _, out, _, _ = graph_run
    bag = out / 'bags' / 'mdobc'
    resolved = contract.topics_by_name('/hoist')
    with AnyReader([bag]) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        counts = {}
        for conn, _, _ in reader.messages():
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
    for name, topic in resolved.items():
        assert types.get(name) == topic.msg_type, (name, types.get(name))
        assert counts.get(name, 0) > 0, name
    for topic in RECORD_TOPICS:
        assert counts[resolved_name(topic)] == 750, topic.name


def resolved_name(topic):
    return '/hoist/' + topic.name


def _raw_by_topic(bag):
    from rosbags.highlevel import AnyReader

    out = {}
    with AnyReader([bag]) as reader:
        for conn, _, raw in reader.messages():
            out.setdefault(conn.topic, []).append(bytes(raw))
    return out


def test_same_scenario_and_seed_give_byte_identical_bags(graph_run, tmp_path_factory,
                                                         new_domain_id):
    """A second lock-step run: every channel record and /clock byte for byte as the first.

    /diagnostics carries wall-clock facts (latency statistics, steps/s) and is the one
    recorded topic that differs (docs/timing.md, docs/bags.md).
    """
    import os

    from hoist_control.graph import run_graph

    scenario, out1, _, _ = graph_run
    out2 = tmp_path_factory.mktemp('graph_again')
    env = dict(os.environ, ROS_DOMAIN_ID=str(new_domain_id()),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    records, _ = run_graph(scenario, ['mdobc'], out2, progress=False, env=env)
    assert 'aborted' not in records['mdobc'].meta
    a, b = _raw_by_topic(out1 / 'bags' / 'mdobc'), _raw_by_topic(out2 / 'bags' / 'mdobc')
    compared = [resolved_name(t) for t in RECORD_TOPICS] + [contract.CLOCK.name]
    for name in compared:
        assert len(a[name]) == len(b[name]) > 0, name
        same = [x == y for x, y in zip(a[name], b[name])]
        assert all(same), f'{name}: message {same.index(False)} differs'
    assert resolved_name(RIG_APPLIED) in compared


def test_graph_bag_carries_the_scenario_for_hoist_analyze(graph_run):
    import json

    import yaml

    from hoist_control.analyze import SCENARIO_KEY, scenario_of
    from hoist_control.graph import SCENARIO_METADATA_KEY

    scenario, out, records, _ = graph_run
    assert SCENARIO_METADATA_KEY == SCENARIO_KEY
    meta = yaml.safe_load((out / 'bags' / 'mdobc' / 'metadata.yaml').read_text())
    custom = meta['rosbag2_bagfile_information']['custom_data']
    expected = json.loads(json.dumps(scenario.to_dict()))
    assert json.loads(custom[SCENARIO_KEY]) == expected
    assert scenario_of(records) == expected          # what hoist-analyze writes
    assert expected['profile']['hoist_height_m'] == 0.1   # the tiny profile, not a name only


def test_the_rig_starts_only_once_the_recorder_matched_every_recorded_topic(graph_run):
    """The runner releases the rig (rig/start) after the recorder's /diagnostics showed a
    publisher on every sample topic and /clock; the rig's log shows the release first."""
    _, out, _, _ = graph_run
    from hoist_control.registry import CONTROLLERS
    for name in CONTROLLERS:
        log = (out / 'logs' / name / 'rig.log').read_text()
        assert 'rig/start: released' in log, log[-2000:]
        assert log.index('rig/start: released') < log.index('running lockstep'), log[-2000:]
