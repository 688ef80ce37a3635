# The systemd unit, the first facility.json and the documentation the unit points at.
#
# Everything goes under the prefix given at install time (`cmake --install build --prefix P`,
# default CMAKE_INSTALL_PREFIX) and below DESTDIR. The unit and facility.json are written by
# install(CODE) because the unit must name the paths of that install, which the configure-time
# CMAKE_INSTALL_FULL_* variables do not know; an absolute CMAKE_INSTALL_<dir> (e.g.
# -DCMAKE_INSTALL_SYSCONFDIR=/etc for a /usr install) is used as it is.

# Install-time code that sets coil_<dir> to the absolute path of CMAKE_INSTALL_<dir>.
set(coil_install_dirs "")
foreach(dir BINDIR SYSCONFDIR DOCDIR)
  string(APPEND coil_install_dirs "
    set(coil_${dir} \"${CMAKE_INSTALL_${dir}}\")
    if(NOT IS_ABSOLUTE \"\${coil_${dir}}\")
      set(coil_${dir} \"\${CMAKE_INSTALL_PREFIX}/\${coil_${dir}}\")
    endif()")
endforeach()

# file(INSTALL) puts DESTDIR in front of an absolute destination itself: the paths here are
# without it, except where the file system is looked at directly (EXISTS).
install(CODE "${coil_install_dirs}
  set(CMAKE_INSTALL_FULL_BINDIR \"\${coil_BINDIR}\")
  set(CMAKE_INSTALL_FULL_SYSCONFDIR \"\${coil_SYSCONFDIR}\")
  set(CMAKE_INSTALL_FULL_DOCDIR \"\${coil_DOCDIR}\")
  configure_file(\"${CMAKE_CURRENT_SOURCE_DIR}/coild.service.in\"
                 \"${CMAKE_CURRENT_BINARY_DIR}/install/coild.service\" @ONLY)
  file(INSTALL \"${CMAKE_CURRENT_BINARY_DIR}/install/coild.service\"
       DESTINATION \"\${CMAKE_INSTALL_PREFIX}/lib/systemd/system\")
  # The unit starts from facility.json; a first install gets the simulated facility there, and
  # a later one never overwrites the lab's own file.
  if(NOT EXISTS \"\$ENV{DESTDIR}\${coil_SYSCONFDIR}/coild/facility.json\")
    file(INSTALL \"${PROJECT_SOURCE_DIR}/config/sim.json\"
         DESTINATION \"\${coil_SYSCONFDIR}/coild\" RENAME facility.json)
  endif()")

# What the unit's Documentation= names, in the layout of the source tree so that the README's
# relative links keep working.
install(FILES ${PROJECT_SOURCE_DIR}/README.md DESTINATION ${CMAKE_INSTALL_DOCDIR})
install(FILES ${PROJECT_SOURCE_DIR}/daemon/API.md DESTINATION ${CMAKE_INSTALL_DOCDIR}/daemon)
install(FILES ${PROJECT_SOURCE_DIR}/config/README.md DESTINATION ${CMAKE_INSTALL_DOCDIR}/config)
install(DIRECTORY ${PROJECT_SOURCE_DIR}/config/examples DESTINATION ${CMAKE_INSTALL_DOCDIR}/config)
install(FILES ${PROJECT_SOURCE_DIR}/model/MATH.md DESTINATION ${CMAKE_INSTALL_DOCDIR}/model)
