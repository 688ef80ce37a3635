include(GoogleTest)
find_package(benchmark REQUIRED)

add_subdirectory(model)
add_subdirectory(protocol)
add_subdirectory(drivers)
add_subdirectory(config)
add_subdirectory(daemon)
add_subdirectory(coilctl)
