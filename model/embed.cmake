# Writes OUTPUT: a C++ file defining `std::string_view NAMESPACE::FUNCTION() noexcept` as the
# bytes of INPUT, in a raw string literal R"DELIMITER(...)DELIMITER". HEADER is the header that
# declares FUNCTION, as the generated file includes it. Run at build time (cmake -P) so an edit
# of INPUT rebuilds its library:
#   cmake -DINPUT=... -DOUTPUT=... -DHEADER=... -DNAMESPACE=... -DFUNCTION=... -DDELIMITER=...
#         -P model/embed.cmake
foreach(var INPUT OUTPUT HEADER NAMESPACE FUNCTION DELIMITER)
  if(NOT DEFINED ${var} OR "${${var}}" STREQUAL "")
    message(FATAL_ERROR "embed.cmake: -D${var}=... is required")
  endif()
endforeach()
# A raw-string delimiter has at most 16 characters (C++ [lex.string]).
string(LENGTH "${DELIMITER}" delimiter_length)
if(delimiter_length GREATER 16)
  message(FATAL_ERROR "embed.cmake: DELIMITER '${DELIMITER}' is longer than 16 characters")
endif()
file(READ "${INPUT}" content)
string(FIND "${content}" ")${DELIMITER}\"" clash)
if(NOT clash EQUAL -1)
  message(FATAL_ERROR "${INPUT} contains the raw-string delimiter )${DELIMITER}\"")
endif()
file(WRITE "${OUTPUT}.tmp"
  "// Generated from ${INPUT} by model/embed.cmake; do not edit.\n"
  "#include \"${HEADER}\"\n\n"
  "namespace ${NAMESPACE} {\n\n"
  "std::string_view ${FUNCTION}() noexcept {\n"
  "  static constexpr std::string_view text = R\"${DELIMITER}(${content})${DELIMITER}\";\n"
  "  return text;\n"
  "}\n\n"
  "}  // namespace ${NAMESPACE}\n")
file(COPY_FILE "${OUTPUT}.tmp" "${OUTPUT}" ONLY_IF_DIFFERENT)
file(REMOVE "${OUTPUT}.tmp")
