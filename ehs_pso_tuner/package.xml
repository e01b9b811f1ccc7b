<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ehs_pso_tuner</name>
  <version>0.1.0</version>
  <description>Tuning: the particle-swarm optimiser, tuning sessions (log, resume, check) and the evaluators that score candidates in the twin or the graph. Keeps the recorder, composed_graph, loop_graph, sim_loop, bridge_loop executable names as aliases of ehs_episodes.</description>
  <maintainer email="ehs@example.org">EHS maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>ehs_common</exec_depend>
  <exec_depend>ehs_controller</exec_depend>
  <exec_depend>ehs_plant_sim</exec_depend>
  <exec_depend>ehs_episodes</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
