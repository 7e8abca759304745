cmake_minimum_required(VERSION 3.21)
project(interfaces)

# ---------------------------------------------------------------------------------------------
# Workarounds for building against the ROS 2 Jazzy wheels from PyPI through scikit-build-core
# (`pip install ./interfaces`). SKBUILD is only defined by scikit-build-core, so `colcon build`
# (against a full ROS 2 install, or in a venv holding the wheels) never enters this block; the
# include-path workaround (2, below) applies to both.
# ---------------------------------------------------------------------------------------------
if(SKBUILD)
  find_package(Python3 REQUIRED COMPONENTS Interpreter Development.Module NumPy)

  # 1. The wheels install their CMake packages under <prefix>/share of whatever environment they
  #    were installed into (with pip build isolation: the overlay/normal prefixes of the build env).
  #    ament's find_package() of the rosidl typesupports only looks on AMENT_PREFIX_PATH, so add every
  #    prefix on sys.path that holds share/ament_cmake, or configure fails with
  #    "No 'rosidl_typesupport_c' found".
  execute_process(
    COMMAND "${Python3_EXECUTABLE}" -c
      "import os, sys\nseen = []\nfor p in [sys.prefix] + sys.path:\n    for q in (p, os.path.normpath(os.path.join(p, '..', '..', '..'))):\n        if os.path.isdir(os.path.join(q, 'share', 'ament_cmake')) and q not in seen:\n            seen.append(q)\nprint(';'.join(seen), end='')"
    OUTPUT_VARIABLE _ros_wheel_prefixes
    RESULT_VARIABLE _ros_wheel_rc)
  if(NOT _ros_wheel_rc EQUAL 0 OR _ros_wheel_prefixes STREQUAL "")
    message(FATAL_ERROR "SKBUILD: no Python prefix containing share/ament_cmake found "
                        "(are the ros-jazzy-* build requirements installed?)")
  endif()
  message(STATUS "SKBUILD: ROS wheel prefixes: ${_ros_wheel_prefixes}")
  list(PREPEND CMAKE_PREFIX_PATH ${_ros_wheel_prefixes})
  set(_ament_prefix_path "$ENV{AMENT_PREFIX_PATH}")
  foreach(_p IN LISTS _ros_wheel_prefixes)
    if(_ament_prefix_path STREQUAL "")
      set(_ament_prefix_path "${_p}")
    else()
      set(_ament_prefix_path "${_p}:${_ament_prefix_path}")
    endif()
  endforeach()
  set(ENV{AMENT_PREFIX_PATH} "${_ament_prefix_path}")

  # Generated Python modules go into the wheel's platlib (site-packages), see pyproject.toml.
  set(PYTHON_INSTALL_DIR "${SKBUILD_PLATLIB_DIR}")
  # Use this interpreter for the generators as well.
  set(PYTHON_EXECUTABLE "${Python3_EXECUTABLE}")
endif()

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(builtin_interfaces REQUIRED)

set(msg_files
  "msg/ActuatorCommand.msg"
  "msg/ActuatorState.msg"
  "msg/ControllerState.msg"
  "msg/ControllerStatus.msg"
  "msg/Demand.msg"
  "msg/FaultEvent.msg"
  "msg/InterfaceMap.msg"
  "msg/InterfaceTrajectory.msg"
  "msg/Load.msg"
  "msg/RunVerdict.msg"
  "msg/SimStatus.msg"
  "msg/SurfaceState.msg"
)
set(srv_files
  "srv/SelectController.srv"
  "srv/SetMode.srv"
  "srv/Start.srv"
  "srv/SetRate.srv"
  "srv/Seek.srv"
  "srv/Burst.srv"
  "srv/PlayerState.srv"
)

rosidl_generate_interfaces(${PROJECT_NAME}
  ${msg_files}
  ${srv_files}
  DEPENDENCIES std_msgs builtin_interfaces
)

# 2. The ROS 2 wheels from PyPI (whether built here by scikit-build-core or by `colcon build` in a venv
#    holding them) ship imported *__rosidl_generator_py targets (std_msgs, builtin_interfaces, ...) whose
#    include path is the one of the machine that built the wheels (/opt/python/cp311-cp311/include/...):
#    CMake refuses a non-existent path at generate time. Point them at this interpreter's Python and NumPy
#    headers instead. A full ROS 2 install has no such path, so nothing changes there.
get_property(_imported_targets DIRECTORY PROPERTY IMPORTED_TARGETS)
set(_broken_targets "")
foreach(_tgt IN LISTS _imported_targets)
  if(_tgt MATCHES "__rosidl_generator_py$")
    get_target_property(_incs ${_tgt} INTERFACE_INCLUDE_DIRECTORIES)
    foreach(_inc IN LISTS _incs)
      if(NOT EXISTS "${_inc}")
        list(APPEND _broken_targets ${_tgt})
        break()
      endif()
    endforeach()
  endif()
endforeach()
if(_broken_targets)
  if(NOT SKBUILD)
    set(Python3_FIND_VIRTUALENV FIRST)
    find_package(Python3 REQUIRED COMPONENTS Interpreter Development.Module NumPy)
  endif()
  list(LENGTH _broken_targets _n_broken)
  message(STATUS "ROS wheels: rewriting the include path of ${_n_broken} imported rosidl_generator_py targets "
                 "to ${Python3_INCLUDE_DIRS};${Python3_NumPy_INCLUDE_DIRS}")
  foreach(_tgt IN LISTS _broken_targets)
    get_target_property(_incs ${_tgt} INTERFACE_INCLUDE_DIRECTORIES)
    set(_fixed "")
    foreach(_inc IN LISTS _incs)
      # drop the wheel build machine's Python/NumPy paths (and anything else that does not exist)
      if(EXISTS "${_inc}" AND NOT _inc MATCHES "^/opt/python/")
        list(APPEND _fixed "${_inc}")
      endif()
    endforeach()
    list(APPEND _fixed ${Python3_INCLUDE_DIRS} ${Python3_NumPy_INCLUDE_DIRS})
    set_target_properties(${_tgt} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_fixed}")
  endforeach()
endif()

ament_export_dependencies(rosidl_default_runtime)
ament_package()
