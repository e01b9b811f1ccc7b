<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ehs_identification</name>
  <version>0.1.0</version>
  <description>System identification: fits the plant model's parameters to recorded episodes (force and both pressures, the recorded valve command as input) with confidence intervals, and predicts unseen episodes. No rclpy.</description>
  <maintainer email="ehs@example.org">EHS maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>ehs_common</exec_depend>
  <exec_depend>ehs_controller</exec_depend>
  <exec_depend>ehs_rig</exec_depend>
  <exec_depend>ehs_plant_sim</exec_depend>
  <exec_depend>ehs_episodes</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
