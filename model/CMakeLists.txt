# coil_model: the pure mathematics of the facility. Its public headers use Eigen and std only;
# GeographicLib (spherical-harmonic sums, the WGS84 ellipsoid) stays inside its sources.

# The IGRF-14 coefficient table (IAGA V-MOD, CC BY 4.0; data/README.md), embedded at build time.
set(COIL_IGRF14_TABLE ${CMAKE_CURRENT_SOURCE_DIR}/data/igrf14coeffs.txt)
set(COIL_IGRF14_TABLE_CPP ${CMAKE_CURRENT_BINARY_DIR}/igrf14_table.cpp)
add_custom_command(
  OUTPUT ${COIL_IGRF14_TABLE_CPP}
  COMMAND ${CMAKE_COMMAND} -DINPUT=${COIL_IGRF14_TABLE} -DOUTPUT=${COIL_IGRF14_TABLE_CPP}
          -DHEADER=igrf14_table.hpp -DNAMESPACE=coil::model::detail -DFUNCTION=igrf14_table
          -DDELIMITER=coil_igrf14 -P ${CMAKE_CURRENT_SOURCE_DIR}/embed.cmake
  DEPENDS ${COIL_IGRF14_TABLE} ${CMAKE_CURRENT_SOURCE_DIR}/embed.cmake
  COMMENT "Embedding model/data/igrf14coeffs.txt"
  VERBATIM)

add_library(coil_model STATIC
  src/coil_fit.cpp
  src/coil_system.cpp
  src/conventions.cpp
  src/decompose.cpp
  src/directions.cpp
  src/loop_tuning.cpp
  src/drift.cpp
  src/fit.cpp
  src/igrf.cpp
  src/orbit.cpp
  src/profile.cpp
  src/robust.cpp
  src/sensor.cpp
  src/spherical_harmonics.cpp
  src/step_response.cpp
  src/statistics.cpp
  src/triad.cpp
  src/types.cpp
  ${COIL_IGRF14_TABLE_CPP}
)
add_library(coil::model ALIAS coil_model)
target_include_directories(coil_model PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
                                      PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/src)
target_link_libraries(coil_model PUBLIC Eigen3::Eigen PRIVATE PkgConfig::GEOGRAPHICLIB)
