"""The lock-step graph computes what the offline runner computes, on a 750-sample profile.

The six controllers run composed (tdo, cdo, controller, rig and recorder in one
``hoist_container`` process on one executor, the default layout). The same over the paper's
whole profile, with intra-process delivery off and as node processes too, bag against bag, is
``tests/test_full_length.py``.
"""

import time

import numpy as np
import pytest

from hoist_msgs_py import contract
from hoist_msgs_py.contract import RECORD_TOPICS


@pytest.fixture(scope='module')
def graph_run(tmp_path_factory, tiny_overrides, new_domain_id):
    """One composed lock-step graph run (rig, tdo, cdo, controller, recorder in one process) on
    750 samples of each of the six controllers."""
    import os

    from hoist_experiments.graph import GraphOptions, run_graph
    from hoist_control.registry import CONTROLLERS
    from hoist_msgs_py.scenario import load_scenario

    out = tmp_path_factory.mktemp('graph')
    scenario = load_scenario(overrides=tiny_overrides)
    env = dict(os.environ, ROS_DOMAIN_ID=str(new_domain_id()),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    records, wall = run_graph(scenario, list(CONTROLLERS), out,
                              GraphOptions(progress=False, env=env, layout='composed'))
    return scenario, out, records, wall


@pytest.mark.parametrize('controller', ['none', 'pi', 'bc', 'tdo_bc', 'cdo_bc', 'mdobc'])
def test_graph_equals_offline_on_every_sample_and_column(graph_run, controller):
    from hoist_experiments.metrics import compute_metrics
    from hoist_experiments.offline import run_offline

    scenario, _, records, wall = graph_run
    graph = records[controller]
    assert graph.meta['layout'] == 'composed'
    assert graph.meta['graph']['processes'] == {'container': ['recorder', 'tdo', 'cdo',
                                                              'controller', 'rig']}
    offline = run_offline(scenario, controller)
    mg, mo = compute_metrics(graph), compute_metrics(offline)
    assert mg.steps == mo.steps == 750
    for key in ('peak_n', 'rmse_n', 'sim_s'):
        a, b = getattr(mg, key), getattr(mo, key)
        assert abs(a - b) <= 1e-9 * max(abs(b), 1e-300), (key, a, b)
    assert_equal_offline(graph, offline)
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


def assert_equal_offline(graph, offline):
    """Every sample, every column of every recorded topic equals the offline run (NaN == NaN:
    the applied record's latency is NaN in lock-step, as offline)."""
    for topic in RECORD_TOPICS:
        g, o = graph.series[topic.name], offline.series[topic.name]
        assert np.array_equal(g.stamps_ns, o.stamps_ns), topic.name
        assert g.values.shape == o.values.shape, topic.name
        assert np.array_equal(g.values, o.values, equal_nan=True), topic.name


def resolved_name(topic):
    return '/hoist/' + topic.name


def bag_messages(bag):
    """Return ``{topic: [(log time, bytes), ...]}`` in the bag's order."""
    from rosbags.highlevel import AnyReader

    out = {}
    with AnyReader([bag]) as reader:
        for conn, t, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t, bytes(raw)))
    return out


def test_graph_bag_carries_the_scenario_for_hoist_analyze(graph_run):
    import json

    import yaml

    from hoist_experiments.analyze import SCENARIO_KEY, scenario_of
    from hoist_msgs_py.contract import SCENARIO_METADATA_KEY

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
        log = (out / 'logs' / name / 'container.log').read_text()
        assert 'rig/start: released' in log, log[-2000:]
        assert log.index('rig/start: released') < log.index('running lockstep'), log[-2000:]


class _TopicCounter:
    """Every contract topic of a namespace counted by a node of this (another) process."""

    def __init__(self, domain_id, namespace='/hoist'):
        import threading

        import rclpy
        from rclpy.context import Context
        from rclpy.experimental import EventsExecutor

        from hoist_bags.recorder_node import message_class
        from hoist_msgs_py.ros_qos import qos_profile

        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id,
                   signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        self.node = rclpy.create_node('outside_counter', namespace=namespace,
                                      context=self.context)
        self.counts = {}
        for name, topic in contract.topics_by_name(namespace).items():
            self.counts[name] = 0
            self.node.create_subscription(message_class(topic.msg_type), name,
                                          self._counter(name), qos_profile(topic.qos, 10000),
                                          raw=True)
        self.ex = EventsExecutor(context=self.context)
        self.ex.add_node(self.node)
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _counter(self, name):
        def count(_):
            self.counts[name] += 1
        return count

    def _spin(self):
        from rclpy.task import Future
        never = Future()
        while not self._stop.is_set():
            self.ex.spin_until_future_complete(never, timeout_sec=0.05)

    def close(self, linger_s=1.0):
        import rclpy
        time.sleep(linger_s)            # the last messages on their way
        self._stop.set()
        self.thread.join(10)
        self.ex.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def test_a_reader_in_another_process_gets_every_message_with_intra_process_on(
        tmp_path, tiny_scenario, new_domain_id):
    """A composed lock-step run with intra-process delivery on, and a node of this process
    subscribed to every contract topic: it counts every message of every topic the bag holds
    (the container sends over DDS what a reader elsewhere needs). The rig waits for one more
    measurement subscriber than the graph has, this counter."""
    import os

    from hoist_experiments.graph import GraphOptions, run_one

    domain = new_domain_id()
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    counter = _TopicCounter(domain)
    try:
        run_one('mdobc', tiny_scenario, tmp_path, GraphOptions(
            env=env, progress=False,
            rig_overrides={'start.measurement_subscribers': 5, 'start.settle_s': 1.0}))
    finally:
        counter.close()
    bag = bag_messages(tmp_path / 'bags' / 'mdobc')
    clock, diagnostics = contract.CLOCK.name, contract.DIAGNOSTICS.name
    for name, msgs in bag.items():
        if name not in (clock, diagnostics):
            assert counter.counts[name] == len(msgs) > 0, name
    # /clock is best effort: a loaded reader may lose some, none comes twice. Statuses go out
    # before the counter has matched, and the bag leaves out the recorder's own.
    assert 0 < counter.counts[clock] <= len(bag[clock])
    assert counter.counts[diagnostics] > 0
    for topic in RECORD_TOPICS:
        assert counter.counts[resolved_name(topic)] == 750, topic.name
