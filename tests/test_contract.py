"""The topic contract: names, channel uniqueness, record round trip, namespace resolution."""

import numpy as np
import pytest

from hoist_msgs_py import contract
from hoist_msgs_py.records import RecordError, from_msg, sample_of, to_msg


def test_channel_names_unique_and_units_given():
    for topic in contract.RECORD_TOPICS:
        names = topic.channel_names
        assert len(names) == len(set(names)), topic.name
        assert all(c.unit for c in topic.channels), topic.name
        assert topic.msg_type == 'sensor_msgs/msg/JointState'
    assert len({t.name for t in contract.ALL_TOPICS}) == len(contract.ALL_TOPICS)


def test_no_deprecated_multiarray_anywhere():
    assert all('MultiArray' not in t.msg_type for t in contract.ALL_TOPICS)


def test_record_round_trip_is_exact():
    topic = contract.RIG_MEASUREMENT
    values = np.random.default_rng(3).normal(size=len(topic.channels)) * 1e5
    msg = to_msg(topic, contract.stamp_to_ns(12345), values)
    stamp_ns, back = from_msg(topic, msg)
    assert stamp_ns == 12_345_000_000
    assert sample_of(msg) == 12345
    np.testing.assert_array_equal(back, values)


def test_record_with_wrong_channels_is_refused_with_names():
    msg = to_msg(contract.VALVE_COMMAND, 0, [1.0, 2.0])
    msg.name = ['valve_voltage_2', 'valve_voltage_1']
    with pytest.raises(RecordError, match='differ from the contract'):
        from_msg(contract.VALVE_COMMAND, msg)
    with pytest.raises(RecordError, match='2 channels'):
        to_msg(contract.VALVE_COMMAND, 0, [1.0])


def test_non_finite_values_refused_on_request():
    msg = to_msg(contract.VALVE_COMMAND, 0, [float('nan'), 0.0])
    from_msg(contract.VALVE_COMMAND, msg)
    with pytest.raises(RecordError, match='valve_voltage_1'):
        from_msg(contract.VALVE_COMMAND, msg, require_finite=True)


def test_namespace_resolution():
    names = contract.topics_by_name('/rig2')
    assert '/rig2/rig/measurement' in names
    assert '/clock' in names and '/diagnostics' in names
    assert contract.RIG_MEASUREMENT.index('tension_2') == 1
    with pytest.raises(KeyError, match='no channel'):
        contract.RIG_MEASUREMENT.index('tension_3')


def test_status_names_follow_the_diagnostic_updater_convention_and_are_unique():
    c = contract

    names = [s.name for s in c.STATUSES]
    assert len(set(names)) == len(names)
    assert c.RIG_STATUS.name == 'rig: safety'
    for s in c.STATUSES:
        assert s.name == f'{s.node}: {s.task}' and '/' not in s.name
    assert c.DIAGNOSTIC_PERIOD_S == 1.0


def test_levels_are_the_diagnostic_status_bytes():
    from diagnostic_msgs.msg import DiagnosticStatus

    from hoist_msgs_py.node_runtime import status
    c = contract

    for name, byte in (('ok', DiagnosticStatus.OK), ('warn', DiagnosticStatus.WARN),
                       ('error', DiagnosticStatus.ERROR), ('stale', DiagnosticStatus.STALE)):
        st = status('rig', 'safety', name, 'm', {'x': 1.5}, hardware_id='udp://h:1')
        assert st.level == byte and c.level_of(st.level) == c.Level[name.upper()]
        assert st.name == 'rig: safety' and st.hardware_id == 'udp://h:1'
    assert c.level_of(2) is c.Level.ERROR
    with pytest.raises(ValueError):
        c.level_of(b'\x07')
    with pytest.raises(ValueError, match='hardware_id'):
        status('rig', 'safety', 'ok', 'm', {}, hardware_id='')
    with pytest.raises(ValueError, match='level'):
        status('rig', 'safety', 'fine', 'm', {}, hardware_id='x')
