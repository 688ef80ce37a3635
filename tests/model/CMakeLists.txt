# Tests and benchmark of coil_model.
add_executable(test_model
  test_coil_drift.cpp
  test_coil_fit.cpp
  test_coil_system.cpp
  test_conventions.cpp
  test_decompose.cpp
  test_drift.cpp
  test_fit.cpp
  test_igrf.cpp
  test_loop_tuning.cpp
  test_orbit.cpp
  test_paper.cpp
  test_profile_generators.cpp
  test_sensor.cpp
  test_step_response.cpp
  test_triad.cpp
  test_types.cpp
)
target_link_libraries(test_model PRIVATE coil::model GTest::gmock GTest::gtest_main)
coil_test_executable(test_model)
gtest_discover_tests(test_model DISCOVERY_TIMEOUT 30 PROPERTIES TIMEOUT 20)

if(COIL_BUILD_BENCHMARKS)
  add_executable(bench_model bench_model.cpp)
  target_link_libraries(bench_model PRIVATE coil::model benchmark::benchmark)
endif()

# coilctl convert, run as a program: the Table 1 numbers must come out of its JSON.
if(TARGET coilctl)
  add_executable(test_coilctl test_coilctl_convert.cpp)
  target_link_libraries(test_coilctl PRIVATE nlohmann_json::nlohmann_json GTest::gmock
                                             GTest::gtest_main)
  target_compile_definitions(test_coilctl PRIVATE COILCTL_PATH="$<TARGET_FILE:coilctl>")
  add_dependencies(test_coilctl coilctl)
  coil_test_executable(test_coilctl)
  gtest_discover_tests(test_coilctl DISCOVERY_TIMEOUT 30 PROPERTIES TIMEOUT 30)
endif()

if(COIL_BUILD_BENCHMARKS)
  add_executable(bench_fit bench_fit.cpp)
  target_link_libraries(bench_fit PRIVATE coil::model benchmark::benchmark)
endif()
