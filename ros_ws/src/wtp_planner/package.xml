<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>wtp_planner</name>
  <version>0.1.0</version>
  <description>Depth-limited A* over a generic search-problem protocol, with the plan horizon as the depth limit.</description>
  <maintainer email="wtp-dev@example.com">wtp developers</maintainer>
  <license>MIT</license>
  <exec_depend>wtp_sim</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>wtp_msgs</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
