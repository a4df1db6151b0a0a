"""The lock-step graph computes what the offline runner computes, in both layouts.

The six controllers run composed (tdo, cdo, controller, rig and recorder in one
``hoist_container`` process on one executor: the default layout, and fast enough for CI); one
controller runs again as five node processes, and its bag must hold the same messages (topic,
log time, bytes) as the composed one, /diagnostics aside.
"""

import time

import numpy as np
import pytest

from hoist_msgs_py import contract
from hoist_msgs_py.contract import RIG_APPLIED, RECORD_TOPICS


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


def _messages(bag):
    """Return ``{topic: [(log time, bytes), ...]}`` in the bag's order."""
    from rosbags.highlevel import AnyReader

    out = {}
    with AnyReader([bag]) as reader:
        for conn, t, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t, bytes(raw)))
    return out


def test_processes_layout_gives_the_composed_bag_and_equals_offline(graph_run, tmp_path_factory,
                                                                    new_domain_id):
    """A second lock-step run as five node processes: its bag holds the composed run's
    messages (topic, log time, bytes) on every channel record and /clock, and it equals the
    offline run.

    /diagnostics carries wall-clock facts (latency statistics, steps/s) and is the one
    recorded topic that differs (docs/timing.md, docs/bags.md).
    """
    import os

    from hoist_experiments.graph import GraphOptions, run_graph
    from hoist_experiments.offline import run_offline

    scenario, out1, _, _ = graph_run
    out2 = tmp_path_factory.mktemp('graph_processes')
    env = dict(os.environ, ROS_DOMAIN_ID=str(new_domain_id()),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    records, _ = run_graph(scenario, ['mdobc'], out2,
                           GraphOptions(progress=False, env=env, layout='processes'))
    record = records['mdobc']
    assert 'aborted' not in record.meta
    assert record.meta['layout'] == 'processes'
    assert sorted(record.meta['graph']['exit_codes']) == ['cdo', 'controller', 'recorder',
                                                          'rig', 'tdo']
    assert_equal_offline(record, run_offline(scenario, 'mdobc'))
    a, b = _messages(out1 / 'bags' / 'mdobc'), _messages(out2 / 'bags' / 'mdobc')
    compared = [resolved_name(t) for t in RECORD_TOPICS] + [contract.CLOCK.name]
    for name in compared:
        assert len(a[name]) == len(b[name]) > 0, name
        same = [x == y for x, y in zip(a[name], b[name])]
        assert all(same), f'{name}: message {same.index(False)} differs'
    assert resolved_name(RIG_APPLIED) in compared
    # Across topics too: the writer's order (stamp, contract topic order) is the same.
    order = [(t, name) for name in compared for t, _ in a[name]]
    assert sorted(order) == sorted((t, name) for name in compared for t, _ in b[name])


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


def test_intra_process_off_gives_the_same_bags_for_every_controller(graph_run, tmp_path_factory,
                                                                    new_domain_id):
    """The composed run again with ``--intra-process off`` (every message through Fast DDS):
    the six bags hold the same messages (topic, log time, bytes), /diagnostics aside."""
    import os

    from hoist_experiments.graph import GraphOptions, run_graph
    from hoist_control.registry import CONTROLLERS

    scenario, out_on, _, _ = graph_run
    out_off = tmp_path_factory.mktemp('graph_intra_off')
    env = dict(os.environ, ROS_DOMAIN_ID=str(new_domain_id()),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    run_graph(scenario, list(CONTROLLERS), out_off,
              GraphOptions(progress=False, env=env, layout='composed', intra_process=False))
    for controller in CONTROLLERS:
        a = _messages(out_on / 'bags' / controller)
        b = _messages(out_off / 'bags' / controller)
        assert sorted(a) == sorted(b), controller
        for name in a:
            if name != contract.DIAGNOSTICS.name:
                assert a[name] == b[name], (controller, name)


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
    bag = _messages(tmp_path / 'bags' / 'mdobc')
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
