"""Bad input at every subscriber: the one table of bad records (``tests/bad_input.py``).

Each node is started once and sent, between good samples, bursts of every refused kind of the
table on every topic it subscribes to, and one sample of subnormal values in place of a good
one. Checked from outside, for the tdo, cdo, controller, recorder and live_view processes:

- the process keeps running and exits 0 on SIGINT;
- its counters (its ``/diagnostics`` status) equal what was sent of each kind;
- its log says it, at most one line a second (the lines of the process's log are counted);
- its output after each good sample is what it would have been: the observers' estimates and
  the controller's commands equal the pure cores fed the good samples alone, bit for bit; the
  recorder's bag and the live view's frames hold every message as sent.

Each of these nodes is also sent bad parameter sets (:func:`check_bad_parameter_sets`: every
parameter to other types, NaN, +-inf, beyond its range, and an unknown name): each refused with
a reason, nothing changed.

The live view is also sent bad client operations over its Foxglove WebSocket (bad JSON, unknown
ops, binary garbage, subscriptions of channels it does not have) and must serve a good client
on; ``hoist-replay`` is given corrupt bags (cut short, garbage bytes, a valid MCAP with a wrong
schema). Each test uses its own ROS domain (the ``ros_env`` fixture).
"""

from __future__ import annotations

import math
import re
import signal
import time
from collections import Counter
from pathlib import Path
from typing import Any, Dict, List, Sequence, Tuple

import numpy as np

from bad_input import BAD_KINDS, bad_messages, refused_kinds
from hoist_msgs_py import contract as c
from hoist_bags.synthetic import synthetic_run
from hoist_msgs_py.records import to_msg

#: Good samples of each session.
N = 40
#: Steps preceded by a burst of every refused kind (sample topics of the node).
BAD_STEPS = (5, 12, 30)
#: The step whose sample is the table's subnormal record.
SUBNORMAL_STEP = 20
#: Discovery and answers on a loaded machine, s.
TIMEOUT_S = 60.0


def _run(n: int = N) -> Dict[str, np.ndarray]:
    record = synthetic_run(n)
    return {name: s.values for name, s in record.series.items()}


def subnormal(topic: Any) -> Any:
    """Return the values of the table's subnormal record of ``topic``."""
    (_, msg), = bad_messages(topic, 0, [0.0] * len(topic.channels), ['subnormal values'])
    return np.array(msg.position)


def send_burst(pub: Any, topic: Any, k: int, values: Sequence[float], sent: Counter) -> None:
    """Publish every refused kind of the table for sample k; count them by class."""
    for kind, msg in bad_messages(topic, c.stamp_to_ns(k), values, refused_kinds()):
        pub.publish(msg)
        sent[BAD_KINDS[kind]] += 1


def refusal_times(log: str, what: str = r'rejected ') -> List[float]:
    """Return the wall times of the log lines that report a refused sample."""
    return [float(m.group(1)) for m in re.finditer(
        rf'^\[WARN\] \[(\d+\.\d+)\] \[[^\]]*\]: {what}', log, re.M)]


def assert_rate_limited(log: str, what: str = r'rejected ') -> None:
    times = refusal_times(log, what)
    assert times, f'the log never says a sample was refused:\n{log[-3000:]}'
    gaps = np.diff(times)
    assert np.all(gaps >= 0.95), f'more than one line a second: {gaps}\n{log[-3000:]}'


def stop(procs: Any, p: Any) -> str:
    assert p.poll() is None, f'the node died:\n{procs.output(p)[-3000:]}'
    p.send_signal(signal.SIGINT)
    rc = p.wait(30)
    out = procs.output(p)
    assert rc == 0, out[-3000:]
    assert 'Traceback' not in out, out[-3000:]
    return out


def wait_status(probe: Any, name: str, cond: Any, what: str) -> Dict[str, str]:
    ok = probe.spin_until(lambda: cond(probe.status_values(name)), TIMEOUT_S)
    assert ok, f'{what}: {probe.status_values(name)}'
    return probe.status_values(name)


