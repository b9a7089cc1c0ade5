cmake_minimum_required(VERSION 3.16)
project(tf2_msgs)

find_package(ament_cmake REQUIRED)

# A ROS 2 install with tf2_msgs (ros-jazzy-tf2-msgs) has the whole package: build none, so that
# this subset never shadows it. One under our own install prefix is this build's earlier install.
string(REPLACE ":" ";" _prefixes "$ENV{AMENT_PREFIX_PATH}")
foreach(_prefix IN LISTS _prefixes)
  get_filename_component(_prefix "${_prefix}" REALPATH)
  get_filename_component(_own "${CMAKE_INSTALL_PREFIX}" REALPATH)
  if(NOT _prefix STREQUAL _own AND EXISTS "${_prefix}/share/tf2_msgs/package.xml")
    message(STATUS "using the installed tf2_msgs in ${_prefix}; building none")
    return()
  endif()
endforeach()
find_package(rosidl_default_generators REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/TFMessage.msg"
  DEPENDENCIES geometry_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
