"""Unit tests of the UDP packet layout and its validation (pure, no sockets)."""

import struct
import zlib

import numpy as np
import pytest

from hoist_plant import udp_protocol as up
from hoist_plant.fake_target import INJECTED_FAULTS, corrupt
from hoist_msgs_py.contract import RIG_MEASUREMENT


def _y(k=3):
    return np.arange(len(RIG_MEASUREMENT.channels), dtype=float) * 1.5 + k


def test_layout_sizes_match_the_documented_table():
    assert up.HEADER.size == 24
    assert up.packet_bytes(up.Kind.MEASUREMENT) == 24 + 8 * 19 + 4 == 180
    assert up.packet_bytes(up.Kind.COMMAND) == 24 + 16 + 4 == 44
    assert up.packet_bytes(up.Kind.RESET) == 28
    assert up.packet_bytes(up.Kind.INFO) == 24 + 24 + 4


def test_measurement_round_trip_is_exact_and_little_endian():
    y = _y()
    y[0] = np.nextafter(1234.5, 2e3)
    data = up.pack_measurement(0xDEADBEEF, 7, 42, y, up.Flag.PROFILE_DONE)
    assert data[:4] == b'HRIG'
    magic, ver, kind, flags, session, seq, k = struct.unpack_from('<4sBBHIIq', data)
    assert (ver, kind, flags, session, seq, k) == (1, 3, 1, 0xDEADBEEF, 7, 42)
    assert struct.unpack_from('<d', data, 24)[0] == y[0]
    assert struct.unpack_from('<I', data, len(data) - 4)[0] == zlib.crc32(data[:-4])
    p = up.unpack(data)
    assert p.kind == up.Kind.MEASUREMENT and p.sample == 42 and p.sequence == 7
    assert p.flags & up.Flag.PROFILE_DONE
    np.testing.assert_array_equal(p.values, y)


def test_command_and_info_round_trip():
    p = up.unpack(up.pack_command(5, 9, 11, np.array([-3.25, 10.0])))
    assert (p.kind, p.sample) == (up.Kind.COMMAND, 11)
    np.testing.assert_array_equal(p.values, [-3.25, 10.0])
    nan = up.unpack(up.pack_command(5, 9, 11, np.array([np.nan, 1.0])))
    assert np.isnan(nan.values[0])      # the protocol carries NaN; the rig node rejects it
    i = up.unpack(up.pack_info(5, 0, 1e-3, None))
    assert (i.dt_s, i.n_steps, i.n_channels) == (1e-3, -1, 19)
    assert up.unpack(up.pack_info(5, 0, 1e-3, 500)).n_steps == 500


def test_pack_refuses_wrong_value_counts():
    with pytest.raises(up.ProtocolError, match='19 values'):
        up.pack_measurement(1, 0, 0, np.zeros(18))
    with pytest.raises(up.ProtocolError, match='2 voltages'):
        up.pack_command(1, 0, 0, np.zeros(3))


@pytest.mark.parametrize('mutate, reason', [
    (lambda d: d[:10], up.Reject.LENGTH),
    (lambda d: d[:-8], up.Reject.LENGTH),
    (lambda d: d + b'\0', up.Reject.LENGTH),
    (lambda d: b'XXXX' + d[4:], up.Reject.MAGIC),
    (lambda d: d[:4] + b'\x02' + d[5:], up.Reject.VERSION),
    (lambda d: d[:5] + b'\x63' + d[6:], up.Reject.KIND),
    (lambda d: d[:30] + bytes([d[30] ^ 0x10]) + d[31:], up.Reject.CHECKSUM),
    (lambda d: d[:-1] + bytes([d[-1] ^ 1]), up.Reject.CHECKSUM),
])
def test_unpack_rejects_with_the_reason(mutate, reason):
    data = up.pack_measurement(1, 0, 0, _y())
    with pytest.raises(up.ProtocolError) as exc:
        up.unpack(mutate(data))
    assert exc.value.reason == reason


