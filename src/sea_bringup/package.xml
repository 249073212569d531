<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>sea_bringup</name>
  <version>0.1.0</version>
  <description>Bring-up of the stand and the training graph (make stand / make train), the ros2 verbs of wheel installs, and the scripted test agent.</description>
  <maintainer email="maintainers@sea-rl.org">SEA RL maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sea_msgs</exec_depend>
  <exec_depend>sea_common</exec_depend>
  <exec_depend>sea_data</exec_depend>
  <exec_depend>sea_cli</exec_depend>
  <exec_depend>sea_sim</exec_depend>
  <exec_depend>sea_driver</exec_depend>
  <exec_depend>sea_safety</exec_depend>
  <exec_depend>sea_agent</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
