# test_drivers: the driver tests (real peers: pymodbus, libmodbus servers, ptys, TCP fakes) and
# the simulated-facility tests under sim/. bench_drivers: Modbus TCP set-point throughput.
file(GLOB COIL_DRIVER_TEST_SOURCES CONFIGURE_DEPENDS
     ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp
     ${CMAKE_CURRENT_SOURCE_DIR}/sim/*.cpp)
list(FILTER COIL_DRIVER_TEST_SOURCES EXCLUDE REGEX "/bench_[^/]*\\.cpp$")

add_executable(test_drivers ${COIL_DRIVER_TEST_SOURCES})
target_link_libraries(test_drivers PRIVATE coil::sim_servers PkgConfig::MODBUS coil::asio
                                           Threads::Threads GTest::gtest GTest::gtest_main)
coil_test_executable(test_drivers)
target_compile_definitions(test_drivers PRIVATE
  COIL_DRIVER_PEERS_DIR="${CMAKE_CURRENT_SOURCE_DIR}/peers"
  COIL_SIM_BINARY="$<TARGET_FILE:coil-sim>")
add_dependencies(test_drivers coil-sim)
gtest_discover_tests(test_drivers DISCOVERY_TIMEOUT 30 PROPERTIES TIMEOUT 30)

if(COIL_BUILD_BENCHMARKS)
  add_executable(bench_drivers ${CMAKE_CURRENT_SOURCE_DIR}/bench_drivers.cpp
                               ${CMAKE_CURRENT_SOURCE_DIR}/peers.cpp)
  target_link_libraries(bench_drivers PRIVATE coil::drivers PkgConfig::MODBUS Threads::Threads
                                              benchmark::benchmark)
  target_compile_definitions(bench_drivers PRIVATE
    COIL_DRIVER_PEERS_DIR="${CMAKE_CURRENT_SOURCE_DIR}/peers")
endif()
