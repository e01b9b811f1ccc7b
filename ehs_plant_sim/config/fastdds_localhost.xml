<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS profile for the project's graphs: UDPv4 on the loopback interface only.
     No shared-memory transport: segments left in /dev/shm by a killed process can leave a
     new participant deaf on a stale port, which stalled lockstep episodes. Loopback UDP costs
     the same round trip here (~500 us between processes). ./ehs points
     FASTRTPS_DEFAULT_PROFILES_FILE at this file. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>ehs_loopback_udp</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList>
        <address>127.0.0.1</address>
      </interfaceWhiteList>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="ehs_loopback" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>ehs_loopback_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
