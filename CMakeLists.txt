cmake_minimum_required(VERSION 3.25)
# VERSION is the one place the version is written: coild's hello and build info, and the Python
# package (python/coild_client/VERSION links to it) read it.
file(STRINGS "${CMAKE_CURRENT_LIST_DIR}/VERSION" coild_version LIMIT_COUNT 1)
set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS "${CMAKE_CURRENT_LIST_DIR}/VERSION")
project(coild VERSION ${coild_version} LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE RelWithDebInfo CACHE STRING "Build type" FORCE)
endif()

option(COIL_SANITIZE "Build with AddressSanitizer and UndefinedBehaviorSanitizer" OFF)
option(COIL_FUZZ "Build the libFuzzer harnesses of tests/fuzz (clang; implies COIL_SANITIZE)" OFF)
option(COIL_BUILD_TESTS "Build the test suite" ON)
# The benchmarks took 26 of the 357 CPU s of a clean build with them, and only a measurement needs
# them: the bench preset (COIL_BUILD_BENCHMARKS=ON) builds them, and CI builds them after the tests.
option(COIL_BUILD_BENCHMARKS "Build the benchmarks" OFF)
# Unity builds: each target compiles all its sources as one translation unit, so the headers they
# share (Asio, nlohmann/json, CLI11, spdlog, Eigen, GoogleTest) are parsed, and the inline code
# and debug info of the templates they use generated, once per target instead of once per source.
# coil_daemon's 25 sources at -O2 -g took 127 CPU s in four batches of 8 (CMake's default) and take
# 92 s as one unit. Eigen-heavy coil_model gains little: its sources share few instantiations.
# Sources must not define the same internal name twice (a shared helper belongs in a header).
# OFF gives one unit per source, for quick rebuilds of a single edited file.
option(COIL_UNITY_BUILD "Compile each target's sources as one translation unit (CMake unity build)" ON)
set(CMAKE_UNITY_BUILD ${COIL_UNITY_BUILD})
set(CMAKE_UNITY_BUILD_BATCH_SIZE 0)

add_compile_options(-Wall -Wextra -Wpedantic)
# RelWithDebInfo's -g costs a quarter to a third of a compile here, almost all of it in the variable
# locations of inlined template code. Compiled alone: coil_daemon as one unit 92 s with -g, 58 s
# with -g1; one of its former batches 44.9 s with -g, 33.1 s with -g1, 33.4 s with none; coil_model
# batch 90 s with -g, 75 s without. Line tables (-g1) keep what a test failure, a sanitizer report,
# perf or a backtrace needs: function, file and line of every frame. "full" brings back locals and
# arguments for a debugger session; the Debug presets (asan) always have them.
set(COIL_DEBUG_INFO lines CACHE STRING "Debug info of a RelWithDebInfo build: lines (-g1) or full (-g)")
set_property(CACHE COIL_DEBUG_INFO PROPERTY STRINGS lines full)
if(NOT COIL_DEBUG_INFO MATCHES "^(lines|full)$")
  message(FATAL_ERROR "COIL_DEBUG_INFO is '${COIL_DEBUG_INFO}'; allowed: lines, full")
endif()
if(COIL_DEBUG_INFO STREQUAL "lines")
  # After CMAKE_CXX_FLAGS_RELWITHDEBINFO's -g on the command line, and the last -g level wins.
  add_compile_options($<$<CONFIG:RelWithDebInfo>:-g1>)
endif()
if(COIL_SANITIZE OR COIL_FUZZ)
  add_compile_options(-fsanitize=address,undefined -fno-omit-frame-pointer -fno-sanitize-recover=undefined)
  add_link_options(-fsanitize=address,undefined)
