"""The live view: contract topics served to a Foxglove WebSocket client, equal to the bag.

Core tests (no ROS): the schemas are our bags' schemas, the log-time rule, bad parameters, and
the server's frames and drop-oldest behaviour with a real WebSocket client. The system test
replays the fixture bag (``hoist-replay``) into a ``live_view`` process and checks, with a client
speaking the Foxglove WebSocket protocol, that every contract topic is advertised with its
``ros2msg`` schema and that the decoded messages equal the bag's, stamp for stamp. Own ROS
domain (the ``domain_id`` fixture), localhost discovery.
"""

from __future__ import annotations

import json
import os
import re
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hoist_msgs_py import contract as c
from hoist_bags.bag_reader import BagSource
from hoist_msgs_py.cdr import cdr_stamp_ns, decode_joint_state, encode_clock, encode_joint_state
from hoist_bags.live_view import (DEFAULT_MAX_RATE_HZ, SUBPROTOCOL, LiveViewError,
                                  LiveViewServer, LogClock, live_channels,
                                  message_definition)

REPO = Path(__file__).resolve().parents[1]
FIXTURE = REPO / 'bags' / 'fixtures' / 'tiny'
BIN = Path(sys.executable).parent


def _mcap_schemas(path: Path) -> dict:
    from mcap.reader import make_reader
    with open(next(path.glob('*.mcap')), 'rb') as fh:
        summary = make_reader(fh).get_summary()
    return {s.name: (s.encoding, s.data.decode()) for s in summary.schemas.values()}


def test_schemas_are_the_ones_our_bags_carry():
    bag = _mcap_schemas(FIXTURE)
    for name, (encoding, text) in bag.items():
        assert encoding == 'ros2msg'
        assert message_definition(name) == text
    joint = message_definition(c.RECORD_TYPE)
    sep = '=' * 80 + '\n'
    assert joint.startswith('std_msgs/Header header\n')
    assert f'{sep}MSG: std_msgs/Header\n' in joint
    assert f'{sep}MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec' in joint
    diag = message_definition(c.DIAGNOSTICS.msg_type)
    assert 'MSG: diagnostic_msgs/DiagnosticStatus' in diag
    assert 'MSG: diagnostic_msgs/KeyValue' in diag


def test_channels_cover_the_contract_in_the_namespace_and_refuse_unknown_topics():
    chans = live_channels('/rig2')
    assert [ch.topic for ch in chans] == list(c.ALL_TOPICS)
    assert chans[0].resolved == '/rig2/rig/measurement'
    assert {ch.resolved for ch in chans} >= {'/clock', '/diagnostics'}
    assert [ch.resolved for ch in live_channels('/hoist', ['/clock', 'tdo/estimate'])] == \
        ['/clock', '/hoist/tdo/estimate']
    with pytest.raises(LiveViewError, match=r"parameter topics: unknown \['rig/nope'\]"):
        live_channels('/hoist', ['rig/nope'])
    with pytest.raises(LiveViewError, match='empty list'):
        live_channels('/hoist', [])


@pytest.mark.parametrize('kwargs,message', [
    ({'port': 70000}, "parameter 'port' must be an integer in 0..65535"),
    ({'port': True}, "parameter 'port' must be an integer"),
    ({'host': 'rig.example'}, "parameter 'host' must be an IP address"),
    ({'backlog': 0}, "parameter 'backlog' must be an integer >= 1"),
    ({'max_rate_hz': -1.0}, "parameter 'max_rate_hz' must be a finite number >= 0"),
    ({'max_rate_hz': float('nan')}, "parameter 'max_rate_hz' must be a finite number >= 0"),
])
def test_bad_server_parameters_are_refused_by_name(kwargs, message):
    with pytest.raises(LiveViewError, match=re.escape(message)):
        LiveViewServer(live_channels('/hoist'), **kwargs)


def test_log_time_is_the_stamp_and_off_clock_diagnostics_take_the_newest_sample():
    clock = LogClock()
    y = encode_joint_state(5_000_000, ['a'], [1.0])
    assert clock.log_time(c.RIG_MEASUREMENT, y) == 5_000_000
    assert clock.log_time(c.CLOCK, encode_clock(6_000_000)) == 6_000_000
    on_clock = encode_joint_state(6_000_000, [], [])       # stands in for a DiagnosticArray
    assert clock.log_time(c.DIAGNOSTICS, on_clock) == 6_000_000
    wall = encode_joint_state(1_765_000_000 * 10**9, [], [])
    assert clock.log_time(c.DIAGNOSTICS, wall) == 6_000_000
    assert clock.newest_ns == 6_000_000                    # diagnostics never move the clock
    assert clock.log_time(c.RIG_MEASUREMENT, b'\x00\x01') == 6_000_000   # too short


