# coil_drivers: device interfaces, real protocol drivers, the simulated facility, the factory.
# One library for the folder; coil-sim's servers are the one below it (sim_servers/), kept out
# of coild. Sources are globbed so the simulated facility (src/sim/) can add files without
# editing this list.
file(GLOB COIL_DRIVERS_SOURCES CONFIGURE_DEPENDS
     ${CMAKE_CURRENT_SOURCE_DIR}/src/*.cpp
     ${CMAKE_CURRENT_SOURCE_DIR}/src/sim/*.cpp)

add_library(coil_drivers STATIC ${COIL_DRIVERS_SOURCES})
add_library(coil::drivers ALIAS coil_drivers)
target_include_directories(coil_drivers PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_link_libraries(coil_drivers
  PUBLIC coil::model coil::asio
  PRIVATE PkgConfig::MODBUS Threads::Threads)

add_subdirectory(sim_servers)
