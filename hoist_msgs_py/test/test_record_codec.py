"""The serialized records of the hot path (RecordCodec) against the codec and from_msg."""

import math

import numpy as np
import pytest

from hoist_msgs_py.cdr import encode_joint_state
from hoist_msgs_py.contract import RECORD_TOPICS, RIG_MEASUREMENT, TDO_ESTIMATE, VALVE_COMMAND
from hoist_msgs_py.node_runtime import SampleIntake
from hoist_msgs_py.records import RecordCodec, RecordError, from_msg, stamp_text, to_msg

STAMP_NS = 12_345_000_007


def _values(topic, seed=0):
    v = np.random.default_rng(seed).normal(size=len(topic.channels)) * 1e4
    v[0] = -0.0
    return v


@pytest.mark.parametrize('topic', RECORD_TOPICS, ids=lambda t: t.name)
def test_encode_is_the_codec_bytes_and_reads_back_bit_for_bit(topic):
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import JointState

    codec = RecordCodec(topic)
    v = _values(topic)
    data = codec.encode(STAMP_NS, v)
    assert data == encode_joint_state(STAMP_NS, topic.channel_names, v)
    assert codec.encode(STAMP_NS, v.tolist()) == data
    back = deserialize_message(data, JointState)
    stamp, got = from_msg(topic, back)
    assert stamp == STAMP_NS and got.tobytes() == v.tobytes()
    # rclpy's own bytes (other padding, trailing bytes) read the same way
    stamp, got = codec.decode(serialize_message(to_msg(topic, STAMP_NS, v)))
    assert stamp == STAMP_NS and got.tobytes() == v.tobytes()
    stamp, got = codec.decode(data)
    assert stamp == STAMP_NS and got.tobytes() == v.tobytes() and got.flags.writeable


def _refusal(topic, msg, require_finite=False):
    """The errors of from_msg on a message and of the codec on its rclpy bytes."""
    from rclpy.serialization import serialize_message

    errors = []
    for read in (lambda: from_msg(topic, msg, require_finite=require_finite),
                 lambda: RecordCodec(topic).decode(serialize_message(msg), require_finite)):
        with pytest.raises(RecordError) as info:
            read()
        errors.append(str(info.value))
    return errors


def test_bad_records_are_refused_as_from_msg_refuses_them():
    good = to_msg(VALVE_COMMAND, STAMP_NS, [1.0, 2.0])
    renamed = to_msg(VALVE_COMMAND, STAMP_NS, [1.0, 2.0])
    renamed.name = ['valve_voltage_2', 'valve_voltage_1']
    short = to_msg(VALVE_COMMAND, STAMP_NS, [1.0, 2.0])
    short.position = [1.0]
    framed = to_msg(VALVE_COMMAND, STAMP_NS, [1.0, 2.0])
    framed.header.frame_id = 'elsewhere'           # not the template: the full decoder
    nan = to_msg(VALVE_COMMAND, STAMP_NS, [1.0, math.nan])
    for msg in (renamed, short):
        a, b = _refusal(VALVE_COMMAND, msg)
        assert a == b
    a, b = _refusal(VALVE_COMMAND, nan, require_finite=True)
    assert a == b and 'valve_voltage_2' in a
    from rclpy.serialization import serialize_message
    assert RecordCodec(VALVE_COMMAND).decode(serialize_message(framed))[0] == STAMP_NS
    assert RecordCodec(VALVE_COMMAND).decode(serialize_message(good))[0] == STAMP_NS
    with pytest.raises(RecordError, match='not a JointState record'):
        RecordCodec(VALVE_COMMAND).decode(b'\x00\x01\x00\x00' + b'\xff' * 12)
    with pytest.raises(RecordError, match='3 values for 2 channels'):
        RecordCodec(VALVE_COMMAND).encode(0, [1.0, 2.0, 3.0])
    assert stamp_text(serialize_message(good)) == 'stamp 12 s 345000007 ns'
    assert stamp_text(b'\x00') == 'no stamp: 1 bytes'


def test_the_intake_takes_bytes_as_it_takes_messages():
    codec = RecordCodec(RIG_MEASUREMENT)
    by_msg = SampleIntake(RIG_MEASUREMENT, 1e-3)
    by_bytes = SampleIntake(RIG_MEASUREMENT, 1e-3)
    bad = _values(RIG_MEASUREMENT, 1)
    bad[1] = math.inf
    for k, v in ((0, _values(RIG_MEASUREMENT)), (1, bad), (0, _values(RIG_MEASUREMENT, 2)),
                 (3, _values(RIG_MEASUREMENT, 3))):
        a = by_msg.take(to_msg(RIG_MEASUREMENT, k * 1_000_000, v))
        b = by_bytes.take(codec.encode(k * 1_000_000, v))
        assert (a is None) == (b is None)
        if a is not None:
            assert a[0] == b[0] and a[2] == b[2] and a[1].tobytes() == b[1].tobytes()
            assert by_bytes.stamp_ns == k * 1_000_000
    assert by_msg.as_dict() == by_bytes.as_dict()
    assert by_bytes.malformed == 1 and 'tension_2' in by_bytes.last_error


def test_an_unordered_intake_of_bytes():
    codec = RecordCodec(TDO_ESTIMATE)
    intake = SampleIntake(TDO_ESTIMATE, 1e-3, ordered=False)
    assert [intake.take(codec.encode(k * 1_000_000, [1.0, 2.0]))[0] for k in (3, 1, 1)] == \
        [3, 1, 1]


def test_one_bytes_object_decoded_by_many_codecs_gives_each_its_own_copy():
    first, second = RecordCodec(RIG_MEASUREMENT), RecordCodec(RIG_MEASUREMENT)
    v = _values(RIG_MEASUREMENT, 3)
    data = first.encode(STAMP_NS, v)
    stamp_a, a = first.decode(data, require_finite=True)
    a[:] = 7.0                                  # a consumer writing into its values
    stamp_b, b = second.decode(data, require_finite=True)
    assert stamp_a == stamp_b == STAMP_NS
    assert b.tobytes() == v.tobytes() and b.flags.writeable and b is not a
    # An equal record in another bytes object is decoded afresh, the same.
    assert second.decode(bytes(bytearray(data)))[1].tobytes() == v.tobytes()


@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf])
def test_a_non_finite_value_is_refused_each_time_and_a_huge_one_taken(bad):
    codec = RecordCodec(TDO_ESTIMATE)
    v = np.array([1e308, -1e308])
    assert codec.decode(codec.encode(STAMP_NS, v), require_finite=True)[1].tolist() == v.tolist()
    v[1] = bad
    data = codec.encode(STAMP_NS, v)
    for _ in range(2):
        with pytest.raises(RecordError):
            codec.decode(data, require_finite=True)
    assert math.isnan(codec.decode(data)[1][1]) or math.isinf(codec.decode(data)[1][1])
