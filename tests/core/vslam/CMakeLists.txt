# vslam_test: the RGB-D SLAM pipeline (core/vslam), its evaluation (TUM ATE/RPE) and the textured
# room simulator it is tested on. Its own binary, without mapfuse_testing (which needs mapfused built).
find_package(OpenCV 4 REQUIRED COMPONENTS core imgproc imgcodecs features2d)
add_executable(vslam_test
  evaluation_test.cpp
  pose_graph_test.cpp
  rgbd_slam_test.cpp
  rgbd_slam_input_test.cpp
  sim_texture_test.cpp
  ${CMAKE_SOURCE_DIR}/tests/testing/data_dir.cpp
  ${CMAKE_SOURCE_DIR}/tests/testing/room_sim.cpp
)
target_include_directories(vslam_test PRIVATE ${CMAKE_SOURCE_DIR}/tests)
target_include_directories(vslam_test SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
target_compile_definitions(vslam_test PRIVATE MAPFUSE_DEFAULT_DATA_DIR="${MAPFUSE_DEFAULT_DATA_DIR}")
target_link_libraries(vslam_test PRIVATE mapfuse_vslam mapfuse_core mapfuse_octomap ${OpenCV_LIBS} GTest::gtest_main)
gtest_discover_tests(vslam_test DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 600)
