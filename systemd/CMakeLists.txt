# The systemd unit, with the install paths of this build filled in.
configure_file(coild.service.in ${CMAKE_CURRENT_BINARY_DIR}/coild.service @ONLY)
install(FILES ${CMAKE_CURRENT_BINARY_DIR}/coild.service DESTINATION lib/systemd/system)
