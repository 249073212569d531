<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>sea_lab</name>
  <version>0.1.0</version>
  <description>Studies and comparisons on top of the agent: experiment, study reports, compare (in-process and through the graph), tune-pid, identify.</description>
  <maintainer email="maintainers@sea-rl.org">SEA RL maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>sea_msgs</exec_depend>
  <exec_depend>sea_common</exec_depend>
  <exec_depend>sea_task</exec_depend>
  <exec_depend>sea_agent</exec_depend>
  <exec_depend>sea_data</exec_depend>
  <exec_depend>sea_sim</exec_depend>
  <exec_depend>sea_safety</exec_depend>
  <exec_depend>sea_bringup</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-pytorch-pip</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-optuna-pip</exec_depend>
  <exec_depend>python3-ray-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