def test_the_layout_in_docs_is_the_contract_s_and_indexes_the_right_channels():
    from hoist_bags.live_view import foxglove_layout
    layout = foxglove_layout('/hoist')
    assert json.loads((REPO / 'docs' / 'foxglove-layout.json').read_text()) == layout, \
        'regenerate: python -m hoist_bags.live_view > docs/foxglove-layout.json'
    by_name = c.topics_by_name('/hoist')
    seen = set()
    for panel in layout['configById'].values():
        for p in panel.get('paths', []):
            m = re.fullmatch(r'(/hoist/[a-z_/]+)\.position\[(\d+)\]', p['value'])
            if m is None:
                assert p['value'].startswith('/studio_script/'), p
                continue
            topic, i = by_name[m.group(1)], int(m.group(2))
            channel = re.search(r'\((\w+),', p['label']).group(1)
            assert topic.index(channel) == i, p
            seen.add((topic.name, channel))
    assert {('rig/measurement', 'tension_1'), ('rig/measurement', 'tension_2'),
            ('rig/measurement', 'cylinder_position_1'), ('tdo/estimate', 'delta_hat_2'),
            ('cdo/estimate', 'd_hat_h1'), ('controller/valve_command', 'valve_voltage_2'),
            ('rig/applied_voltage', 'valve_voltage_1')} <= seen
    script = layout['userNodes']['tension-difference']['sourceCode']
    assert 'p[0] - p[1]' in script and '"/hoist/rig/measurement"' in script


class Client:
    """A minimal Foxglove WebSocket protocol client (the ``websockets`` sync client)."""

    def __init__(self, url: str, timeout_s: float = 30.0) -> None:
        from websockets.sync.client import connect
        self._cm = connect(url, subprotocols=[SUBPROTOCOL], open_timeout=timeout_s)
        self.ws = self._cm.__enter__()
        assert self.ws.subprotocol == SUBPROTOCOL
        self.server_info = json.loads(self.ws.recv(timeout=timeout_s))
        self.channels: dict = {}
        self.frames: list = []
        self.sub_topic: dict = {}
        self.closed = False

    def wait_channels(self, n: int, timeout_s: float = 30.0) -> dict:
        end = time.monotonic() + timeout_s
        while len(self.channels) < n and not self.closed and time.monotonic() < end:
            self._recv(max(end - time.monotonic(), 0.01))
        return self.channels

    def subscribe(self, topics) -> None:
        subs = []
        for topic in topics:
            sub_id = 100 + len(self.sub_topic)         # never reused while subscribed
            subs.append({'id': sub_id, 'channelId': self.channels[topic]['id']})
            self.sub_topic[sub_id] = topic
        self.ws.send(json.dumps({'op': 'subscribe', 'subscriptions': subs}))

    def _recv(self, timeout_s: float) -> bool:
        from websockets.exceptions import ConnectionClosed
        try:
            msg = self.ws.recv(timeout=timeout_s)
        except TimeoutError:
            return False
        except ConnectionClosed:                # the server stopped: what came is kept
            self.closed = True
            return False
        if isinstance(msg, bytes):
            assert msg[0] == 0x01, f'binary opcode {msg[0]} is not messageData'
            sub_id, stamp = struct.unpack_from('<IQ', msg, 1)
            self.frames.append((self.sub_topic[sub_id], stamp, msg[13:]))
        else:
            op = json.loads(msg)
            if op['op'] == 'advertise':
                self.channels.update({ch['topic']: ch for ch in op['channels']})
        return True

    def collect(self, done, timeout_s: float) -> None:
        end = time.monotonic() + timeout_s
        while not done() and not self.closed and time.monotonic() < end:
            self._recv(min(0.2, max(end - time.monotonic(), 0.01)))

    def close(self) -> None:
        self._cm.__exit__(None, None, None)


