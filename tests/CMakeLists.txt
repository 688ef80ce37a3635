include(GoogleTest)
find_package(benchmark REQUIRED)

# DEV-GUARD: replaced by plain add_subdirectory calls once every folder exists.
foreach(dir model protocol drivers config daemon)
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${dir}/CMakeLists.txt)
    add_subdirectory(${dir})
  endif()
endforeach()
