# coil_model: the pure mathematics of the facility (Eigen and std only).
add_library(coil_model STATIC
  src/coil_system.cpp
  src/conventions.cpp
  src/decompose.cpp
  src/directions.cpp
  src/fit.cpp
  src/sensor.cpp
  src/spherical_harmonics.cpp
  src/statistics.cpp
  src/triad.cpp
  src/types.cpp
)
add_library(coil::model ALIAS coil_model)
target_include_directories(coil_model PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_link_libraries(coil_model PUBLIC Eigen3::Eigen)
coil_precompile(coil_model core)
