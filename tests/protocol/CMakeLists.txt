# test_protocol: codec conformance, params validation and the server over real loopback sockets.
add_executable(test_protocol
  test_jsonrpc.cpp
  test_params.cpp
  test_server.cpp
  test_http_server.cpp
)
target_link_libraries(test_protocol PRIVATE coil::protocol spdlog::spdlog GTest::gtest_main)
coil_test_executable(test_protocol)
gtest_discover_tests(test_protocol TEST_PREFIX protocol. DISCOVERY_TIMEOUT 30 PROPERTIES LABELS protocol)

if(COIL_BUILD_BENCHMARKS)
  add_executable(bench_protocol bench_protocol.cpp)
  target_link_libraries(bench_protocol PRIVATE coil::protocol spdlog::spdlog benchmark::benchmark)
endif()
