# coil_protocol: JSON-RPC 2.0 codec, params validation and the NDJSON/TCP server.
add_library(coil_protocol
  src/dispatcher.cpp
  src/errors.cpp
  src/jsonrpc.cpp
  src/params.cpp
  src/server.cpp
  src/line_transport.cpp
  src/http_server.cpp
)
add_library(coil::protocol ALIAS coil_protocol)
target_include_directories(coil_protocol PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
  $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>
)
target_link_libraries(coil_protocol
  PUBLIC coil::asio nlohmann_json::nlohmann_json
  PRIVATE spdlog::spdlog
)
target_compile_features(coil_protocol PUBLIC cxx_std_20)
