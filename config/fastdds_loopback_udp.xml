<?xml version="1.0" encoding="UTF-8" ?>
<!-- Loopback UDP only, no shared memory: for a subscriber that may be SIGKILLed and restarted
     beside publishers that live on. Over Fast DDS's shared-memory transport such a restarted
     subscriber can match its publishers and yet receive nothing (eProsima/Fast-DDS#5053,
     #2811); test_bloom_map_restart saw it about one run in four on a loaded machine. The bloom
     mapper's inputs (detections, camera_info, tf) are small, so UDP costs it nothing. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>udp_lo</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList>
        <address>127.0.0.1</address>
      </interfaceWhiteList>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="loopback_udp_only" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>udp_lo</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
