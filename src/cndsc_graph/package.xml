<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>cndsc_graph</name>
  <version>0.1.0</version>
  <description>Shared pieces of the cndsc node graph: topic table, message conversion, node support, the MCAP recorder node and the bag reader.</description>
  <maintainer email="cndsc@example.org">cndsc developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>cndsc_core</exec_depend>
  <!-- rosbags (recorder, bag reader) has no rosdep key: pip install rosbags==0.11.9 -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
