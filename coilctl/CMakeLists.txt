# coilctl: the operator CLI. One source file per subcommand, registered from main.cpp.
add_executable(coilctl
  main.cpp
  convert.cpp
)
target_link_libraries(coilctl PRIVATE coil::model CLI11::CLI11 nlohmann_json::nlohmann_json)
install(TARGETS coilctl RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
