# vslam_test: the RGB-D SLAM pipeline (core/vslam) and its evaluation (TUM ATE/RPE). Its own binary,
# without mapfuse_testing (which needs mapfused built).
add_executable(vslam_test
  evaluation_test.cpp
  ${CMAKE_SOURCE_DIR}/tests/testing/data_dir.cpp
)
target_include_directories(vslam_test PRIVATE ${CMAKE_SOURCE_DIR}/tests)
target_compile_definitions(vslam_test PRIVATE MAPFUSE_DEFAULT_DATA_DIR="${MAPFUSE_DEFAULT_DATA_DIR}")
target_link_libraries(vslam_test PRIVATE mapfuse_vslam GTest::gtest_main)
gtest_discover_tests(vslam_test DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 600)