def warm_up(probe: Any, send: Any, outputs: Sequence[List[Tuple[int, Any]]]) -> None:
    """Send samples k = 0, 1, ... (``send(k)``) until each of ``outputs`` has the output of
    one of them; then clear them: the session proper starts at sample 0 again, a new run for
    the nodes (their cores reset). An output sent before the node's publisher matched the
    probe's subscription is lost, whatever the probe sees of the graph."""
    end = time.monotonic() + TIMEOUT_S
    k = 0
    while not probe.spin_until(lambda: all(any(j == k for j, _ in out) for out in outputs),
                               0.5):
        assert time.monotonic() < end, f'no output of the warm-up samples 0..{k}'
        k += 1
        send(k)
    for out in outputs:
        out.clear()


def intake_expected(sent: Counter) -> Tuple[int, int]:
    """Return (malformed_rejected, future_rejected) a node's intake must show for ``sent``."""
    return sent['stale'] + sent['malformed'] + sent['nonfinite'], sent['future']


# ------------------------------------------------------------------ bad parameter sets
def _bad_values(value: Any, descriptor: Any) -> List[Any]:
    """Return values of another type than ``value`` and, for numbers, beyond its rule."""
    from rclpy.parameter import Parameter
    t = Parameter.Type
    others = {
        t.BOOL: ['yes', 1.5], t.INTEGER: ['many', 2.5, True], t.DOUBLE: ['fast', True, [1.0]],
        t.STRING: [3, 2.5, ['a', 'b']], t.DOUBLE_ARRAY: ['x', 1.0, ['a']],
        t.INTEGER_ARRAY: ['x', [1.5]], t.STRING_ARRAY: ['x', [1, 2]], t.BOOL_ARRAY: ['x', [1]],
        t.BYTE_ARRAY: ['x'],
    }
    kind = Parameter(name='x', value=value).type_
    out = list(others.get(kind, []))
    if kind is t.DOUBLE:
        out += [math.nan, math.inf, -math.inf]
        for r in descriptor.floating_point_range:
            out += [r.from_value - 1.0 - abs(r.from_value), r.to_value + 1.0 + abs(r.to_value)]
    if kind is t.INTEGER:
        for r in descriptor.integer_range:
            out += [r.from_value - 1, r.to_value + 1] if r.to_value < 2**63 - 1 else \
                [r.from_value - 1]
    if kind is t.DOUBLE_ARRAY and value:
        out += [[math.nan] * len(value)]
    return out


def check_bad_parameter_sets(probe: Any, procs: Any, p: Any, node: str) -> int:
    """Set every parameter of ``node`` to values of other types, NaN, +-inf and beyond its
    descriptor's range, and an unknown name: each must be refused with a reason, nothing
    changed, the node running on. Return how many sets were refused."""
    from rclpy.parameter import Parameter, parameter_value_to_python
    from rclpy.parameter_client import AsyncParameterClient

    def done(fut: Any) -> Any:
        assert probe.spin_until(fut.done, TIMEOUT_S), f'{node}: no answer'
        return fut.result()

    client = AsyncParameterClient(probe.node, f'{c.DEFAULT_NAMESPACE}/{node}')
    assert probe.spin_until(client.services_are_ready, TIMEOUT_S), procs.output(p)[-3000:]
    names = list(done(client.list_parameters()).result.names)
    assert names, node
    before = dict(zip(names, done(client.get_parameters(names)).values))
    descriptors = dict(zip(names, done(client.describe_parameters(names)).descriptors))
    sets: List[Tuple[str, Any]] = [('hoist_no_such_parameter', 1.0)]
    for pname in names:
        value = parameter_value_to_python(before[pname])
        sets += [(pname, bad) for bad in _bad_values(value, descriptors[pname])]
    # One request: rclpy sets (and refuses) each parameter of it on its own.
    results = done(client.set_parameters([Parameter(n, value=v) for n, v in sets])).results
    assert len(results) == len(sets), node
    for (pname, bad), res in zip(sets, results):
        assert not res.successful, (node, pname, bad)
        assert res.reason, (node, pname, bad)
    assert dict(zip(names, done(client.get_parameters(names)).values)) == before, node
    assert p.poll() is None, procs.output(p)[-3000:]
    print(f'{node}: {len(sets)} bad parameter sets refused')
    return len(sets)


