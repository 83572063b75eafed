cmake_minimum_required(VERSION 3.8)
project(dh_tracker_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/PhotonScan.msg"
  "msg/TrackerEstimate.msg"
  "msg/EpisodeResult.msg"
  "msg/EpisodeEvent.msg"
  "msg/TuningProgress.msg"
  "msg/LoopTiming.msg"
  "srv/EndEpisode.srv"
  DEPENDENCIES builtin_interfaces std_msgs geometry_msgs
)

# The ROS 2 wheels on PyPI (ros-jazzy-*) export CMake targets whose
# INTERFACE_INCLUDE_DIRECTORIES name directories of the machine that built
# them (e.g. /opt/python/cp311-cp311/include/python3.11). CMake refuses to
# generate with an imported target that names a non-existent include
# directory. Drop such entries from every imported target of this directory
# (the find_package calls above and those made inside
# rosidl_generate_interfaces). On a normal apt install every directory
# exists, so this changes nothing there.
function(dh_tracker_drop_missing_include_dirs)
  if(CMAKE_VERSION VERSION_LESS 3.21)
    return()  # IMPORTED_TARGETS directory property needs CMake >= 3.21
  endif()
  get_property(_targets DIRECTORY PROPERTY IMPORTED_TARGETS)
  foreach(_target IN LISTS _targets)
    get_target_property(_dirs ${_target} INTERFACE_INCLUDE_DIRECTORIES)
    if(NOT _dirs)
      continue()
    endif()
    set(_kept "")
    set(_dropped FALSE)
    foreach(_dir IN LISTS _dirs)
      if(_dir MATCHES "\\$<" OR EXISTS "${_dir}")
        list(APPEND _kept "${_dir}")
      else()
        set(_dropped TRUE)
        message(STATUS "${_target}: dropping missing include dir ${_dir}")
      endif()
    endforeach()
    if(_dropped)
      set_property(TARGET ${_target} PROPERTY INTERFACE_INCLUDE_DIRECTORIES "${_kept}")
    endif()
  endforeach()
endfunction()
dh_tracker_drop_missing_include_dirs()

ament_export_dependencies(rosidl_default_runtime)
ament_package()
