<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>wiros</name>
  <version>0.1.0</version>
  <description>
    wiros Python code (the wiros library, the ROS nodes' modules and the kidnapped, wiros_slam and iot_mapping apps)
    and the `wiros` command line. The ROS packages wiros_csi, wiros_bearing, wiros_sim, kidnapped, wiros_slam and
    iot_mapping install the node executables and depend on this one.
  </description>
  <maintainer email="wiros@example.com">wiros developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rf_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-paramiko</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <!-- gtsam 4.3 (its Python bindings) and rosbags have no rosdep key that provides them: they come from pip,
       pinned in requirements.txt (docs/colcon.md). -->

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
