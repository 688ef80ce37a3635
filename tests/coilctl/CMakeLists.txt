# coilctl end to end: the real binary against a real coild (built-in simulated facility). The
# coil certificates it makes stay in the build tree (TEST_OUTPUT_DIR) for a person to look at.
add_test(NAME coilctl_cli
  COMMAND /usr/bin/python3 -m unittest -v test_coilctl
  WORKING_DIRECTORY ${CMAKE_CURRENT_SOURCE_DIR})
set_tests_properties(coilctl_cli PROPERTIES
  ENVIRONMENT "COILD=$<TARGET_FILE:coild>;COILCTL=$<TARGET_FILE:coilctl>;TEST_OUTPUT_DIR=${CMAKE_CURRENT_BINARY_DIR}/certificates;PYTHONDONTWRITEBYTECODE=1"
  TIMEOUT 300)
