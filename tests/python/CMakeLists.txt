# The coild_client package (python/) against a real coild (built-in simulated facility); pytest
# imports the package from the source tree, so nothing is installed.
add_test(NAME python_client
  COMMAND /usr/bin/python3 -m pytest -q -p no:cacheprovider
    ${CMAKE_CURRENT_SOURCE_DIR}/test_client.py
  WORKING_DIRECTORY ${CMAKE_CURRENT_BINARY_DIR})
set_tests_properties(python_client PROPERTIES
  ENVIRONMENT "COILD=$<TARGET_FILE:coild>;PYTHONDONTWRITEBYTECODE=1"
  TIMEOUT 120)

# python/README.md's offline install, run from the README into a fresh venv, then its example in
# that venv against coild: the install a user does, which python_client (PYTHONPATH) never tries.
add_test(NAME python_install
  COMMAND /usr/bin/python3 -m pytest -q -p no:cacheprovider
    ${CMAKE_CURRENT_SOURCE_DIR}/test_install.py
  WORKING_DIRECTORY ${CMAKE_CURRENT_BINARY_DIR})
set_tests_properties(python_install PROPERTIES
  ENVIRONMENT "COILD=$<TARGET_FILE:coild>;PYTHONDONTWRITEBYTECODE=1"
  TIMEOUT 300)
