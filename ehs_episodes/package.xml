<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ehs_episodes</name>
  <version>0.1.0</version>
  <description>Episodes in the graph or the twin: the graph bring-up and episode runner, the recorder, bag I/O, the twin, parameter files.</description>
  <maintainer email="ehs@example.org">EHS maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>ehs_common</exec_depend>
  <exec_depend>ehs_rig</exec_depend>
  <exec_depend>ehs_plant_sim</exec_depend>
  <exec_depend>ehs_controller</exec_depend>
  <exec_depend>ehs_observer</exec_depend>
  <exec_depend>ehs_interfaces</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
