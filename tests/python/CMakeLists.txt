# The coild_client package (python/) against a real coild (built-in simulated facility); pytest
# imports the package from the source tree, so nothing is installed.
add_test(NAME python_client
  COMMAND /usr/bin/python3 -m pytest -q -p no:cacheprovider ${CMAKE_CURRENT_SOURCE_DIR}
  WORKING_DIRECTORY ${CMAKE_CURRENT_BINARY_DIR})
set_tests_properties(python_client PROPERTIES
  ENVIRONMENT "COILD=$<TARGET_FILE:coild>;PYTHONDONTWRITEBYTECODE=1"
  TIMEOUT 120)
