# coilctl: the operator CLI. One source file per subcommand group, registered from main.cpp.
add_executable(coilctl
  main.cpp
  certificate.cpp
  coil.cpp
  convert.cpp
  events.cpp
  interrupt.cpp
  client.cpp
  output.cpp
  profile.cpp
  remote.cpp
  svg.cpp
  sweep.cpp
  usage.cpp
)
target_link_libraries(coilctl PRIVATE coil::model CLI11::CLI11 nlohmann_json::nlohmann_json
                      coil::asio)
install(TARGETS coilctl RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
