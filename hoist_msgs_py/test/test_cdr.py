"""The one CDR codec against the rosbags typestore and rclpy.serialization."""

import numpy as np
import pytest

from hoist_msgs_py.cdr import (CdrError, decode_joint_state, decode_joint_states, encode_clock,
                               encode_joint_state, cdr_stamp_ns)
from hoist_msgs_py.contract import RECORD_TOPICS, RIG_MEASUREMENT, TDO_ESTIMATE

STAMP_NS = 12_345_000_007


def _values(topic, seed=0):
    rng = np.random.default_rng(seed)
    v = rng.normal(size=len(topic.channels)) * 1e4
    v[0] = -0.0
    return v


@pytest.fixture(scope='module')
def typestore():
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


def _rosbags_msg(ts, topic, values, stamp_ns=STAMP_NS):
    Time = ts.types['builtin_interfaces/msg/Time']
    Header = ts.types['std_msgs/msg/Header']
    JointState = ts.types['sensor_msgs/msg/JointState']
    sec, nsec = divmod(stamp_ns, 1_000_000_000)
    return JointState(header=Header(stamp=Time(sec=sec, nanosec=nsec), frame_id=''),
                      name=list(topic.channel_names), position=np.asarray(values),
                      velocity=np.zeros(0), effort=np.zeros(0))


@pytest.mark.parametrize('topic', RECORD_TOPICS, ids=lambda t: t.name)
def test_round_trip_against_the_rosbags_typestore(typestore, topic):
    values = _values(topic)
    msg = _rosbags_msg(typestore, topic, values)
    data = encode_joint_state(STAMP_NS, topic.channel_names, values)
    assert data == bytes(typestore.serialize_cdr(msg, 'sensor_msgs/msg/JointState'))
    back = typestore.deserialize_cdr(data, 'sensor_msgs/msg/JointState')
    assert list(back.name) == list(topic.channel_names)
    np.testing.assert_array_equal(back.position, values)
    assert back.header.stamp.sec * 1_000_000_000 + back.header.stamp.nanosec == STAMP_NS
    stamp, names, got, _ = decode_joint_state(data)
    assert (stamp, names) == (STAMP_NS, topic.channel_names)
    np.testing.assert_array_equal(got, values)
    assert np.signbit(got[0])                     # bit for bit, -0.0 included
    # big endian, as another rmw may write it: the decoder reads it too
    big = bytes(typestore.serialize_cdr(msg, 'sensor_msgs/msg/JointState',
                                        little_endian=False))
    stamp, names, got, _ = decode_joint_state(big)
    assert stamp == STAMP_NS and names == topic.channel_names
    np.testing.assert_array_equal(got, values)


def test_round_trip_against_rclpy_serialization():
    from builtin_interfaces.msg import Time
    from rclpy.serialization import deserialize_message, serialize_message
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

    for topic in RECORD_TOPICS:
        values = _values(topic, 1)
        data = encode_joint_state(STAMP_NS, topic.channel_names, values)
        msg = deserialize_message(data, JointState)
        assert list(msg.name) == list(topic.channel_names)
        np.testing.assert_array_equal(msg.position, values)
        assert list(msg.velocity) == [] and list(msg.effort) == [] and msg.header.frame_id == ''
        assert msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec == STAMP_NS
        wire = serialize_message(msg)
        # the same layout: rclpy (Fast CDR) leaves its padding bytes unset and may append a
        # few trailing bytes, so the fields agree, not every byte
        assert wire[:16] == data[:16]
        stamp, names, got, off = decode_joint_state(wire)
        assert off == decode_joint_state(data)[3]
        assert wire[off:off + 8 * len(values)] == data[off:off + 8 * len(values)]
        assert stamp == STAMP_NS and names == topic.channel_names
        np.testing.assert_array_equal(got, values)
    clock = Clock(clock=Time(sec=3, nanosec=7))
    assert serialize_message(clock) == encode_clock(3_000_000_007)
    assert cdr_stamp_ns(encode_clock(3_000_000_007)) == 3_000_000_007


def test_batch_decoding_equals_one_by_one_and_takes_mixed_layouts():
    topic = TDO_ESTIMATE
    datas = [encode_joint_state(k * 1_000_000, topic.channel_names, [k, -k]) for k in range(50)]
    # one message with a frame id: another layout, parsed on the slow path
    from rosbags.typesys import Stores, get_typestore
    ts = get_typestore(Stores.ROS2_JAZZY)
    odd = _rosbags_msg(ts, topic, [7.0, 8.0], 50_000_000)
    odd.header.frame_id = 'rig'
    datas.append(bytes(ts.serialize_cdr(odd, 'sensor_msgs/msg/JointState')))
    stamps, values = decode_joint_states(datas, topic.channel_names)
    assert stamps.tolist() == [k * 1_000_000 for k in range(51)]
    np.testing.assert_array_equal(values[:50, 0], np.arange(50.0))
    np.testing.assert_array_equal(values[50], [7.0, 8.0])


def test_malformed_and_foreign_messages_are_named():
    with pytest.raises(CdrError, match='not a CDR message'):
        decode_joint_state(b'\x01\x02')
    data = encode_joint_state(0, RIG_MEASUREMENT.channel_names, _values(RIG_MEASUREMENT))
    with pytest.raises(CdrError, match='message 1 is not a JointState record'):
        decode_joint_states([data, data[:40]], RIG_MEASUREMENT.channel_names)
    with pytest.raises(CdrError, match='message 0 has channels'):
        decode_joint_states([data], TDO_ESTIMATE.channel_names)
    with pytest.raises(CdrError, match='too short'):
        cdr_stamp_ns(b'\x00\x01')