# ------------------------------------------------------------------------ tdo and cdo
def test_observers_refuse_count_and_say_every_bad_measurement_and_use_the_next(
        procs, make_probe):
    from hoist_observers.cdo import Cdo
    from hoist_observers.design_model import DesignModel
    from hoist_observers.design_params import default_design
    from hoist_observers.tdo import Tdo

    nodes = {name: procs.start(name) for name in ('tdo', 'cdo')}
    probe = make_probe('bad_input_probe')
    probe.policy = lambda k, y: None
    pub = probe.publisher(c.RIG_MEASUREMENT)
    got = {'tdo': probe.listen(c.TDO_ESTIMATE), 'cdo': probe.listen(c.CDO_ESTIMATE)}
    assert probe.spin_until(lambda: pub.get_subscription_count() >= 2 and all(
        probe.node.count_publishers(t.name) >= 1 for t in (c.TDO_ESTIMATE, c.CDO_ESTIMATE)),
        TIMEOUT_S), {n: procs.output(p)[-2000:] for n, p in nodes.items()}
    ys = _run()[c.RIG_MEASUREMENT.name].copy()
    ys[SUBNORMAL_STEP] = subnormal(c.RIG_MEASUREMENT)

    def send(k: int) -> None:
        pub.publish(to_msg(c.RIG_MEASUREMENT, c.stamp_to_ns(k), ys[k % N]))
    send(0)
    warm_up(probe, send, list(got.values()))
    sent: Counter = Counter()
    for k in range(N):
        if k in BAD_STEPS:
            send_burst(pub, c.RIG_MEASUREMENT, k, ys[k], sent)
        pub.publish(to_msg(c.RIG_MEASUREMENT, c.stamp_to_ns(k), ys[k]))
        assert probe.spin_until(lambda: all(len(g) > k for g in got.values()), TIMEOUT_S), \
            (k, {n: len(g) for n, g in got.items()})
    malformed, future = intake_expected(sent)
    assert malformed and future
    for name in nodes:
        v = wait_status(probe, c.status_name(name, c.TDO_STATUS.task),
                        lambda v: (v.get('last_sample'), v.get('run_restarts')) ==
                        (str(N - 1), '1'), f'{name} status')
        # what the status shows, compared as text (tests/test_no_diagnostics_parsing.py)
        assert (v['malformed_rejected'], v['future_rejected']) == (str(malformed), str(future))
        assert (v['samples_out_of_order'], v['samples_missed'], v['gaps']) == ('0', '0', '0')
        # the good samples, the warm-up's too: at least N + 1 (shown text, compared as text)
        assert v['samples_accepted'] in {str(n) for n in range(N + 1, 100 * N)}
    # The pure cores fed the good samples alone (the node's defaults: the paper rig).
    design = DesignModel.from_scenario_dict(default_design())
    for name, core in (('tdo', Tdo(design)), ('cdo', Cdo(design))):
        assert [k for k, _ in got[name]] == list(range(N)), name
        expected = np.array([core.update(y) for y in ys])
        np.testing.assert_array_equal(np.array([e for _, e in got[name]]), expected)
    for name, p in nodes.items():
        check_bad_parameter_sets(probe, procs, p, name)
        assert_rate_limited(stop(procs, p), 'rejected measurement')


