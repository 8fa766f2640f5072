<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>wtp_meta</name>
  <version>0.1.0</version>
  <description>Meta-MDP gym bridge, the meta-arbiter, and episode recording and replay.</description>
  <maintainer email="wtp-dev@example.com">wtp developers</maintainer>
  <license>MIT</license>
  <exec_depend>wtp_sim</exec_depend>
  <exec_depend>wtp_planner</exec_depend>
  <exec_depend>wtp_reactive</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>action_msgs</exec_depend>
  <exec_depend>wtp_msgs</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
