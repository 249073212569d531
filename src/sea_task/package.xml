<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>sea_task</name>
  <version>0.1.0</version>
  <description>The learning problem without torch: the reward, the desired-force trajectories F_d(t) and the formulation's configuration.</description>
  <maintainer email="maintainers@sea-rl.org">SEA RL maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>sea_common</exec_depend>
  <exec_depend>python3-numpy</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
