add_executable(test_daemon test_control_lease.cpp test_controller.cpp test_datalog.cpp test_field_loop.cpp
                           test_events.cpp test_limit_message.cpp test_limits.cpp test_log_format.cpp
                           test_magnetometer_worker.cpp test_profile.cpp test_supervision.cpp
                           test_sweep.cpp)
target_link_libraries(test_daemon PRIVATE coil::daemon spdlog::spdlog GTest::gmock GTest::gtest_main)
coil_test_executable(test_daemon)
gtest_discover_tests(test_daemon DISCOVERY_TIMEOUT 30)

# End to end through the socket, with a client in Python's standard library.
add_test(NAME coild_api
  COMMAND /usr/bin/python3 -m unittest -v test_coild
  WORKING_DIRECTORY ${CMAKE_CURRENT_SOURCE_DIR})
set_tests_properties(coild_api PROPERTIES
  ENVIRONMENT "COILD=$<TARGET_FILE:coild>;COILCTL=$<TARGET_FILE:coilctl>;COIL_SIM=$<TARGET_FILE:coil-sim>;PYTHONDONTWRITEBYTECODE=1"
  TIMEOUT 300)

# Devices that misbehave and a second coild, end to end (coil-sim, mbpoll).
add_test(NAME coild_supervision
  COMMAND /usr/bin/python3 -m unittest -v test_coild_supervision
  WORKING_DIRECTORY ${CMAKE_CURRENT_SOURCE_DIR})
set_tests_properties(coild_supervision PROPERTIES
  ENVIRONMENT "COILD=$<TARGET_FILE:coild>;COIL_SIM=$<TARGET_FILE:coil-sim>;PYTHONDONTWRITEBYTECODE=1"
  TIMEOUT 300)

# Operations and security (issue 29): Host allow-list, leases, names, a full disk (a tmpfs in a
# mount namespace of its own, via unshare from util-linux).
add_test(NAME coild_operations
  COMMAND /usr/bin/python3 -m unittest -v test_operations
  WORKING_DIRECTORY ${CMAKE_CURRENT_SOURCE_DIR})
set_tests_properties(coild_operations PROPERTIES
  ENVIRONMENT "COILD=$<TARGET_FILE:coild>;COILCTL=$<TARGET_FILE:coilctl>;PYTHONDONTWRITEBYTECODE=1"
  TIMEOUT 300)

# The dashboard (daemon/web, served by --http-listen) in headless Chromium, driven through
# chromedriver with W3C WebDriver in Python's standard library; screenshots go to TEST_OUTPUT_DIR.
# .ci/install-deps installs both: a machine without them fails here rather than skipping.
add_test(NAME dashboard_browser
  COMMAND /usr/bin/python3 -m unittest -v test_dashboard
  WORKING_DIRECTORY ${CMAKE_CURRENT_SOURCE_DIR})
set_tests_properties(dashboard_browser PROPERTIES
  ENVIRONMENT "COILD=$<TARGET_FILE:coild>;TEST_OUTPUT_DIR=${CMAKE_CURRENT_BINARY_DIR}/dashboard;PYTHONDONTWRITEBYTECODE=1"
  TIMEOUT 600)

# A real Prometheus (Debian's prometheus, .ci/install-deps) scrapes /metrics on loopback for a
# bounded time; its query API holds every metric coild names.
add_test(NAME prometheus_scrape
  COMMAND /usr/bin/python3 -m unittest -v test_prometheus
  WORKING_DIRECTORY ${CMAKE_CURRENT_SOURCE_DIR})
set_tests_properties(prometheus_scrape PROPERTIES
  ENVIRONMENT "COILD=$<TARGET_FILE:coild>;PYTHONDONTWRITEBYTECODE=1"
  TIMEOUT 240)

# The unit file as installed, but naming this build's coild so that verify finds it.
set(CMAKE_INSTALL_FULL_BINDIR_SAVED ${CMAKE_INSTALL_FULL_BINDIR})
set(CMAKE_INSTALL_FULL_BINDIR $<TARGET_FILE_DIR:coild>)
configure_file(${PROJECT_SOURCE_DIR}/systemd/coild.service.in ${CMAKE_CURRENT_BINARY_DIR}/coild.service.gen @ONLY)
set(CMAKE_INSTALL_FULL_BINDIR ${CMAKE_INSTALL_FULL_BINDIR_SAVED})
file(GENERATE OUTPUT ${CMAKE_CURRENT_BINARY_DIR}/verify/coild.service
     INPUT ${CMAKE_CURRENT_BINARY_DIR}/coild.service.gen)
add_test(NAME systemd_unit_verify
  COMMAND systemd-analyze verify ${CMAKE_CURRENT_BINARY_DIR}/verify/coild.service)

if(COIL_BUILD_BENCHMARKS)
  add_executable(bench_daemon bench_daemon.cpp)
  target_link_libraries(bench_daemon PRIVATE coil::daemon coil::config spdlog::spdlog)
endif()
