<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>cndsc_bench</name>
  <version>0.1.0</version>
  <description>Benchmarks of the cndsc node graph, apart from the runtime the graph needs: the raw rclpy ping-pong, the skeleton graph (the graph's topics and callbacks computing nothing), the real-time load harness and the make bench suite.</description>
  <maintainer email="cndsc@example.org">cndsc developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>cndsc_core</exec_depend>
  <exec_depend>cndsc_runtime</exec_depend>
  <exec_depend>cndsc_tools</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
