cmake_minimum_required(VERSION 3.16)
project(implant_msgs)

# Built as a wheel by scikit-build-core: the Python package goes to site-packages like the ros-jazzy-* wheels'.
if(DEFINED SKBUILD_PLATLIB_DIR)
  set(PYTHON_INSTALL_DIR "${SKBUILD_PLATLIB_DIR}")
endif()

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(sensor_msgs REQUIRED)

# The ros-jazzy-* PyPI wheels export __rosidl_generator_py targets whose include directories point at the
# wheel build host; point them at this interpreter's headers instead (harmless with a regular ROS install).
find_package(Python3 REQUIRED COMPONENTS Interpreter Development.Module NumPy)
get_property(_imported DIRECTORY PROPERTY IMPORTED_TARGETS)
foreach(_target IN LISTS _imported)
  if(_target MATCHES "__rosidl_generator_py$")
    set_target_properties(${_target} PROPERTIES
      INTERFACE_INCLUDE_DIRECTORIES "${Python3_INCLUDE_DIRS};${Python3_NumPy_INCLUDE_DIRS}")
  endif()
endforeach()

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/ActionCommand.msg"
  "msg/AppliedPerturbation.msg"
  "msg/EpisodeStep.msg"
  "msg/NuisanceFeatures.msg"
  "msg/PlannerDiagnostics.msg"
  "msg/StateComplement.msg"
  "msg/StatePerturbation.msg"
  "srv/ManageLifecycleNodes.srv"
  "srv/ResetEpisode.srv"
  "srv/StepSimulation.srv"
  DEPENDENCIES std_msgs sensor_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
