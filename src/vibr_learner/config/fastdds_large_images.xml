<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS (rmw_fastrtps_cpp, ROS 2 Jazzy) profile for images larger than 512 KiB between
  processes on one host, e.g. 640x480 rgb8 (900 KiB) from a camera driver to the policy node.

  Fast DDS's default shared-memory segment is 512 KiB; a larger message falls back to UDP
  fragments, and a best-effort (sensor-data QoS) subscription loses every image one of whose
  fragments overflowed the socket buffer: measured here, 60-75 of 100 such images were lost at
  20 Hz, 0 of 100 with this profile. It gives shared memory a 16 MiB segment, keeps UDP (for
  discovery and other hosts) with 4 MiB socket buffers, and limits UDP to the loopback
  interface. For cameras on another host, drop the whitelist and raise net.core.rmem_max.

  Use: export FASTRTPS_DEFAULT_PROFILES_FILE=<this file>   (Fast DDS 2.x reads that variable)
  in every process of the camera -> policy path.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>shm_large_images</transport_id>
      <type>SHM</type>
      <segment_size>16777216</segment_size>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>udp_loopback</transport_id>
      <type>UDPv4</type>
      <sendBufferSize>4194304</sendBufferSize>
      <receiveBufferSize>4194304</receiveBufferSize>
      <interfaceWhiteList>
        <address>127.0.0.1</address>
      </interfaceWhiteList>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="large_images" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>shm_large_images</transport_id>
        <transport_id>udp_loopback</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
