# The systemd unit, with the install paths of this build filled in.
configure_file(coild.service.in ${CMAKE_CURRENT_BINARY_DIR}/coild.service @ONLY)
install(FILES ${CMAKE_CURRENT_BINARY_DIR}/coild.service DESTINATION lib/systemd/system)
# The unit starts from /etc/coild/facility.json; a first install gets the simulated facility
# there, and a later one never overwrites the lab's own file.
install(CODE "
  set(dest \"\$ENV{DESTDIR}${CMAKE_INSTALL_FULL_SYSCONFDIR}/coild/facility.json\")
  if(NOT EXISTS \"\${dest}\")
    file(INSTALL \"${PROJECT_SOURCE_DIR}/config/sim.json\" DESTINATION \"\$ENV{DESTDIR}${CMAKE_INSTALL_FULL_SYSCONFDIR}/coild\" RENAME facility.json)
  endif()")
