<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS (rclpy's default middleware) with 4 MiB UDP socket buffers. With the default
     buffers a Fast DDS reader drops most 600x400 rgb8 frames (720 kB, ~11 UDP datagrams of
     64 kB each) arriving at 30 Hz. Use it with
       export FASTDDS_DEFAULT_PROFILES_FILE=launch_scripts/fastdds_big_buffers.xml
     (older Fast DDS reads FASTRTPS_DEFAULT_PROFILES_FILE). -->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>udp_big_buffers</transport_id>
        <type>UDPv4</type>
        <sendBufferSize>4194304</sendBufferSize>
        <receiveBufferSize>4194304</receiveBufferSize>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="cartpole_big_udp_buffers" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>udp_big_buffers</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
        <sendSocketBufferSize>4194304</sendSocketBufferSize>
        <listenSocketBufferSize>4194304</listenSocketBufferSize>
      </rtps>
    </participant>
  </profiles>
</dds>
