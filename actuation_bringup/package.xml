<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>actuation_bringup</name>
  <version>0.1.0</version>
  <description>Launch files (Python and XML) that start the whole HA/EHA system: plants, controller, recorder, FCC emulator.</description>
  <maintainer email="dev@example.com">actuation-sim developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>launch_xml</exec_depend>
  <exec_depend>actuation_core</exec_depend>
  <exec_depend>surface_plant</exec_depend>
  <exec_depend>ha_plant</exec_depend>
  <exec_depend>eha_plant</exec_depend>
  <exec_depend>sync_controller</exec_depend>
  <exec_depend>bags</exec_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
