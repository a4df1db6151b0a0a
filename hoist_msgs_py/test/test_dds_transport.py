"""The transport policy of hoist processes (UDP, never Fast DDS shared memory)."""

import xml.etree.ElementTree as ET

import pytest

from hoist_msgs_py import dds_transport

NS = {'f': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}


def test_localhost_becomes_the_loopback_udp_profile():
    env = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'ROS_DOMAIN_ID': '5'}  # starts no node
    line = dds_transport.configure(env)
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SYSTEM_DEFAULT'
    assert env[dds_transport.PROFILE_ENV] == dds_transport.localhost_profile_path()
    assert env['ROS_DOMAIN_ID'] == '5'
    assert 'UDP on 127.0.0.1' in line


@pytest.mark.parametrize('discovery', ['', 'SUBNET', 'subnet'])
def test_subnet_or_unset_drops_shared_memory(discovery):
    env = {'ROS_AUTOMATIC_DISCOVERY_RANGE': discovery} if discovery else {}
    dds_transport.configure(env)
    assert env['FASTDDS_BUILTIN_TRANSPORTS'] == 'UDPv4'
    assert dds_transport.PROFILE_ENV not in env


@pytest.mark.parametrize('key', ['FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_BUILTIN_TRANSPORTS',
                                 'ROS_STATIC_PEERS', 'FASTDDS_DEFAULT_PROFILES_FILE'])
def test_a_users_own_fast_dds_configuration_is_left_alone(key):
    env = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', key: 'mine'}
    before = dict(env)
    assert key in dds_transport.configure(env)
    assert env == before


def test_middleware_policy_and_a_bad_policy():
    env = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'HOIST_DDS_TRANSPORT': 'middleware'}
    before = dict(env)
    dds_transport.configure(env)
    assert env == before
    with pytest.raises(ValueError, match='HOIST_DDS_TRANSPORT.*shm.*udp or middleware'):
        dds_transport.configure({'HOIST_DDS_TRANSPORT': 'shm'})


def test_configure_twice_is_configure_once():
    env = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    dds_transport.configure(env)
    once = dict(env)
    dds_transport.configure(env)
    assert env == once


def test_the_packaged_profile_is_udp_on_loopback_only():
    root = ET.parse(dds_transport.localhost_profile_path()).getroot()
    transports = root.findall('.//f:transport_descriptor', NS)
    assert [t.find('f:type', NS).text for t in transports] == ['UDPv4']
    assert [a.text for a in transports[0].findall('f:interfaceWhiteList/f:address', NS)] == [
        '127.0.0.1']
    participant = root.find('.//f:participant', NS)
    assert participant.get('is_default_profile') == 'true'
    assert participant.find('.//f:useBuiltinTransports', NS).text == 'false'
    peers = participant.findall('.//f:initialPeersList//f:address', NS)
    assert [p.text for p in peers] == ['127.0.0.1']
    assert participant.find('.//f:metatrafficMulticastLocatorList', NS) is None