def test_server_frames_and_a_slow_client_loses_only_old_messages():
    chans = live_channels('/hoist', ['rig/measurement'])
    server = LiveViewServer(chans, port=0, backlog=8, max_rate_hz=0.0).start()
    try:
        client = Client(server.url)
        assert client.server_info['op'] == 'serverInfo'
        ch = client.wait_channels(1)['/hoist/rig/measurement']
        assert (ch['encoding'], ch['schemaEncoding']) == ('cdr', 'ros2msg')
        assert ch['schemaName'] == c.RECORD_TYPE and ch['schema'] == chans[0].schema
        client.subscribe(['/hoist/rig/measurement'])
        client.collect(lambda: server.subscriptions.watched(), 10)
        assert server.subscriptions.watched() == {'/hoist/rig/measurement'}
        # The client reads nothing while 200 large messages are logged: log() returns at once
        # each time (no test timeout), and the server drops the oldest for this client.
        big = [encode_joint_state(c.stamp_to_ns(k), ['x'], [float(k)]) + bytes(256 * 1024)
               for k in range(200)]
        for data in big:
            server.log('/hoist/rig/measurement', data)
        client.collect(lambda: False, 3.0)
        got = [decode_joint_state(p)[2][0] for _, _, p in client.frames]
        assert 0 < len(got) < 200, len(got)
        assert got == sorted(got) and got[-1] == 199.0       # the newest always arrives
        assert all(stamp == cdr_stamp_ns(p) for _, stamp, p in client.frames)
        client.close()
        assert server.forwarded['/hoist/rig/measurement'] == 200
    finally:
        server.stop()


def test_max_rate_serves_the_same_samples_of_every_topic_and_every_diagnostics():
    names = ['rig/measurement', 'controller/valve_command', '/diagnostics']
    server = LiveViewServer(live_channels('/hoist', names), port=0, max_rate_hz=100.0).start()
    topics = ['/hoist/rig/measurement', '/hoist/controller/valve_command']
    try:
        client = Client(server.url)
        client.wait_channels(3)
        client.subscribe(topics + ['/diagnostics'])
        client.collect(lambda: len(server.subscriptions.watched()) == 3, 10)
        for k in range(1, 101):                 # 100 samples at 1 kHz, then 3 diagnostics
            for topic in topics:
                server.log(topic, encode_joint_state(c.stamp_to_ns(k), ['x'], [float(k)]))
        for _ in range(3):
            server.log('/diagnostics', encode_joint_state(c.stamp_to_ns(100), [], []))
        client.collect(lambda: len(client.frames) >= 23, 10)
        client.collect(lambda: False, 0.5)
        by_topic = {}
        for topic, _, payload in client.frames:
            by_topic.setdefault(topic, []).append(decode_joint_state(payload)[2])
        served = [1.0] + [float(k) for k in range(10, 101, 10)]    # the first of each 10 ms
        for topic in topics:
            assert [v[0] for v in by_topic[topic]] == served, topic
        assert len(by_topic['/diagnostics']) == 3
        client.close()
    finally:
        server.stop()


def _ros_env(domain_id: int) -> dict:
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONUNBUFFERED='1')
    return env


def _wait_url(log: Path, proc: subprocess.Popen, timeout_s: float) -> str:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        m = re.search(r'on (ws://127\.0\.0\.1:\d+)', log.read_text(errors='replace'))
        if m:
            return m.group(1)
        assert proc.poll() is None, log.read_text(errors='replace')
        time.sleep(0.1)
    raise AssertionError(f'live_view did not log its url in {timeout_s} s:\n{log.read_text()}')


