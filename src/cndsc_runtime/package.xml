<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>cndsc_runtime</name>
  <version>0.1.0</version>
  <description>The rclpy layer every cndsc node shares: message conversion, parameters with descriptors, the start-up handshake, the node main loop with the Jazzy shutdown pattern, the Fast DDS profile, the MCAP recorder node, and the feeder node that replays a recorded run's inputs to a controller.</description>
  <maintainer email="cndsc@example.org">cndsc developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>cndsc_interfaces</exec_depend>
  <exec_depend>cndsc_core</exec_depend>
  <exec_depend>cndsc_analysis</exec_depend>
  <!-- rosbags (recorder) has no rosdep key: pip install rosbags==0.11.9 -->
  <!-- foxglove-sdk (the recorder's live view, optional) neither: pip install foxglove-sdk==0.30.3 -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
