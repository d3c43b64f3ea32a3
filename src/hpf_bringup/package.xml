<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>hpf_bringup</name>
  <version>0.1.0</version>
  <description>Launch files, scenario parameter files and the hpf-mission command that runs all nodes together.</description>
  <maintainer email="dev@hpf-nav.invalid">hpf-nav developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>drift_forecast</exec_depend>
  <exec_depend>hpf_planner</exec_depend>
  <exec_depend>hpf_controller</exec_depend>
  <exec_depend>hpf_common</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
