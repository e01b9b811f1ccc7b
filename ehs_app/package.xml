<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ehs_app</name>
  <version>0.1.0</version>
  <description>The application: the ehs CLI (cli/ package of thin commands), report, reproduce, replay, re-estimation and the fault drills.</description>
  <maintainer email="ehs@example.org">EHS maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>ehs_common</exec_depend>
  <exec_depend>ehs_rig</exec_depend>
  <exec_depend>ehs_controller</exec_depend>
  <exec_depend>ehs_observer</exec_depend>
  <exec_depend>ehs_plant_sim</exec_depend>
  <exec_depend>ehs_episodes</exec_depend>
  <exec_depend>ehs_pso_tuner</exec_depend>
  <exec_depend>ehs_identification</exec_depend>
  <exec_depend>ehs_interfaces</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