# -------------------------------------------------------------------------- controller
def test_controller_refuses_bad_measurements_and_estimates_and_computes_the_next_command(
        procs, make_probe):
    from hoist_control.controllers import make_controller
    from hoist_control.gains import Gains
    from hoist_observers.design_model import DesignModel
    from hoist_observers.design_params import default_design

    # mdobc uses both observers' estimates; a long wait so a loaded machine marks none silent.
    p = procs.start('controller', '-p', 'controller:=mdobc', '-p', 'estimate_timeout_s:=30.0')
    probe = make_probe('bad_input_probe')
    probe.policy = lambda k, y: None
    topics = (c.RIG_MEASUREMENT, c.TDO_ESTIMATE, c.CDO_ESTIMATE)
    pubs = {t: probe.publisher(t) for t in topics}
    got = probe.listen(c.VALVE_COMMAND)
    assert probe.spin_until(lambda: all(pb.get_subscription_count() >= 1 for pb in pubs.values())
                            and probe.node.count_publishers(c.VALVE_COMMAND.name) >= 1,
                            TIMEOUT_S), procs.output(p)[-2000:]
    run = _run()
    series = {t: run[t.name].copy() for t in topics}
    # One subnormal sample on each topic, at its own step.
    for i, t in enumerate(topics):
        series[t][SUBNORMAL_STEP + i] = subnormal(t)
    bad_steps = {c.RIG_MEASUREMENT: BAD_STEPS, c.TDO_ESTIMATE: (6, 13, 31),
                 c.CDO_ESTIMATE: (7, 14, 32)}

    def send(k: int) -> None:
        for t in (c.TDO_ESTIMATE, c.CDO_ESTIMATE):
            if k > 0:
                pubs[t].publish(to_msg(t, c.stamp_to_ns(k - 1), run[t.name][(k - 1) % N]))
        pubs[c.RIG_MEASUREMENT].publish(to_msg(c.RIG_MEASUREMENT, c.stamp_to_ns(k),
                                               run[c.RIG_MEASUREMENT.name][k % N]))
    send(0)
    warm_up(probe, send, [got])
    sent = {t: Counter() for t in topics}
    for k in range(N):
        for t in topics:
            j = k if t is c.RIG_MEASUREMENT else k - 1      # the estimates of k-1 go with y[k]
            if k in bad_steps[t]:
                send_burst(pubs[t], t, j, series[t][j], sent[t])
        for t in (c.TDO_ESTIMATE, c.CDO_ESTIMATE, c.RIG_MEASUREMENT):
            j = k if t is c.RIG_MEASUREMENT else k - 1
            if j >= 0:
                pubs[t].publish(to_msg(t, c.stamp_to_ns(j), series[t][j]))
        assert probe.spin_until(lambda: len(got) > k, TIMEOUT_S), (k, procs.output(p)[-2000:])
    v = wait_status(probe, c.CONTROLLER_STATUS.name,
                    lambda v: (v.get('last_sample'), v.get('run_restarts')) ==
                    (str(N - 1), '1'), 'controller status')
    assert (v['malformed_rejected'], v['future_rejected']) == \
        tuple(map(str, intake_expected(sent[c.RIG_MEASUREMENT])))
    for name, t in (('tdo', c.TDO_ESTIMATE), ('cdo', c.CDO_ESTIMATE)):
        assert (v[f'{name}.malformed'], v[f'{name}.future']) == \
            tuple(map(str, intake_expected(sent[t]))), name
    assert (v['samples_out_of_order'], v['samples_missed']) == ('0', '0')
    assert (v['tdo.fallbacks'], v['cdo.fallbacks']) == ('0', '0')
    design = DesignModel.from_scenario_dict(default_design())
    core = make_controller('mdobc', design, Gains(), c.SAMPLE_PERIOD_S)
    prev = (np.zeros(2), np.zeros(2))
    expected = []
    for k in range(N):
        expected.append(core.update(series[c.RIG_MEASUREMENT][k], *prev))
        prev = (series[c.TDO_ESTIMATE][k], series[c.CDO_ESTIMATE][k])
    assert [k for k, _ in got] == list(range(N))
    np.testing.assert_array_equal(np.array([u for _, u in got]), np.array(expected))
    check_bad_parameter_sets(probe, procs, p, 'controller')
    out = stop(procs, p)
    assert 'silent' not in out, out[-3000:]
    assert_rate_limited(out)


# ------------------------------------------------------------- recorder and live view
def _send_all_topics(probe: Any, pubs: Dict[Any, Any], sent: Dict[Any, List[Tuple[str, Any]]]
                     ) -> None:
    """Publish N good samples of every record topic, a burst of every refused kind before
    each of BAD_STEPS and the subnormal record at SUBNORMAL_STEP; note (class, msg) sent."""
    run = _run()
    for k in range(N):
        for t, pub in pubs.items():
            if k in BAD_STEPS:
                for kind, msg in bad_messages(t, c.stamp_to_ns(k), run[t.name][k],
                                              refused_kinds()):
                    pub.publish(msg)
                    sent[t].append((BAD_KINDS[kind], msg))
        for t, pub in pubs.items():
            kinds = ['subnormal values'] if k == SUBNORMAL_STEP else []
            msg = bad_messages(t, c.stamp_to_ns(k), run[t.name][k], kinds)[0][1] if kinds \
                else to_msg(t, c.stamp_to_ns(k), run[t.name][k])
            pub.publish(msg)
            sent[t].append(('good', msg))
        probe.spin_until(lambda: False, 0.005)


