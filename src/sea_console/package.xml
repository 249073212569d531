<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>sea_console</name>
  <version>0.1.0</version>
  <description>Web console (phone and desktop) and Foxglove live view of the stand, with remote shutoff.</description>
  <maintainer email="maintainers@sea-rl.org">SEA RL maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>sea_msgs</exec_depend>
  <exec_depend>sea_common</exec_depend>
  <exec_depend>sea_data</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- From the package index (requirements/python.txt): fastapi, uvicorn, websockets, foxglove-sdk. -->
  <exec_depend>python3-fastapi</exec_depend>
  <exec_depend>python3-uvicorn</exec_depend>
  <exec_depend>python3-websockets</exec_depend>
  <exec_depend>python3-pydantic</exec_depend>
  <exec_depend>python3-foxglove-sdk-pip</exec_depend>
  <!-- sea_console.browser only (the browser test and bench/bench_console.py drive Debian's Chromium). -->
  <exec_depend>python3-selenium</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-httpx</test_depend>
  <test_depend>python3-pil</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
