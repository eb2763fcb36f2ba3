# gavision's compiled core: one nanobind extension built twice from the same sources,
# a baseline x86-64 module (_native_base) and, on x86-64, an x86-64-v3 (AVX2 + FMA)
# module (_native_v3); gavision/_native.py picks one at first use.
cmake_minimum_required(VERSION 3.18...3.30)
project(${SKBUILD_PROJECT_NAME} LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
option(GAVISION_NATIVE_V3 "also build the x86-64-v3 (AVX2/FMA) module" ON)

if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(Python 3.10 REQUIRED COMPONENTS Interpreter Development.Module)
find_package(nanobind CONFIG REQUIRED)
find_package(Threads REQUIRED)

file(GLOB GAVISION_BIND_SOURCES CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/cpp/bind/*.cpp")
# The two-view scoring loops (two_view_ransac.h block_sq / accumulate) vectorise only when
# GCC may if-convert their selects (about 10x faster scoring); IEEE results are unchanged,
# only floating-point exception flags may differ. Other translation units keep the default.
set_source_files_properties("${CMAKE_CURRENT_SOURCE_DIR}/cpp/bind/two_view.cpp" PROPERTIES
                            COMPILE_OPTIONS "-fno-trapping-math")
# The rotor batch loops (cpp/bind/rotor.cpp): no FMA contraction by flag instead of rotor.h's
# `#pragma GCC optimize` (which stops inlining into the loops; GV_FP_CONTRACT_OFF drops it),
# and the same if-conversion licence, so exp's vectorised sincos and the selects vectorise.
set_source_files_properties("${CMAKE_CURRENT_SOURCE_DIR}/cpp/bind/rotor.cpp" PROPERTIES
                            COMPILE_OPTIONS "-ffp-contract=off;-fno-trapping-math"
                            COMPILE_DEFINITIONS "GV_FP_CONTRACT_OFF=1")
# The motor batch loops (cpp/bind/motor.cpp, the only includer of motor.h): the same rule, so
# the motor and rotor ops inline into them.
set_source_files_properties("${CMAKE_CURRENT_SOURCE_DIR}/cpp/bind/motor.cpp" PROPERTIES
                            COMPILE_OPTIONS "-ffp-contract=off;-fno-trapping-math"
                            COMPILE_DEFINITIONS "GV_FP_CONTRACT_OFF=1")

function(gavision_native name)
  nanobind_add_module(${name} NB_STATIC ${GAVISION_BIND_SOURCES})
  target_include_directories(${name} PRIVATE "${CMAKE_CURRENT_SOURCE_DIR}/cpp/include")
  target_compile_definitions(${name} PRIVATE GV_MODULE_NAME=${name})
  # -O3 without -ffast-math: the kernels rely on NaN checks and IEEE semantics.
  target_compile_options(${name} PRIVATE -O3 -fno-math-errno -Wall -Wextra -Wno-unused-parameter ${ARGN})
  target_link_libraries(${name} PRIVATE Threads::Threads)
  install(TARGETS ${name} LIBRARY DESTINATION gavision)
endfunction()

if(CMAKE_SYSTEM_PROCESSOR MATCHES "x86_64|AMD64|amd64")
  gavision_native(_native_base -march=x86-64 -mtune=generic)
  if(GAVISION_NATIVE_V3)
    gavision_native(_native_v3 -march=x86-64-v3 -mtune=generic)
  endif()
else()
  gavision_native(_native_base)
endif()
