# 3.21 is needed for the IMPORTED_TARGETS directory property used at the end.
cmake_minimum_required(VERSION 3.21)
project(wtp_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)
find_package(action_msgs REQUIRED)
find_package(unique_identifier_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/WorldState.msg"
  "msg/ReactiveAction.msg"
  "msg/MetaDecision.msg"
  "msg/EpisodeSummary.msg"
  "msg/Observation.msg"
  "srv/Plan.srv"
  "srv/ResetSim.srv"
  "srv/StepSim.srv"
  "action/Plan.action"
  DEPENDENCIES builtin_interfaces std_msgs action_msgs unique_identifier_msgs
)

ament_export_dependencies(rosidl_default_runtime)

ament_package()

# ---------------------------------------------------------------------------
# Fix for ROS 2 installed from the PyPI `ros-jazzy-*` wheels.
#
# WHY: the wheels ship CMake export files (e.g.
# share/std_msgs/cmake/export_std_msgs__rosidl_generator_pyExport.cmake) whose
# imported targets carry INTERFACE_INCLUDE_DIRECTORIES of the machine that
# built the wheels (/opt/python/cp311-cp311/include/python3.11 and the NumPy
# headers below it). Those paths do not exist here, and CMake's generate step
# aborts with "Imported target ... includes non-existent path". The Python and
# NumPy headers are still needed, so every non-existent entry is replaced with
# the local Python3_INCLUDE_DIRS and Python3_NumPy_INCLUDE_DIRS (found by
# rosidl_generator_py through FindPython3 for -DPython3_EXECUTABLE).
# On a regular ROS install (apt / source build) every path exists and this
# block changes nothing.
# ---------------------------------------------------------------------------
if(NOT Python3_INCLUDE_DIRS OR NOT Python3_NumPy_INCLUDE_DIRS)
  find_package(Python3 REQUIRED COMPONENTS Interpreter Development NumPy)
endif()
set(_wtp_local_python_includes ${Python3_INCLUDE_DIRS} ${Python3_NumPy_INCLUDE_DIRS})

get_property(_wtp_imported_targets DIRECTORY PROPERTY IMPORTED_TARGETS)
set(_wtp_fixed_targets "")
foreach(_wtp_target IN LISTS _wtp_imported_targets)
  get_target_property(_wtp_dirs ${_wtp_target} INTERFACE_INCLUDE_DIRECTORIES)
  if(NOT _wtp_dirs)
    continue()
  endif()
  set(_wtp_new_dirs "")
  set(_wtp_replaced FALSE)
  foreach(_wtp_dir IN LISTS _wtp_dirs)
    # Keep generator expressions and existing paths untouched.
    if(_wtp_dir MATCHES "^\\$<" OR EXISTS "${_wtp_dir}")
      list(APPEND _wtp_new_dirs "${_wtp_dir}")
    else()
      set(_wtp_replaced TRUE)
    endif()
  endforeach()
  if(_wtp_replaced)
    list(APPEND _wtp_new_dirs ${_wtp_local_python_includes})
    list(REMOVE_DUPLICATES _wtp_new_dirs)
    set_target_properties(${_wtp_target} PROPERTIES
      INTERFACE_INCLUDE_DIRECTORIES "${_wtp_new_dirs}")
    list(APPEND _wtp_fixed_targets ${_wtp_target})
  endif()
endforeach()
list(LENGTH _wtp_fixed_targets _wtp_n_fixed)
if(_wtp_n_fixed GREATER 0)
  message(STATUS "wtp_msgs: replaced non-existent include dirs of ${_wtp_n_fixed} "
    "imported targets with the local Python/NumPy headers: ${_wtp_fixed_targets}")
endif()