def _bad_stamped(sent: List[Tuple[str, Any]]) -> int:
    return sum(1 for cls, _ in sent if cls in ('stale', 'future'))


def _key(data: bytes) -> Tuple[int, Tuple[str, ...], bytes]:
    """Return (stamp, names, values' bytes) of a serialized record (NaN-safe equality)."""
    from hoist_msgs_py.cdr import decode_joint_state
    stamp, names, values, _ = decode_joint_state(bytes(data))
    return stamp, tuple(names), np.asarray(values, dtype=np.float64).tobytes()


def _msg_key(msg: Any) -> Tuple[int, Tuple[str, ...], bytes]:
    return _stamp_ns(msg), tuple(msg.name), np.asarray(msg.position, np.float64).tobytes()


def _stamp_ns(msg: Any) -> int:
    return msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec


def test_recorder_records_every_bad_message_unchanged_and_counts_the_bad_stamps(
        procs, make_probe, tmp_path):
    from hoist_bags.bag_reader import BagSource

    bag = tmp_path / 'bag'
    p = procs.start('recorder', '-p', f'output:={bag}', '-p', 'diagnostics_period_s:=0.2')
    probe = make_probe('bad_input_probe')
    probe.policy = lambda k, y: None
    pubs = {t: probe.publisher(t) for t in c.RECORD_TOPICS}
    resolved = {t: f'{c.DEFAULT_NAMESPACE}/{t.name}' for t in c.RECORD_TOPICS}
    wait_status(probe, c.RECORDER_STATUS.name, lambda v: all(
        int(v.get(f'publishers {resolved[t]}', '0')) >= 1 for t in pubs), 'recorder matched')
    assert probe.spin_until(lambda: all(pb.get_subscription_count() >= 1
                                        for pb in pubs.values()), TIMEOUT_S)
    sent: Dict[Any, List[Tuple[str, Any]]] = {t: [] for t in pubs}
    _send_all_topics(probe, pubs, sent)
    v = wait_status(probe, c.RECORDER_STATUS.name, lambda v: all(
        v.get(f'received {resolved[t]}') == str(len(sent[t])) for t in pubs), 'recorder counts')
    for t in pubs:
        assert v[f'bad stamp {resolved[t]}'] == str(_bad_stamped(sent[t])), t.name
    check_bad_parameter_sets(probe, procs, p, 'recorder')
    out = stop(procs, p)
    for t in pubs:
        n = len(sent[t])
        assert f'{resolved[t]}: received {n}, written {n}, {_bad_stamped(sent[t])} at the ' \
               'newest sample time (bad stamp)' in out, out[-3000:]
    assert_rate_limited(out, r'\d+ messages with a bad stamp')
    # The bag holds every message as it was sent; a good one at its stamp, a rogue stamp at
    # a sample time of the session.
    got: Dict[str, List[Tuple[int, bytes]]] = {}
    for topic, log_ns, data in BagSource(bag).messages():
        got.setdefault(topic.name, []).append((log_ns, bytes(data)))
    for t in pubs:
        assert Counter(_key(d) for _, d in got[t.name]) == \
            Counter(_msg_key(m) for _, m in sent[t]), t.name
        good = {_msg_key(m): _stamp_ns(m) for cls, m in sent[t] if cls == 'good'}
        assert all(log_ns == good[_key(d)] for log_ns, d in got[t.name] if _key(d) in good)
        assert all(0 <= log_ns <= c.stamp_to_ns(N) for log_ns, _ in got[t.name])


