# The cardiotwin message types as a ROS 2 interface package: put this folder in a colcon
# workspace and `colcon build`, and rclpy, rclcpp and `ros2 topic echo /cardiotwin/ecg` know
# the types the ros2 node publishes. The .msg files are the ones cardiotwin itself embeds.
cmake_minimum_required(VERSION 3.8)
project(cardiotwin_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)

# Every file in msg/, listed so a new one is a deliberate change (msgs/tests checks the list).
rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/ActivationMap.msg"
  "msg/Anatomy.msg"
  "msg/Diagnosis.msg"
  "msg/EcgBlock.msg"
  "msg/ElectrodeSet.msg"
  "msg/ElectrodeSets.msg"
  "msg/Header.msg"
  "msg/LeadMeasurement.msg"
  "msg/NodeStatus.msg"
  "msg/ParamAck.msg"
  "msg/ParamChange.msg"
  "msg/ParamDecl.msg"
  "msg/Params.msg"
  "msg/SweepCommand.msg"
  "msg/VmFrame.msg"
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
