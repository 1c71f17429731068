<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>kidnapped</name>
  <version>0.1.0</version>
  <description>`ros2 run kidnapped localizer`: the kidnapped-robot localizer: AP triangulation of a lost robot, published as an initial pose. The code is in the wiros package.</description>
  <maintainer email="wiros@example.com">wiros developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>wiros</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rf_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
