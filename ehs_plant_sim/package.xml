<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ehs_plant_sim</name>
  <version>0.1.0</version>
  <description>The simulated electro-hydraulic force rig: the nonlinear plant (eqs 1-5, Table 1), its ROS node and a simulated I/O box on the rig UDP protocol. Keeps the rig_bridge executable name as an alias of ehs_rig rig_bridge.</description>
  <maintainer email="ehs@example.org">EHS maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>ehs_common</exec_depend>
  <exec_depend>ehs_rig</exec_depend>
  <exec_depend>ehs_device</exec_depend>
  <exec_depend>ehs_interfaces</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
