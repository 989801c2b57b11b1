# A minimal stand-in for tf2_msgs, built only where the real package is not installed (pip
# environments have no tf2_msgs wheel). It defines the one message pose_interp publishes, under
# the same type name, so /tf and /tf_static interoperate with real tf2 peers.
cmake_minimum_required(VERSION 3.10)
project(tf2_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  msg/TFMessage.msg
  DEPENDENCIES geometry_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
