cmake_minimum_required(VERSION 3.8)
# tf2_msgs/msg/TFMessage only (what /tf and /tf_static carry): Jazzy's tf2_msgs is not on
# PyPI. A Jazzy install's own tf2_msgs (apt, source) has the same message and layout
# [ros2/geometry2@jazzy: tf2_msgs/msg/TFMessage.msg]; build this one only where it is missing.
project(tf2_msgs)
find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(geometry_msgs REQUIRED)
get_filename_component(HERE "${CMAKE_CURRENT_SOURCE_DIR}" REALPATH)
include("${HERE}/../cmake/pypi_wheel_fixups.cmake")
fitorobot_fix_wheel_python_includes(geometry_msgs std_msgs builtin_interfaces)
rosidl_generate_interfaces(${PROJECT_NAME} "msg/TFMessage.msg" DEPENDENCIES geometry_msgs)
ament_package()
