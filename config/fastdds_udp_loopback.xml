<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS participant of controller_node under ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST:
  UDP on the loopback interface only, no shared memory (hydraulic_arc.nodes.realtime,
  keep_off_shared_memory). The same reach as rmw_fastrtps's LOCALHOST setting (unicast
  discovery to 127.0.0.1, up to 32 participants on the host, no multicast), without its
  shared-memory transport: a process stopped while it holds a shared-memory port's lock
  makes every writer to that port wait inside publish(), and rclpy holds the GIL there
  (docs/realtime.md, "Shared memory and a stopped process").
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>hydraulic_arc_udp_loopback</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList><address>127.0.0.1</address></interfaceWhiteList>
      <maxInitialPeersRange>32</maxInitialPeersRange>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="hydraulic_arc_udp_loopback" is_default_profile="true">
    <rtps>
      <builtin>
        <metatrafficUnicastLocatorList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </metatrafficUnicastLocatorList>
        <initialPeersList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </initialPeersList>
      </builtin>
      <defaultUnicastLocatorList>
        <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
      </defaultUnicastLocatorList>
      <userTransports><transport_id>hydraulic_arc_udp_loopback</transport_id></userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
