cmake_minimum_required(VERSION 3.8)
project(peghole_interfaces)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)
# Actions are generated on top of action_msgs (GoalInfo, GoalStatus) and
# unique_identifier_msgs (the goal UUID); both ship as ros-jazzy wheels.
find_package(action_msgs REQUIRED)
find_package(unique_identifier_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/Classification.msg"
  "msg/DemoMarker.msg"
  "msg/EpisodeStatus.msg"
  "srv/ResetEpisode.srv"
  "action/ExecuteSkill.action"
  DEPENDENCIES builtin_interfaces std_msgs geometry_msgs action_msgs unique_identifier_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
