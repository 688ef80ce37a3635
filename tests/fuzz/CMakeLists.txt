# libFuzzer harnesses (the `fuzz` preset: clang with ASan and UBSan). `.ci/fuzz` builds them and
# runs each for a bounded time on its seed corpus; see tests/fuzz/README.md.
set(COIL_FUZZ_HARNESSES jsonrpc config modbus_codec line_magnetometer)
set(COIL_FUZZ_LIBS_jsonrpc coil::protocol)
set(COIL_FUZZ_LIBS_config coil::config)
set(COIL_FUZZ_LIBS_modbus_codec coil::drivers)
set(COIL_FUZZ_LIBS_line_magnetometer coil::drivers)

add_custom_target(fuzz_harnesses)
foreach(harness ${COIL_FUZZ_HARNESSES})
  add_executable(fuzz_${harness} fuzz_${harness}.cpp)
  target_link_libraries(fuzz_${harness} PRIVATE ${COIL_FUZZ_LIBS_${harness}})
  target_link_options(fuzz_${harness} PRIVATE -fsanitize=fuzzer)
  add_dependencies(fuzz_harnesses fuzz_${harness})
endforeach()
