# coil_sim_servers: coil-sim's protocol servers (Modbus TCP/RTU, SCPI, line-stream
# magnetometers), the fault-injection backdoor and their POSIX poll loop, all in front of the
# in-process simulated facility of coil_drivers. Linked by coil-sim and the tests, never by coild.
add_library(coil_sim_servers STATIC
  src/backdoor.cpp
  src/line_servers.cpp
  src/modbus_server.cpp
  src/net.cpp
  src/serve.cpp
)
add_library(coil::sim_servers ALIAS coil_sim_servers)
target_include_directories(coil_sim_servers PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_link_libraries(coil_sim_servers
  PUBLIC coil::drivers
  PRIVATE PkgConfig::MODBUS nlohmann_json::nlohmann_json spdlog::spdlog Threads::Threads)
