<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS 2.14 profile of the cndsc nodes in a run across hosts
     (cndsc_runtime.dds.use_fastdds_profile with CNDSC_FASTDDS_TRANSPORT=udp): UDPv4 is the only
     transport. Without it Fast DDS also adds its shared-memory transport, and two "hosts" that
     share /dev/shm (network namespaces, containers on one machine) would exchange every sample
     through shared memory, never over the link between them. The writers' heartbeat is that
     of fastdds_profile.xml (0.5 s). Discovery (peers, range) comes from ROS_STATIC_PEERS and
     ROS_AUTOMATIC_DISCOVERY_RANGE. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>cndsc_udpv4</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="cndsc_udp_participant" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>cndsc_udpv4</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
  <data_writer profile_name="cndsc_data_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod><sec>0</sec><nanosec>500000000</nanosec></heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