def test_live_view_serves_bad_messages_unchanged_and_survives_bad_client_operations(
        procs, make_probe):
    from test_live_view import Client, _wait_url
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    from hoist_bags.live_view import SUBPROTOCOL

    p = procs.start('live_view', '-p', 'port:=0', '-p', 'backlog:=100000',
                    '-p', 'max_rate_hz:=0.0', '-p', 'diagnostics_period_s:=0.2')
    url = _wait_url(procs.logs[p.pid], p, TIMEOUT_S)
    # A faulty client: bad JSON, unknown or incomplete ops, channels and subscriptions that do
    # not exist, binary garbage and a client-data frame never advertised.
    garbage: List[Any] = [
        'not json', '{"op": ', '[]', '{}', '{"op": "launch"}', '{"op": "subscribe"}',
        '{"op": "subscribe", "subscriptions": [{"id": 1, "channelId": 99999}]}',
        '{"op": "subscribe", "subscriptions": [{"id": "x", "channelId": null}]}',
        '{"op": "unsubscribe", "subscriptionIds": [424242]}',
        '{"op": "advertise", "channels": [{"id": 1}]}', '\x00' * 64,
        bytes(range(256)) * 4, b'\x01' + bytes(12), b'\x02\x07\x00\x00\x00garbage', b'',
    ]
    closed_by_server = 0
    with connect(url, subprotocols=[SUBPROTOCOL], open_timeout=TIMEOUT_S) as bad:
        for frame in garbage:
            try:
                bad.send(frame)
            except ConnectionClosed:
                closed_by_server += 1
                break
    client = Client(url)
    try:
        probe = make_probe('bad_input_probe')
        probe.policy = lambda k, y: None
        pubs = {t: probe.publisher(t) for t in c.RECORD_TOPICS}
        resolved = {t: f'{c.DEFAULT_NAMESPACE}/{t.name}' for t in c.RECORD_TOPICS}
        client.wait_channels(len(c.ALL_TOPICS))
        client.subscribe(sorted(resolved.values()))
        assert probe.spin_until(lambda: all(pb.get_subscription_count() >= 1
                                            for pb in pubs.values()), TIMEOUT_S)
        sent: Dict[Any, List[Tuple[str, Any]]] = {t: [] for t in pubs}
        _send_all_topics(probe, pubs, sent)
        total = sum(len(s) for s in sent.values())
        client.collect(lambda: len(client.frames) >= total, TIMEOUT_S)
        v = wait_status(probe, c.LIVE_VIEW_STATUS.name, lambda v: all(
            v.get(f'forwarded {resolved[t]}') == str(len(sent[t])) for t in pubs),
            'live view counts')
        assert v['bad stamps'] == str(sum(_bad_stamped(s) for s in sent.values()))
        # the SDK logs most (shown text, compared as text)
        shown = {str(n) for n in range(len(garbage) - 3, 10 * len(garbage))}
        assert v['client errors'] in shown, v
        by_topic: Dict[str, List[Tuple[int, bytes]]] = {}
        for topic, log_ns, payload in client.frames:
            by_topic.setdefault(topic, []).append((log_ns, bytes(payload)))
        for t in pubs:
            frames = by_topic[resolved[t]]
            assert Counter(_key(d) for _, d in frames) == \
                Counter(_msg_key(m) for _, m in sent[t]), t.name
            good = {_msg_key(m): _stamp_ns(m) for cls, m in sent[t] if cls == 'good'}
            assert all(log_ns == good[_key(d)] for log_ns, d in frames if _key(d) in good)
            assert all(0 <= log_ns <= c.stamp_to_ns(N) for log_ns, _ in frames)
        # and a new client is served as the first was
        second = Client(url)
        assert second.server_info['op'] == 'serverInfo'
        second.close()
        check_bad_parameter_sets(probe, procs, p, 'live_view')
    finally:
        client.close()
    out = stop(procs, p)
    assert_rate_limited(out, r'\d+ messages with a bad stamp')
    # the SDK's line for each bad client message: at most one a second (its count above)
    lines = [ln for ln in out.splitlines() if ln.startswith('[live view] ')]
    assert 1 <= len(lines) <= 2, lines


