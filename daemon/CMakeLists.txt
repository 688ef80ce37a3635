configure_file(include/coil/daemon/version.hpp.in ${CMAKE_CURRENT_BINARY_DIR}/include/coil/daemon/version.hpp @ONLY)

add_library(coil_daemon
  src/api/api.cpp
  src/api/control_methods.cpp
  src/api/device_methods.cpp
  src/api/errors.cpp
  src/api/field_methods.cpp
  src/api/json.cpp
  src/api/log_methods.cpp
  src/api/profile_methods.cpp
  src/api/sweep_methods.cpp
  src/application.cpp
  src/control_lease.cpp
  src/controller.cpp
  src/datalog.cpp
  src/error.cpp
  src/field_loop.cpp
  src/magnetometer_worker.cpp
  src/notify.cpp
  src/profile.cpp
  src/readings.cpp
  src/repeated_warning.cpp
  src/source_worker.cpp
  src/sweep.cpp
)
add_library(coil::daemon ALIAS coil_daemon)
target_include_directories(coil_daemon PUBLIC include ${CMAKE_CURRENT_BINARY_DIR}/include PRIVATE src)
target_link_libraries(coil_daemon
  PUBLIC coil::config coil::drivers coil::model coil::protocol Boost::headers nlohmann_json::nlohmann_json
  PRIVATE spdlog::spdlog PkgConfig::SYSTEMD OpenSSL::Crypto Threads::Threads)

coil_precompile(coil_daemon core)

add_executable(coild main.cpp)
target_link_libraries(coild PRIVATE coil::daemon coil::config CLI11::CLI11 spdlog::spdlog)

install(TARGETS coild RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})

# coil-sim: the simulated facility served over the real protocols (Modbus TCP/RTU, SCPI, streams).
add_executable(coil-sim coil_sim_main.cpp)
target_link_libraries(coil-sim PRIVATE coil::config coil::sim_servers CLI11::CLI11 spdlog::spdlog
                                       Threads::Threads)
install(TARGETS coil-sim RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
