<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>fitorobot_nav</name>
  <version>0.1.0</version>
  <description>Slip-compensating navigation stack for tracked robots (after the Fitorobot monograph):
    the planner, controller, track-loop, localiser, plant and evaluation nodes as ROS 2 executables.
    The Python code is the fitorobot-nav project (pip install it into the interpreter ROS 2 uses).</description>
  <maintainer email="fitorobot-nav@example.invalid">fitorobot-nav</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>fitorobot_msgs</exec_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
