<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>wiros_bearing</name>
  <version>0.1.0</version>
  <description>`ros2 run wiros_bearing bearing_node`: the bearing node: CSI to calibrated angle of arrival / departure, profile images. The code is in the wiros package.</description>
  <maintainer email="wiros@example.com">wiros developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>wiros</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rf_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
