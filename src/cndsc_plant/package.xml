<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>cndsc_plant</name>
  <version>0.1.0</version>
  <description>Plant simulator node of cndsc: a strict-feedback plant (paper examples 1-3 or user f_i, g_i) stepping in lockstep or in real time; publishes /clock, /plant/state, /plant/truth.</description>
  <maintainer email="cndsc@example.org">cndsc developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>cndsc_core</exec_depend>
  <exec_depend>cndsc_runtime</exec_depend>
  <exec_depend>cndsc_interfaces</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
