# vvstrack's compiled core: a C++17 library (Eigen only), its Python module (nanobind), and a C++
# example and test. scikit-build-core builds it for pip; C++ users add_subdirectory() it or build it
# alone (cmake -S cpp -B build/cpp).
cmake_minimum_required(VERSION 3.18)
project(vvstrack_core LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release)
endif()

# pip (scikit-build-core defines SKBUILD) builds the Python module; a plain CMake build the C++ side.
if(DEFINED SKBUILD)
  option(VVSTRACK_PYTHON "Build the Python module vvstrack._core" ON)
  option(VVSTRACK_CPP_TESTS "Build the C++ example and test" OFF)
else()
  option(VVSTRACK_PYTHON "Build the Python module vvstrack._core" OFF)
  option(VVSTRACK_CPP_TESTS "Build the C++ example and test" ON)
endif()

# Eigen: the system's, or the cmeel-eigen wheel's (a build requirement of the Python package).
# The cmeel wheels install CMake packages under <site-packages>/cmeel.prefix: look in every
# site-packages the Python in use sees (pip's isolated build environment included) and in those
# scikit-build-core puts on CMAKE_PREFIX_PATH.
set(_cmeel_prefixes "")
find_package(Python 3.10 COMPONENTS Interpreter)
if(Python_FOUND)
  execute_process(
    COMMAND "${Python_EXECUTABLE}" -c
            "import os, sys; sys.stdout.write(';'.join(p + '/cmeel.prefix' for p in sys.path if os.path.isdir(p + '/cmeel.prefix')))"
    OUTPUT_VARIABLE _cmeel_prefixes)
endif()
foreach(_prefix IN LISTS CMAKE_PREFIX_PATH)
  list(APPEND _cmeel_prefixes "${_prefix}/cmeel.prefix")
endforeach()
find_package(Eigen3 3.3 CONFIG REQUIRED HINTS ${_cmeel_prefixes})

add_library(vvstrack_core STATIC src/kinematics.cpp src/camera.cpp src/solve.cpp src/vvs.cpp src/rings.cpp
            src/occlusion.cpp)
add_library(vvstrack::core ALIAS vvstrack_core)
target_include_directories(vvstrack_core PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_link_libraries(vvstrack_core PUBLIC Eigen3::Eigen)
if(CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
  target_compile_options(vvstrack_core PRIVATE -Wall -Wextra)
endif()

if(VVSTRACK_PYTHON)
  find_package(Python 3.10 COMPONENTS Interpreter Development.Module REQUIRED)
  execute_process(
    COMMAND "${Python_EXECUTABLE}" -m nanobind --cmake_dir
    OUTPUT_STRIP_TRAILING_WHITESPACE OUTPUT_VARIABLE nanobind_ROOT)
  find_package(nanobind CONFIG REQUIRED)
  nanobind_add_module(_core NB_STATIC python/bindings.cpp)
  target_link_libraries(_core PRIVATE vvstrack_core)
  install(TARGETS _core LIBRARY DESTINATION vvstrack)
endif()

# For C++ users: the URDF reader (tinyxml2), the example and the test program.
if(VVSTRACK_CPP_TESTS)
  find_package(tinyxml2 CONFIG REQUIRED HINTS ${_cmeel_prefixes})
  add_library(vvstrack_urdf STATIC src/urdf.cpp)
  add_library(vvstrack::urdf ALIAS vvstrack_urdf)
  target_link_libraries(vvstrack_urdf PUBLIC vvstrack_core tinyxml2::tinyxml2)
  get_target_property(_tinyxml2_library tinyxml2::tinyxml2 LOCATION)
  get_filename_component(_tinyxml2_dir "${_tinyxml2_library}" DIRECTORY)
  set(CMAKE_BUILD_RPATH "${_tinyxml2_dir}")
  add_executable(vvstrack_estimate_frame examples/estimate_frame.cpp)
  target_link_libraries(vvstrack_estimate_frame PRIVATE vvstrack_urdf)
  add_executable(vvstrack_core_test tests/core_test.cpp)
  target_link_libraries(vvstrack_core_test PRIVATE vvstrack_urdf)
endif()
