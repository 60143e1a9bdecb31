cmake_minimum_required(VERSION 3.8)
project(fitorobot_msgs)
find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
# this folder is fitorobot_msgs_py/ros2/fitorobot_msgs (ros2/fitorobot_msgs is a symlink to it)
get_filename_component(HERE "${CMAKE_CURRENT_SOURCE_DIR}" REALPATH)
include("${HERE}/../cmake/pypi_wheel_fixups.cmake")
fitorobot_fix_wheel_python_includes(std_msgs builtin_interfaces)
# the definitions live once, in the Python package fitorobot_msgs_py (base:relative form of rosidl)
get_filename_component(MSG_BASE "${HERE}/../.." REALPATH)
rosidl_generate_interfaces(${PROJECT_NAME}
  "${MSG_BASE}:msg/SlipEstimate.msg"
  "${MSG_BASE}:msg/ControllerDiagnostics.msg"
  "${MSG_BASE}:msg/LocalizerDiagnostics.msg"
  "${MSG_BASE}:msg/TrackLoopStatus.msg"
  "${MSG_BASE}:msg/NodeStatus.msg"
  DEPENDENCIES std_msgs)
ament_package()
