<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ehs_rig</name>
  <version>0.1.0</version>
  <description>Rig layer: the safety supervisor, the rig driver interface, the UDP protocol, the rig node base and the hardware bridge node.</description>
  <maintainer email="ehs@example.org">EHS maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>ehs_common</exec_depend>
  <exec_depend>ehs_interfaces</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