# ------------------------------------------------------------------------------ replay
def _corrupt_bags(tmp: Path) -> Dict[str, Tuple[Path, Dict[str, Any]]]:
    """Write the corrupt bags; return name -> (path, what the replay must do)."""
    import random
    import shutil

    from mcap.writer import Writer

    from hoist_bags.bag_writer import write_run
    from hoist_msgs_py.cdr import encode_joint_state

    good = tmp / 'good'
    write_run(good, synthetic_run(2000))
    out: Dict[str, Tuple[Path, Dict[str, Any]]] = {}
    cut = tmp / 'cut_short'
    shutil.copytree(good, cut)
    f = next(cut.glob('*.mcap'))
    data = f.read_bytes()
    f.write_bytes(data[:len(data) // 2])
    out['cut short'] = (cut, {'rc': 0, 'warn': 'the bag is cut short or corrupt'})
    noise = tmp / 'garbage'
    shutil.copytree(good, noise)
    f = next(noise.glob('*.mcap'))
    raw = bytearray(f.read_bytes())
    rng = random.Random(22)
    for i in range(len(raw) // 4, len(raw) - 4096, 997):
        raw[i] = rng.randrange(256)
    f.write_bytes(bytes(raw))
    out['garbage bytes'] = (noise, {'rc': 0, 'warn': 'the bag is cut short or corrupt'})

    def mcap(name: str, schema: str, records: List[Tuple[int, bytes]]) -> Path:
        d = tmp / name
        d.mkdir()
        with open(d / f'{name}.mcap', 'wb') as fh:
            w = Writer(fh)
            w.start('ros2', 'test')
            sid = w.register_schema(schema, 'ros2msg', b'string data')
            cid = w.register_channel(f'{c.DEFAULT_NAMESPACE}/{c.RIG_MEASUREMENT.name}', 'cdr',
                                     sid)
            for log_ns, payload in records:
                w.add_message(cid, log_time=log_ns, data=payload, publish_time=log_ns)
            w.finish()
        return d / f'{name}.mcap'

    y = [0.0] * len(c.RIG_MEASUREMENT.channels)
    names = c.RIG_MEASUREMENT.channel_names
    records = [(c.stamp_to_ns(k), encode_joint_state(c.stamp_to_ns(k), names, y))
               for k in range(100)]
    records[40] = (records[40][0] + 28 * 3600 * 10**9, records[40][1])     # a rogue log time
    records[50] = (records[50][0], bytes(range(256)))                     # no JointState
    records[60] = (records[60][0], b'')
    out['bad records'] = (mcap('bad_records', c.RECORD_TYPE, records), {
        'rc': 0, 'replayed': 97, 'dropped': '2 messages (unreadable), 1 messages (bad log time)'})
    text = [(c.stamp_to_ns(k), b'\x00\x01\x00\x00\x06\x00\x00\x00hello\x00') for k in range(50)]
    out['String data under the JointState schema'] = (
        mcap('lying_schema', c.RECORD_TYPE, text),
        {'rc': 2, 'err': 'no readable message to replay (left out 50 messages (unreadable))'})
    out['wrong schema'] = (mcap('wrong_schema', 'std_msgs/msg/String', text), {
        'rc': 2, 'err': 'no contract topic in the bag (topics: /hoist/rig/measurement '
                        '(std_msgs/msg/String))'})
    return out


def test_replay_of_corrupt_bags_replays_what_is_readable_and_says_what_is_not(procs, tmp_path):
    """Cut short, garbage bytes, bad records, a schema that lies and a wrong schema: every
    replay ends (no hang, no traceback) with the exit status and the words expected."""
    from hoist_bags.bag_reader import BagSource

    bags = _corrupt_bags(tmp_path)
    started = {name: procs.start('hoist-replay', name=name.replace(' ', '_'),
                                 args=[str(path), '--rate', '8', '--delay', '0'])
               for name, (path, _) in bags.items()}
    for name, p in started.items():
        try:
            rc = p.wait(TIMEOUT_S)
        except Exception:                           # a hang is the failure looked for
            raise AssertionError(f'{name}: still running after {TIMEOUT_S} s:\n'
                                 f'{procs.output(p)[-3000:]}') from None
        out = procs.output(p)
        want = bags[name][1]
        assert rc == want['rc'], (name, out[-3000:])
        assert 'Traceback' not in out, (name, out[-3000:])
        for key in ('warn', 'err'):
            if key in want:
                assert want[key] in out, (name, out[-3000:])
        if 'replayed' in want:
            assert f'replayed rig/measurement {want["replayed"]},' in out, (name, out)
            assert f'; left out {want["dropped"]} of the bag' in out, (name, out)
        if name == 'cut short':      # everything before the cut, none of what is after
            readable = sum(1 for t, _, _ in BagSource(bags[name][0]).messages()
                           if t is c.RIG_MEASUREMENT)
            assert 0 < readable < 2000
            assert f'replayed rig/measurement {readable},' in out, out
        if rc == 0:                  # one line at the end, at most one a second before it
            assert len(refusal_times(out, 'replayed ')) == 1, out
            if 'so far' in out:
                assert_rate_limited(out, r'left out .* so far')
