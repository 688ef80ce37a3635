# Writes OUTPUT: a C++ file defining coil::config::builtin_sim_json() as the bytes of INPUT.
# Run at build time (cmake -P) so an edit of sim.json rebuilds the library.
file(READ "${INPUT}" content)
set(delimiter "coil_sim_json")
string(FIND "${content}" ")${delimiter}\"" clash)
if(NOT clash EQUAL -1)
  message(FATAL_ERROR "${INPUT} contains the raw-string delimiter )${delimiter}\"")
endif()
file(WRITE "${OUTPUT}.tmp"
  "// Generated from ${INPUT} by config/embed.cmake; do not edit.\n"
  "#include \"coil/config/load.hpp\"\n\n"
  "namespace coil::config {\n\n"
  "std::string_view builtin_sim_json() noexcept {\n"
  "  static constexpr std::string_view text = R\"${delimiter}(${content})${delimiter}\";\n"
  "  return text;\n"
  "}\n\n"
  "}  // namespace coil::config\n")
file(COPY_FILE "${OUTPUT}.tmp" "${OUTPUT}" ONLY_IF_DIFFERENT)
file(REMOVE "${OUTPUT}.tmp")