def test_a_client_sees_every_topic_and_decodes_the_replayed_bag(tmp_path, domain_id):
    env = _ros_env(domain_id)
    procs = []

    def start(argv, name):
        log = tmp_path / f'{name}.log'
        with open(log, 'w') as fh:
            procs.append(subprocess.Popen([str(a) for a in argv], stdout=fh,
                                          stderr=subprocess.STDOUT, env=env))
        return procs[-1], log

    client = None
    try:
        view, view_log = start([BIN / 'live_view', '--ros-args', '-r', '__ns:=/hoist',
                                '-p', 'port:=0', '-p', 'backlog:=100000',
                                '-p', 'max_rate_hz:=0.0'], 'live_view')
        url = _wait_url(view_log, view, 60)
        client = Client(url)
        assert client.server_info['op'] == 'serverInfo'
        resolved = c.topics_by_name('/hoist')
        channels = client.wait_channels(len(resolved))
        assert set(channels) == set(resolved)
        for name, topic in resolved.items():
            ch = channels[name]
            assert ch['encoding'] == 'cdr' and ch['schemaEncoding'] == 'ros2msg', ch
            assert ch['schemaName'] == topic.msg_type
            assert ch['schema'] == message_definition(topic.msg_type)
        # On demand: watching /diagnostics alone, the node subscribes to it alone (its own
        # status says so: the status is what it serves on /diagnostics).
        client.subscribe(['/diagnostics'])
        client.collect(lambda: any(t == '/diagnostics' for t, _, _ in client.frames), 60)
        status = _live_view_status(client.frames)
        assert status['subscribed'] == '/diagnostics' and status['clients'] == '1', status
        client.subscribe(sorted(set(resolved) - {'/diagnostics'}))
        # The node subscribes to the ROS topics once the client has subscribed (on demand):
        # the replay waits for its rig/measurement subscription, then 2 s for the rest.
        replay, replay_log = start([BIN / 'hoist-replay', FIXTURE, '--rate', '0.5',
                                    '--wait-for-subscribers', '1', '--delay', '2'], 'replay')
        counts = {}

        def done() -> bool:
            counts.clear()
            for topic, _, _ in client.frames:
                counts[topic] = counts.get(topic, 0) + 1
            return all(counts.get(resolved_name, 0) >= 100 for resolved_name, t in
                       resolved.items() if t in c.RECORD_TOPICS) and replay.poll() is not None
        client.collect(done, 90)
        assert replay.wait(30) == 0, replay_log.read_text()
        client.collect(lambda: False, 0.5)
    finally:
        if client is not None:
            client.close()
        for p in procs:
            if p.poll() is None:
                p.send_signal(2)
        for p in procs:
            try:
                p.wait(15)
            except subprocess.TimeoutExpired:
                p.kill()
    assert view.returncode == 0, view_log.read_text()
    expected = {}
    for topic, log_ns, data in BagSource(FIXTURE).messages():
        expected.setdefault(resolved_name_of(topic), {})[log_ns] = bytes(data)
    got = {}
    for topic, stamp, payload in client.frames:
        got.setdefault(topic, []).append((stamp, payload))
    for topic in c.RECORD_TOPICS:
        name = resolved_name_of(topic)
        frames = got.get(name, [])
        assert [s for s, _ in frames] == sorted(expected[name]), name
        for stamp, payload in frames:
            k_stamp, names, values, _ = decode_joint_state(payload)
            b_stamp, b_names, b_values, _ = decode_joint_state(expected[name][stamp])
            assert (k_stamp, names) == (b_stamp, b_names) == (stamp, topic.channel_names)
            np.testing.assert_array_equal(values, b_values)
    clock = got.get('/clock', [])                          # best effort: most, never others
    assert len(clock) >= 50, len(clock)
    assert all(s == cdr_stamp_ns(p) for s, p in clock)
    assert {s for s, _ in clock} <= set(expected['/clock'])
    diag = got.get('/diagnostics', [])                     # the live view's own status
    assert diag, 'no /diagnostics frame (the live_view publishes its status at 1 Hz)'


def _live_view_status(frames) -> dict:
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    for topic, _, payload in frames:
        if topic == '/diagnostics':
            msg = store.deserialize_cdr(payload, c.DIAGNOSTICS.msg_type)
            for st in msg.status:
                if st.name == c.LIVE_VIEW_STATUS.name:
                    return {kv.key: kv.value for kv in st.values}
    raise AssertionError('no status of the live_view on /diagnostics')


def resolved_name_of(topic) -> str:
    return topic.name if topic.name.startswith('/') else f'/hoist/{topic.name}'


@pytest.mark.parametrize('argv,words', [
    (['--mode', 'graph', '--live-view', '70000', '--out', 'x'],
     'port must be an integer in 1..65535'),
    (['--mode', 'graph', '--live-view', 'web', '--out', 'x'], "(got 'web')"),
    (['--live-view', '8765', '--out', 'x'], '--live-view: only with --mode graph'),
])
def test_bad_live_view_flags_are_named(argv, words, capsys):
    from hoist_experiments import experiment
    with pytest.raises(SystemExit) as exc:
        experiment.main(argv)
    assert exc.value.code == 2
    assert words in capsys.readouterr().err


