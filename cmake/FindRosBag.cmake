# Finds Debian's ROS1 bag libraries (rosbag_storage and the message serialization it needs).
#
# Debian's catkin-generated CMake configs run python3 to resolve their dependencies, which breaks
# when another python3 comes first on PATH; the plain libraries and headers are all we need, so
# they are located directly. Defines the imported target RosBag::RosBag.

find_path(RosBag_INCLUDE_DIR rosbag/bag.h)
find_path(RosBag_SENSOR_MSGS_INCLUDE_DIR sensor_msgs/PointCloud2.h)
# rosbag/bag.h includes <pluginlib/class_loader.hpp>; Debian ships pluginlib and what it includes
# in ament's nested layout (/usr/include/<pkg>/<pkg>/...), so each needs its own include directory.
set(RosBag_NESTED_INCLUDE_DIRS "")
foreach(_header IN ITEMS pluginlib/class_loader.hpp class_loader/class_loader.hpp
    ament_index_cpp/get_resource.hpp rcpputils/shared_library.hpp rcutils/logging_macros.h)
  string(REGEX REPLACE "/.*" "" _pkg "${_header}")
  find_path(RosBag_${_pkg}_INCLUDE_DIR ${_header} PATH_SUFFIXES ${_pkg})
  if(RosBag_${_pkg}_INCLUDE_DIR)
    list(APPEND RosBag_NESTED_INCLUDE_DIRS ${RosBag_${_pkg}_INCLUDE_DIR})
  else()
    list(APPEND _rosbag_missing_headers ${_header})
  endif()
endforeach()
set(_rosbag_libs rosbag_storage roscpp_serialization rostime cpp_common console_bridge roslz4)
set(RosBag_LIBRARIES "")
set(_rosbag_missing "")
foreach(_lib IN LISTS _rosbag_libs)
  find_library(RosBag_${_lib}_LIBRARY NAMES ${_lib})
  if(RosBag_${_lib}_LIBRARY)
    list(APPEND RosBag_LIBRARIES ${RosBag_${_lib}_LIBRARY})
  else()
    list(APPEND _rosbag_missing ${_lib})
  endif()
endforeach()
find_package(Boost REQUIRED COMPONENTS filesystem)

include(FindPackageHandleStandardArgs)
find_package_handle_standard_args(RosBag
  REQUIRED_VARS RosBag_INCLUDE_DIR RosBag_SENSOR_MSGS_INCLUDE_DIR RosBag_LIBRARIES
    RosBag_pluginlib_INCLUDE_DIR RosBag_class_loader_INCLUDE_DIR RosBag_ament_index_cpp_INCLUDE_DIR
    RosBag_rcpputils_INCLUDE_DIR RosBag_rcutils_INCLUDE_DIR
  REASON_FAILURE_MESSAGE "missing: ${_rosbag_missing} ${_rosbag_missing_headers} (install librosbag-storage-dev libsensor-msgs-dev)")

if(RosBag_FOUND AND NOT TARGET RosBag::RosBag)
  add_library(RosBag::RosBag INTERFACE IMPORTED)
  set_target_properties(RosBag::RosBag PROPERTIES
    INTERFACE_INCLUDE_DIRECTORIES "${RosBag_INCLUDE_DIR};${RosBag_SENSOR_MSGS_INCLUDE_DIR};${RosBag_NESTED_INCLUDE_DIRS}"
    INTERFACE_LINK_LIBRARIES "${RosBag_LIBRARIES};Boost::filesystem")
endif()
