<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>implant_ros</name>
  <version>0.1.0</version>
  <description>ROS 2 leaf library of the IMPLANT stack: topic names, QoS profiles, conversions, node runner, parameter specs, lifecycle and diagnostics helpers</description>
  <maintainer email="implant@example.com">IMPLANT maintainers</maintainer>
  <license>MIT</license>
  <!-- implant_core (the ROS-free library) is the pip package implant-core: scripts/setup.sh installs it -->

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>implant_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
