cmake_minimum_required(VERSION 3.16)
project(tf2_msgs)

# Only scripts/setup.sh builds this package, and only where no tf2_msgs is installed
# (COLCON_IGNORE keeps colcon from overlaying a ROS install's tf2_msgs).  The two
# work-arounds for ROS 2 from PyPI are those of ../tendon_arm_interfaces/CMakeLists.txt.

# ROS 2 from PyPI lives in a Python virtual environment. When the prefix path names one
# (CMAKE_PREFIX_PATH=.venv), generate with its Python (the one with the rosidl generators
# and numpy) unless an interpreter is given, and find its ament index (the typesupports).
string(REPLACE ":" ";" env_prefix_path "$ENV{CMAKE_PREFIX_PATH}")
foreach(prefix IN LISTS CMAKE_PREFIX_PATH env_prefix_path)
  if(EXISTS "${prefix}/pyvenv.cfg" AND EXISTS "${prefix}/bin/python")
    if(NOT DEFINED Python3_EXECUTABLE)
      set(Python3_EXECUTABLE "${prefix}/bin/python")
    endif()
    if(NOT ":$ENV{AMENT_PREFIX_PATH}:" MATCHES ":${prefix}:")
      set(ENV{AMENT_PREFIX_PATH} "$ENV{AMENT_PREFIX_PATH}:${prefix}")
    endif()
    break()
  endif()
endforeach()

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(geometry_msgs REQUIRED)

# scripts/setup.sh builds for rclpy only (the C and Python types), as it builds
# tendon_arm_interfaces; without the option the C++ types are generated too.
option(TF2_MSGS_PYTHON_ONLY
  "generate only the C and Python types that rclpy uses, not the C++ ones" OFF)
if(TF2_MSGS_PYTHON_ONLY)
  set(generators "")
  foreach(entry IN LISTS AMENT_EXTENSIONS_rosidl_generate_idl_interfaces)
    if(NOT entry MATCHES "^rosidl_(generator_cpp|typesupport_cpp|typesupport_fastrtps_cpp|typesupport_introspection_cpp):")
      list(APPEND generators "${entry}")
    endif()
  endforeach()
  set(AMENT_EXTENSIONS_rosidl_generate_idl_interfaces "${generators}")
endif()

# tf2_msgs' own definition (geometry2, msg/TFMessage.msg): one field, so the type hash
# is upstream's and real tf2 listeners, RViz and Foxglove accept the messages.
rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/TFMessage.msg"
  DEPENDENCIES geometry_msgs
)

# The message wheels from PyPI export the Python and NumPy include directories of the
# machine that built them; where those do not exist CMake's generate step fails.
# Point them at this build's Python instead (the same CPython minor version).
find_package(Python3 REQUIRED COMPONENTS Interpreter Development.Module NumPy)
get_directory_property(imported_targets IMPORTED_TARGETS)
foreach(target IN LISTS imported_targets)
  get_target_property(include_dirs ${target} INTERFACE_INCLUDE_DIRECTORIES)
  if(NOT include_dirs)
    continue()
  endif()
  set(relocated "")
  foreach(dir IN LISTS include_dirs)
    if(NOT dir MATCHES "^\\$<" AND NOT EXISTS "${dir}")
      if(dir MATCHES "/numpy/(_core|core)/include$")
        set(dir ${Python3_NumPy_INCLUDE_DIRS})
      elseif(dir MATCHES "/include/python3\\.[0-9]+$")
        set(dir ${Python3_INCLUDE_DIRS})
      endif()
    endif()
    list(APPEND relocated ${dir})
  endforeach()
  set_target_properties(${target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${relocated}")
endforeach()

ament_export_dependencies(rosidl_default_runtime)
ament_package()