endif()
if(COIL_FUZZ)
  if(NOT CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
    message(FATAL_ERROR "COIL_FUZZ needs clang (libFuzzer): configure with the fuzz preset")
  endif()
  # Coverage feedback for libFuzzer in every library the harnesses reach; only they link its main.
  # clang 14's UBSan "function" check emits prologue data that coroutine frames split across
  # sections cannot carry ("Cannot represent a difference across sections"); it only checks calls
  # through mistyped function pointers, which the other checks and the type system cover here.
  add_compile_options(-fsanitize=fuzzer-no-link -fno-sanitize=function)
endif()

include(GNUInstallDirs)

find_package(Eigen3 3.4 REQUIRED NO_MODULE)
# Boost 1.74's Asio does not build under C++20 with g++ 12; pin 1.81 so the failure is at configure time.
find_package(Boost 1.81 REQUIRED)
find_package(nlohmann_json 3.10 REQUIRED)
find_package(spdlog REQUIRED)
find_package(CLI11 REQUIRED)
find_package(Threads REQUIRED)
# profile.load's SHA-256 (EVP)
find_package(OpenSSL 3 REQUIRED COMPONENTS Crypto)
find_package(PkgConfig REQUIRED)
pkg_check_modules(MODBUS REQUIRED IMPORTED_TARGET libmodbus>=3.1)
# GeographicLib (IGRF synthesis, WGS84 geodetic frames): Debian ships a pkg-config module but no
# CMake package config, only a FindGeographicLib.cmake outside CMake's module path that makes
# no imported target.
pkg_check_modules(GEOGRAPHICLIB REQUIRED IMPORTED_TARGET geographiclib>=2.1)
pkg_check_modules(SYSTEMD REQUIRED IMPORTED_TARGET libsystemd)
if(COIL_BUILD_TESTS)
  find_package(GTest REQUIRED)
endif()

# Test executables (not the benchmarks) compile at -O0 in every build type: the code they test is
# in the libraries, which keep the build type's optimisation, and a test's own code (fixtures,
# expectations, GoogleTest's macros, the reference computations) runs in microseconds either way.
# Their units, compiled two at a time at -O2 against -O0 (wall s): test_protocol 56.0 -> 31.7,
# test_model 48.4 -> 27.7, test_config 31.2 -> 14.3, test_drivers 30.3 -> 18.9, test_daemon
# 28.3 -> 24.5; 209 -> 129 s for the seven, a sixth of the build. -O1 saves half as much. What -O0
# loses is the flow analysis some warnings need (-Wmaybe-uninitialized) in test code; ON gives it
# back.
option(COIL_OPTIMIZE_TESTS "Compile the test executables with the build type's optimisation" OFF)
set(COIL_TEST_COMPILE_OPTIONS)
if(NOT COIL_OPTIMIZE_TESTS)
  # After CMAKE_CXX_FLAGS_<CONFIG>'s -O2 on the command line; the last -O wins.
  set(COIL_TEST_COMPILE_OPTIONS -O0)
endif()
# coil_test_executable(<target>): <target> is a test, compiled with COIL_TEST_COMPILE_OPTIONS.
function(coil_test_executable target)
  target_compile_options(${target} PRIVATE ${COIL_TEST_COMPILE_OPTIONS})
endfunction()

# ---- No precompiled headers ----------------------------------------------------------------
# With one unit per target, a precompiled header would save each target one parse of the headers
# it holds, and that parse is a small part of a unit whose time goes to instantiating and
# generating template code. Measured alone, CPU s: the standard library + Eigen set took 4.6 to
# build and saved coil_model nothing, coil_drivers 0.6, coil_daemon about 1; the same set with
# GoogleTest (5.5 to build) saved test_model 1.1 and test_daemon 1.2; adding json, spdlog and Asio
# (240 MB) saved coil_daemon 1.3, and Beast too (360 MB) saved test_protocol 0.8.

# ---- Asio and Beast, compiled once --------------------------------------------------------------
# Both libraries' "separate compilation" mode: their non-template code (the epoll reactor, the
# scheduler, socket operations, error categories; Beast's HTTP parser, WebSocket framing and
# deflate) is compiled here once, and every other unit sees only its declarations instead of
# parsing and optimising it again. Every target that includes Asio or Beast links coil::asio,
# which carries the two definitions that select the mode; a unit compiled without them would
# carry its own inline copies, which is harmless but wasteful. Compiled two at a time (user CPU s):
# coil_protocol 80.9 -> 67.7, coil_daemon 65.4 -> 62.2; the two sources here take about 20 together.
set(COIL_ASIO_SOURCES ${PROJECT_BINARY_DIR}/asio/asio.cpp ${PROJECT_BINARY_DIR}/asio/beast.cpp)
file(CONFIGURE OUTPUT ${PROJECT_BINARY_DIR}/asio/asio.cpp
     CONTENT "// Asio, separately compiled.\n#include <boost/asio/impl/src.hpp>\n")
file(CONFIGURE OUTPUT ${PROJECT_BINARY_DIR}/asio/beast.cpp
     CONTENT "// Beast, separately compiled.\n#include <boost/beast/src.hpp>\n")
# Two archive members, so that a program without HTTP (coilctl, coil-sim) links no Beast code.
add_library(coil_asio STATIC ${COIL_ASIO_SOURCES})
set_target_properties(coil_asio PROPERTIES UNITY_BUILD OFF)
target_compile_definitions(coil_asio
  PUBLIC BOOST_ASIO_SEPARATE_COMPILATION BOOST_BEAST_SEPARATE_COMPILATION)
target_link_libraries(coil_asio PUBLIC Boost::headers Threads::Threads)
add_library(coil::asio ALIAS coil_asio)

# Library folders, in the one direction their dependencies point.
add_subdirectory(model)
add_subdirectory(protocol)
add_subdirectory(drivers)
add_subdirectory(config)
add_subdirectory(daemon)
add_subdirectory(coilctl)
add_subdirectory(systemd)

if(COIL_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()
if(COIL_FUZZ)
  add_subdirectory(tests/fuzz)
endif()
