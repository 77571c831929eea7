cmake_minimum_required(VERSION 3.8)
project(pickgraph_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(std_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/AvoidMove.msg"
  "msg/Decision.msg"
  "msg/Entity.msg"
  "msg/Outlook.msg"
  "msg/SceneGraph.msg"
  "msg/Score.msg"
  "srv/Decide.srv"
  DEPENDENCIES builtin_interfaces geometry_msgs std_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
