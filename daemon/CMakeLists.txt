configure_file(include/coil/daemon/version.hpp.in ${CMAKE_CURRENT_BINARY_DIR}/include/coil/daemon/version.hpp @ONLY)

# The dashboard (daemon/web), embedded at build time so coild serves it wherever it runs.
set(COIL_WEB_SOURCES)
foreach(asset index.html dashboard.js dashboard.css)
  string(MAKE_C_IDENTIFIER ${asset} function)
  set(input ${CMAKE_CURRENT_SOURCE_DIR}/web/${asset})
  set(output ${CMAKE_CURRENT_BINARY_DIR}/web_${function}.cpp)
  add_custom_command(
    OUTPUT ${output}
    COMMAND ${CMAKE_COMMAND} -DINPUT=${input} -DOUTPUT=${output} -DHEADER=web_assets.hpp
            -DNAMESPACE=coil::daemon::web -DFUNCTION=${function} -DDELIMITER=coil_web
            -P ${PROJECT_SOURCE_DIR}/model/embed.cmake
    DEPENDS ${input} ${PROJECT_SOURCE_DIR}/model/embed.cmake
    COMMENT "Embedding daemon/web/${asset}"
    VERBATIM)
  list(APPEND COIL_WEB_SOURCES ${output})
endforeach()
# Debian's libjs-chart.js: the dashboard's plots, served from where the package installs it.
set(COIL_CHARTJS /usr/share/javascript/chart.js/chart.min.js CACHE FILEPATH
    "Chart.js (UMD build) the dashboard loads from /vendor/chart.min.js")

add_library(coil_daemon
  ${COIL_WEB_SOURCES}
  src/api/api.cpp
  src/api/coil_methods.cpp
  src/api/control_methods.cpp
  src/api/device_methods.cpp
  src/api/errors.cpp
  src/api/event_methods.cpp
  src/api/field_methods.cpp
  src/api/json.cpp
  src/api/log_methods.cpp
  src/api/profile_methods.cpp
  src/api/sweep_methods.cpp
  src/application.cpp
  src/coil_calibration.cpp
  src/control_lease.cpp
  src/controller.cpp
  src/datalog.cpp
  src/error.cpp
  src/events.cpp
  src/fault_book.cpp
  src/field_loop.cpp
  src/history.cpp
  src/instance_lock.cpp
  src/limit_message.cpp
  src/limits.cpp
  src/log_format.cpp
  src/magnetometer_worker.cpp
  src/metrics.cpp
  src/notify.cpp
  src/profile.cpp
  src/readings.cpp
  src/repeated_warning.cpp
  src/source_bank.cpp
  src/source_worker.cpp
  src/sweep.cpp
)
add_library(coil::daemon ALIAS coil_daemon)
target_include_directories(coil_daemon PUBLIC include ${CMAKE_CURRENT_BINARY_DIR}/include PRIVATE src)
target_compile_definitions(coil_daemon PRIVATE COIL_CHARTJS="${COIL_CHARTJS}")
target_link_libraries(coil_daemon
  PUBLIC coil::config coil::drivers coil::model coil::protocol coil::asio nlohmann_json::nlohmann_json
  PRIVATE spdlog::spdlog PkgConfig::SYSTEMD OpenSSL::Crypto Threads::Threads)

add_executable(coild main.cpp)
target_link_libraries(coild PRIVATE coil::daemon coil::config CLI11::CLI11 spdlog::spdlog)

install(TARGETS coild RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})

# coil-sim: the simulated facility served over the real protocols (Modbus TCP/RTU, SCPI, streams).
add_executable(coil-sim coil_sim_main.cpp)
target_link_libraries(coil-sim PRIVATE coil::config coil::sim_servers CLI11::CLI11 spdlog::spdlog
                                       Threads::Threads)
install(TARGETS coil-sim RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
