# coil_config: the facility config (JSON) → validated typed structs, the built-in simulated
# facility (sim.json, embedded at build time and installed), and the derived description.
set(COIL_SIM_JSON ${CMAKE_CURRENT_SOURCE_DIR}/sim.json)
set(COIL_SIM_JSON_CPP ${CMAKE_CURRENT_BINARY_DIR}/builtin_sim_json.cpp)
add_custom_command(
  OUTPUT ${COIL_SIM_JSON_CPP}
  COMMAND ${CMAKE_COMMAND} -DINPUT=${COIL_SIM_JSON} -DOUTPUT=${COIL_SIM_JSON_CPP}
          -DHEADER=coil/config/load.hpp -DNAMESPACE=coil::config -DFUNCTION=builtin_sim_json
          -DDELIMITER=coil_sim_json -P ${PROJECT_SOURCE_DIR}/model/embed.cmake
  DEPENDS ${COIL_SIM_JSON} ${PROJECT_SOURCE_DIR}/model/embed.cmake
  COMMENT "Embedding config/sim.json"
  VERBATIM)

add_library(coil_config STATIC
  src/coil.cpp
  src/describe.cpp
  src/devices.cpp
  src/load.cpp
  src/node.cpp
  src/simulation.cpp
  ${COIL_SIM_JSON_CPP})
add_library(coil::config ALIAS coil_config)
target_include_directories(coil_config PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_link_libraries(coil_config PUBLIC coil::model coil::drivers nlohmann_json::nlohmann_json)

install(FILES sim.json DESTINATION ${CMAKE_INSTALL_SYSCONFDIR}/coild)
