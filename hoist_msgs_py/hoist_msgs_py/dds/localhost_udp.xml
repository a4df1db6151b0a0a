<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS profile of the hoist graph on one host: UDP over the loopback interface only, no
  shared-memory transport, no multicast. Applied by hoist_msgs_py.dds_transport in place of
  ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, whose rmw_fastrtps configuration always adds the
  shared-memory transport (docs/real-rig.md, "A dead peer and the shared-memory transport").
  Discovery: unicast to the 32 participant ports of 127.0.0.1, as rmw_fastrtps does for
  LOCALHOST (maxInitialPeersRange 32).
  Over UDP a reader that falls behind loses datagrams when its socket buffer is full (the
  kernel's default is 208 KiB, about 300 samples): the buffers are asked for 4 MiB (the kernel
  caps them at net.core.rmem_max / wmem_max), and reliable writers send a heartbeat every
  50 ms instead of 3 s, so that a lost sample is repaired within tens of milliseconds.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>hoist_udp_loopback</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList><address>127.0.0.1</address></interfaceWhiteList>
        <maxInitialPeersRange>32</maxInitialPeersRange>
        <sendBufferSize>4194304</sendBufferSize>
        <receiveBufferSize>4194304</receiveBufferSize>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="hoist_localhost_udp" is_default_profile="true">
      <rtps>
        <builtin>
          <metatrafficUnicastLocatorList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </metatrafficUnicastLocatorList>
          <initialPeersList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </initialPeersList>
        </builtin>
        <userTransports><transport_id>hoist_udp_loopback</transport_id></userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
    <data_writer profile_name="hoist_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod><sec>0</sec><nanosec>50000000</nanosec></heartbeatPeriod>
      </times>
    </data_writer>
  </profiles>
</dds>