def test_validator_counts_each_reason_and_sequence_rules():
    v = up.PacketValidator([up.Kind.MEASUREMENT])
    v.start_session(77)
    good = [up.pack_measurement(77, s, s, _y(s)) for s in range(6)]
    assert v.check(good[0])[0] == up.Reject.OK
    assert v.check(good[1])[0] == up.Reject.OK
    assert v.check(good[1])[0] == up.Reject.SEQUENCE          # duplicate
    assert v.check(good[0])[0] == up.Reject.SEQUENCE          # out of order
    assert v.check(good[4])[0] == up.Reject.OK                # gap: accepted, 2 lost
    assert v.check(good[3])[0] == up.Reject.SEQUENCE          # late
    assert v.check(up.pack_measurement(78, 5, 5, _y()))[0] == up.Reject.SESSION
    assert v.check(up.pack_command(77, 5, 5, np.zeros(2)))[0] == up.Reject.KIND
    assert v.check(good[5][:-1] + b'\0')[0] == up.Reject.CHECKSUM
    d = v.diagnostics('rx_')
    assert d['rx_accepted'] == 3 and d['rx_lost'] == 2
    assert d['rx_rejected_sequence'] == 3 and d['rx_rejected_session'] == 1
    assert d['rx_rejected_kind'] == 1 and d['rx_rejected_checksum'] == 1
    assert d['rx_rejected'] == 6 and d['rx_rejected_length'] == 0
    assert 'checksum' in v.last_error


def test_sequence_wraps_at_32_bits():
    assert up.seq_newer(0, 0xFFFFFFFF) == 1
    assert up.seq_newer(0xFFFFFFFF, 0) == -1
    v = up.PacketValidator([up.Kind.MEASUREMENT])
    v.start_session(1, last_sequence=0xFFFFFFFE)
    assert v.check(up.pack_measurement(1, 0xFFFFFFFF, 0, _y()))[0] == up.Reject.OK
    assert v.check(up.pack_measurement(1, 0, 1, _y()))[0] == up.Reject.OK
    assert v.lost == 0
    s = up.Sequencer(0xFFFFFFFF)
    assert (s.next(), s.next()) == (0xFFFFFFFF, 0)


def test_no_session_rejects_everything_but_reset_probe():
    v = up.PacketValidator([up.Kind.RESET, up.Kind.COMMAND])
    assert v.check(up.pack_command(3, 0, 0, np.zeros(2)))[0] == up.Reject.SESSION
    r, p = v.check(up.pack_reset(3, 0), any_session=True)
    assert r == up.Reject.OK and p.kind == up.Kind.RESET and p.session == 3


@pytest.mark.parametrize('fault, reason', INJECTED_FAULTS)
def test_injected_faults_are_rejected_for_the_named_reason(fault, reason):
    prev = up.pack_measurement(9, 4, 4, _y(4))
    good = up.pack_measurement(9, 5, 5, _y(5))
    v = up.PacketValidator([up.Kind.MEASUREMENT])
    v.start_session(9)
    assert v.check(prev)[0] == up.Reject.OK
    assert v.check(corrupt(fault, good, prev))[0] == reason
    assert v.check(good)[0] == up.Reject.OK


def _doc_rows(title):
    import pathlib
    import re

    doc = pathlib.Path(__file__).resolve().parents[2] / 'docs' / 'udp-protocol.md'
    text = doc.read_text()
    section = text.split(title, 1)[1].split('\n## ', 1)[0]
    return [[c.strip() for c in line.strip().strip('|').split('|')]
            for line in section.splitlines()
            if line.startswith('|') and not re.match(r'^\|[-:| ]+\|$', line)][1:]


def test_docs_measurement_table_matches_the_code():
    rows = [r for r in _doc_rows('## Measurement payload') if r[1]]
    assert len(rows) == up.N_MEASUREMENT
    for j, (offset, index, name, unit) in enumerate(rows):
        ch = RIG_MEASUREMENT.channels[j]
        assert (int(offset), int(index), name.strip('`'), unit) == (
            up.HEADER.size + 8 * j, j, ch.name, ch.unit)


def test_docs_kind_table_matches_the_code():
    for name, value, _, _, total, _ in _doc_rows('## Kinds'):
        kind = up.Kind[name.strip('`')]
        assert int(value) == kind.value
        assert int(total) == up.packet_bytes(kind)
