cmake_minimum_required(VERSION 3.16)
project(rf_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/Wifi.msg"
  "msg/Bearing.msg"
  "msg/Station.msg"
  "msg/AccessPoints.msg"
  "msg/BearingEstimate.msg"
  "msg/Profile.msg"
  "msg/CsiStatus.msg"
  "msg/Rssi.msg"
  "msg/ChannelSwitch.msg"
  "srv/ConfigureCSI.srv"
  DEPENDENCIES std_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
