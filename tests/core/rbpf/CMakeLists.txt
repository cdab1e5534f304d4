# rbpf_test: the laser SLAM filter (core/rbpf). Its own binary, without mapfuse_testing (which needs
# mapfused built): only the data-dir lookup and the CARMEN reader from tests/testing.
find_package(ZLIB REQUIRED)
add_executable(rbpf_test
  options_test.cpp
  motion_model_test.cpp
  grid_test.cpp
  scan_matcher_test.cpp
  evaluation_test.cpp
  rbpf_test.cpp
  ${CMAKE_SOURCE_DIR}/tests/testing/data_dir.cpp
  ${CMAKE_SOURCE_DIR}/tests/testing/carmen_log.cpp
)
target_include_directories(rbpf_test PRIVATE ${CMAKE_SOURCE_DIR}/tests)
target_compile_definitions(rbpf_test PRIVATE MAPFUSE_DEFAULT_DATA_DIR="${MAPFUSE_DEFAULT_DATA_DIR}")
target_link_libraries(rbpf_test PRIVATE mapfuse_rbpf GTest::gtest_main ZLIB::ZLIB)
gtest_discover_tests(rbpf_test DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 600)
