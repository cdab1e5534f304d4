find_package(GTest REQUIRED)
include(GoogleTest)

# Where the real datasets live (../shared/data beside the repo); MAPFUSE_DATA_DIR overrides at run time.
get_filename_component(MAPFUSE_DEFAULT_DATA_DIR "${CMAKE_SOURCE_DIR}/../shared/data" ABSOLUTE)

add_library(mapfuse_testing STATIC
  testing/data_dir.cpp
  testing/http_client.cpp
  testing/server_process.cpp
  testing/ws_client.cpp
)
target_include_directories(mapfuse_testing PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_compile_definitions(mapfuse_testing PUBLIC
  MAPFUSE_DEFAULT_DATA_DIR="${MAPFUSE_DEFAULT_DATA_DIR}"
  MAPFUSE_MAPFUSED_PATH="$<TARGET_FILE:mapfused>")
target_link_libraries(mapfuse_testing PUBLIC GTest::gtest Threads::Threads)
add_dependencies(mapfuse_testing mapfused)

function(mapfuse_test name)
  add_executable(${name} ${ARGN})
  target_link_libraries(${name} PRIVATE mapfuse_testing GTest::gtest_main)
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 600)
endfunction()

add_subdirectory(core)
add_subdirectory(storage)
add_subdirectory(e2e)
add_subdirectory(tools)
add_subdirectory(web)
add_subdirectory(fuzz)  # registers tests/fuzz/run.sh (fuzz_smoke); the targets are built by MAPFUSE_FUZZ
