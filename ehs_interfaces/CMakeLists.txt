cmake_minimum_required(VERSION 3.16)
project(ehs_interfaces)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(builtin_interfaces REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/Measurement.msg"
  "msg/State.msg"
  "msg/Reference.msg"
  "msg/ValveCommand.msg"
  "msg/GroundTruth.msg"
  "msg/EpisodeStatus.msg"
  "msg/TuningEvaluation.msg"
  "msg/RecorderProgress.msg"
  "srv/Reset.srv"
  "srv/StartEpisode.srv"
  "srv/StartRecording.srv"
  "srv/StopRecording.srv"
  DEPENDENCIES std_msgs builtin_interfaces
)

# The PyPI ROS wheels export *__rosidl_generator_py targets whose include paths point at
# the machine that built them (/opt/python/cp311-cp311/...). Point every such imported
# target at this Python and its NumPy; on a normal ROS install this changes nothing real.
find_package(Python3 REQUIRED COMPONENTS Interpreter Development NumPy)
get_property(_imported DIRECTORY PROPERTY IMPORTED_TARGETS)
foreach(_target IN LISTS _imported)
  if(_target MATCHES "__rosidl_generator_py$")
    set_target_properties(${_target} PROPERTIES
      INTERFACE_INCLUDE_DIRECTORIES "${Python3_INCLUDE_DIRS};${Python3_NumPy_INCLUDE_DIRS}")
  endif()
endforeach()

ament_export_dependencies(rosidl_default_runtime)
ament_package()
