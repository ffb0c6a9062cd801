<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>cndsc_tools</name>
  <version>0.1.0</version>
  <description>The tools layer of cndsc (no rclpy import): experiment specification and checks, parameter presets, output directories, and the one process-supervision module that starts node graphs on leased ROS domains and stops them cleanly.</description>
  <maintainer email="cndsc@example.org">cndsc developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>cndsc_core</exec_depend>
  <exec_depend>cndsc_analysis</exec_depend>
  <!-- started as processes by name: -->
  <exec_depend>cndsc_runtime</exec_depend>
  <exec_depend>cndsc_plant</exec_depend>
  <exec_depend>cndsc_reference</exec_depend>
  <exec_depend>cndsc_controller</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
