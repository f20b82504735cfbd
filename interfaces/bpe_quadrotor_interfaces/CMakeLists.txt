cmake_minimum_required(VERSION 3.16)
project(bpe_quadrotor_interfaces NONE)

# Messages only, with no dependency on other message packages (stamps are int64 nanoseconds): the package builds
# from the ROS 2 wheels on PyPI alone. Python is the only language the project uses; the C type support is what
# rclpy's generated Python calls into.
enable_language(C CXX)
find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/Auth.msg"
  "msg/VehicleState.msg"
  "msg/ControlTerms.msg"
  "msg/FormationStart.msg"
  "msg/FormationLand.msg"
  "msg/LockstepAnswer.msg"
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
