<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS 2.14 profile of the cndsc nodes (cndsc_runtime.dds.use_fastdds_profile): only the
     writers' heartbeat period changes, from Fast DDS's 3 s to 0.5 s. A reliable sample a
     reader missed (a full shared-memory port while the recorder is busy) is repaired after
     the writer's next heartbeat; with 3 s a node stopped in between took the repair with it,
     and the recorder lacked its last messages. 50 ms worked too, but the more traffic, the
     likelier a peer is killed holding its shared-memory port's lock (see
     orchestration.HURRIED_STOP_GRACE_S). ROS QoS (history, depth, reliability, durability)
     still comes from the code. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <data_writer profile_name="cndsc_data_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod><sec>0</sec><nanosec>500000000</nanosec></heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
