# coil_drivers: device interfaces, real protocol drivers, the simulated facility, the factory.
# One library for the whole folder. Sources are globbed so the simulated facility (src/sim/)
# can add files without editing this list.
file(GLOB COIL_DRIVERS_SOURCES CONFIGURE_DEPENDS
     ${CMAKE_CURRENT_SOURCE_DIR}/src/*.cpp
     ${CMAKE_CURRENT_SOURCE_DIR}/src/sim/*.cpp)

add_library(coil_drivers STATIC ${COIL_DRIVERS_SOURCES})
add_library(coil::drivers ALIAS coil_drivers)
target_include_directories(coil_drivers PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_link_libraries(coil_drivers
  PUBLIC coil::model
  PRIVATE PkgConfig::MODBUS Boost::headers nlohmann_json::nlohmann_json spdlog::spdlog Threads::Threads)
