<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>wiros_sim</name>
  <version>0.1.0</version>
  <description>`ros2 run wiros_sim virtual_router`: the virtual RT-AC86U router: simulated nexmon UDP datagrams and the SSH command surface, on loopback. The code is in the wiros package.</description>
  <maintainer email="wiros@example.com">wiros developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>wiros</exec_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
