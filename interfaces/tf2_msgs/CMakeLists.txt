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
    # An earlier install of this subset into our prefix would still shadow it: remove that one
    # (only when its package.xml is this subset's, never another copy of the package).
    install(CODE "
      set(_own \"\$ENV{DESTDIR}${CMAKE_INSTALL_PREFIX}\")
      if(EXISTS \"\${_own}/share/tf2_msgs/package.xml\")
        file(READ \"\${_own}/share/tf2_msgs/package.xml\" _manifest)
        if(_manifest MATCHES \"dadt_ros developers\")
          file(GLOB _stale \"\${_own}/share/ament_index/resource_index/*/tf2_msgs\"
            \"\${_own}/lib/libtf2_msgs__*\" \"\${_own}/lib/python*/site-packages/tf2_msgs\")
          file(REMOVE_RECURSE \${_stale} \"\${_own}/include/tf2_msgs\" \"\${_own}/share/tf2_msgs\")
          message(STATUS \"removed the earlier install of the tf2_msgs subset from \${_own}\")
        endif()
      endif()")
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