def test_graph_with_live_view_serves_what_the_recorder_records(tmp_path, tiny_scenario,
                                                               domain_id):
    """``GraphOptions(live_view_port=P)``: the recorder's live view equals its bag, composed."""
    import socket
    import threading

    from hoist_experiments.graph import GraphOptions, run_graph
    from hoist_experiments.graph_processes import graph_environment

    with socket.socket() as s:                  # a free port (the graph binds it right after)
        s.bind(('127.0.0.1', 0))
        port = s.getsockname()[1]
    base = dict(os.environ, ROS_DOMAIN_ID=str(domain_id),
                ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    env = graph_environment(base=base)
    box, stop = {}, threading.Event()

    def watch() -> None:
        end = time.monotonic() + 120
        while not stop.is_set() and time.monotonic() < end:
            try:
                client = Client(f'ws://127.0.0.1:{port}', timeout_s=5)
            except OSError:
                time.sleep(0.2)
                continue
            box['client'] = client
            client.subscribe(sorted(client.wait_channels(len(c.ALL_TOPICS))))
            client.collect(stop.is_set, 600)
            client.close()
            return

    thread = threading.Thread(target=watch, daemon=True)
    thread.start()
    try:
        # The recorder serves the live view from its start; the runner never waits for a
        # client, so the rig's settle time after the graph connected (5 s here) gives the
        # client its time to connect and subscribe before the 0.23 s run.
        records, _ = run_graph(tiny_scenario, ['pi'], tmp_path, GraphOptions(
            progress=False, env=env, live_view_port=port,
            rig_overrides={'start.settle_s': 5.0}))
    finally:
        stop.set()
        thread.join(30)
    record = records['pi']
    assert 'aborted' not in record.meta, record.meta
    assert record.meta['live_view'] == f'served by the recorder on ws://127.0.0.1:{port}'
    client = box.get('client')
    assert client is not None, "no client connected to the recorder's live view"
    assert client.server_info['op'] == 'serverInfo'
    bag = {}
    for topic, log_ns, data in BagSource(tmp_path / 'bags' / 'pi').messages():
        if topic in c.RECORD_TOPICS:
            bag[(resolved_name_of(topic), log_ns)] = bytes(data)
    got = [(t, s, p) for t, s, p in client.frames if t.startswith('/hoist/')]
    topics = {t for t, _, _ in got}
    assert topics == {resolved_name_of(t) for t in c.RECORD_TOPICS}, topics
    for topic, stamp, payload in got:           # a slow client may miss some, never alter one
        _, names, values, _ = decode_joint_state(payload)
        _, b_names, b_values, _ = decode_joint_state(bag[(topic, stamp)])
        assert names == b_names
        np.testing.assert_array_equal(values, b_values)
    # The rate limit (the recorder's live_view.max_rate_hz, DEFAULT_MAX_RATE_HZ) serves the
    # first sample of each 1 / max_rate_hz window of stamps: each frame is one of those, none
    # twice, and the client, subscribed before the run, got at least 90 % of them (the
    # backlog, 1024, holds every frame of this run: only the last ones may still be on their
    # way when the recorder stops; seen: 75 of 75 on each topic).
    window_ns = round(1e9 / DEFAULT_MAX_RATE_HZ)
    for topic in topics:
        first = {}
        for t, log_ns in sorted(k for k in bag if k[0] == topic):
            first.setdefault(log_ns // window_ns, log_ns)
        served = [s for t, s, _ in got if t == topic]
        print(f'{topic}: {len(served)} frames of {len(first)} windows '
              f'({sum(1 for k in bag if k[0] == topic)} samples in the bag)')
        assert len(served) == len(set(served)), topic
        assert set(served) <= set(first.values()), (topic, sorted(set(served))[:5])
        assert len(first) >= 10, (topic, len(first))
        assert 10 * len(served) >= 9 * len(first), (topic, len(served), len(first))


def test_a_port_in_use_is_an_error_naming_host_and_port():
    first = LiveViewServer(live_channels('/hoist', ['/clock']), port=0).start()
    try:
        with pytest.raises(LiveViewError, match=rf'cannot serve on 127\.0\.0\.1:{first.port} '
                                                r'\(parameters host and port\)'):
            LiveViewServer(live_channels('/hoist', ['/clock']), port=first.port).start()
    finally:
        first.stop()


@pytest.mark.parametrize('param,message', [
    ('port:=70000', "live_view: parameter 'port' must be an integer in 0..65535"),
    ('topics:=[rig/nope]', "live_view: parameter topics: unknown ['rig/nope']"),
    ('backlog:=many', "live_view: parameter 'backlog' must be of type integer"),
])
def test_the_node_refuses_a_bad_parameter_with_status_2(param, message, domain_id):
    proc = subprocess.run([str(BIN / 'live_view'), '--ros-args', '-p', param],
                          env=_ros_env(domain_id),
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert message in proc.stderr
