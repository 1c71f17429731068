<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>iot_mapping</name>
  <version>0.1.0</version>
  <description>`ros2 run iot_mapping iot_mapper`: the IoT mapper: locates every WiFi device the robot hears. The code is in the wiros package.</description>
  <maintainer email="wiros@example.com">wiros developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>wiros</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rf_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
