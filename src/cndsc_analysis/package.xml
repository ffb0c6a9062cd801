<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>cndsc_analysis</name>
  <version>0.1.0</version>
  <description>ROS-free layer of cndsc: the run model of a recorded bag (reader shaped like rosbags AnyReader), recovery of a bag whose recorder died, metrics, the paper's figures and the A/B and re-evaluation reports. Importable with no rclpy installed.</description>
  <maintainer email="cndsc@example.org">cndsc developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>cndsc_core</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- rosbags and mcap have no rosdep keys: pip install rosbags==0.11.9 mcap==1.6.0 -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
