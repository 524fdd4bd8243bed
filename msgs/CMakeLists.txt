cmake_minimum_required(VERSION 3.16)
project(spm_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(builtin_interfaces REQUIRED)

# Pip-installed ROS 2 wheels export include directories of the machine that built them;
# see cmake/fix_wheel_include_dirs.cmake. A no-op in a regular ROS 2 install.
include(cmake/fix_wheel_include_dirs.cmake)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/MachineMeasurement.msg"
  "msg/ExcitationCommand.msg"
  "msg/SystemSnapshot.msg"
  "msg/ScenarioEvent.msg"
  "msg/SimulatorStatus.msg"
  "msg/ControllerStatus.msg"
  DEPENDENCIES std_msgs builtin_interfaces
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
