<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>bags</name>
  <version>0.1.0</version>
  <description>Recording, playback, analysis and recovery of rosbag2 (MCAP) bags of the HA/EHA actuation simulation.</description>
  <maintainer email="dev@example.com">actuation-sim developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>interfaces</exec_depend>
  <exec_depend>actuation_core</exec_depend>
  <exec_depend>ha_plant</exec_depend>
  <exec_depend>eha_plant</exec_depend>
  <exec_depend>surface_plant</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
