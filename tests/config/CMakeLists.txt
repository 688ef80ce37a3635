# Tests of coil_config: every section valid and invalid, one defect per tests/config/data/bad_*.json,
# the built-in sim.json and every example config.
set(COIL_CONFIG_DIR ${CMAKE_CURRENT_SOURCE_DIR}/../../config)
cmake_path(NORMAL_PATH COIL_CONFIG_DIR)

add_executable(test_config test_config.cpp)
target_link_libraries(test_config PRIVATE coil::config GTest::gmock GTest::gtest_main)
coil_test_executable(test_config)
target_compile_definitions(test_config PRIVATE
  COIL_TEST_CONFIG_DATA="${CMAKE_CURRENT_SOURCE_DIR}/data"
  COIL_CONFIG_SOURCE_DIR="${COIL_CONFIG_DIR}")
gtest_discover_tests(test_config TEST_PREFIX config. DISCOVERY_TIMEOUT 30 PROPERTIES TIMEOUT 20 LABELS config)

# One CTest per shipped config, so a broken example fails by name: coild --check-config validates
# it and prints its description, as an operator would check it.
file(GLOB COIL_SHIPPED_CONFIGS CONFIGURE_DEPENDS
     ${COIL_CONFIG_DIR}/sim.json ${COIL_CONFIG_DIR}/examples/*.json)
foreach(file ${COIL_SHIPPED_CONFIGS})
  file(RELATIVE_PATH name ${COIL_CONFIG_DIR} ${file})
  add_test(NAME "config.parses:config/${name}" COMMAND coild --check-config ${file})
  set_tests_properties("config.parses:config/${name}" PROPERTIES LABELS config)
endforeach()
