find_package(OpenCV 4 REQUIRED COMPONENTS core imgcodecs)
# PCL io only to read the real office scan in align_test.cpp.
find_package(PCL 1.10 REQUIRED COMPONENTS common io)

mapfuse_test(core_test
  change_set_test.cpp
  fusion_test.cpp
  occupancy_map_test.cpp
  shared_map_test.cpp
  pose_test.cpp
  sensor_test.cpp
  filters_test.cpp
  mesh_test.cpp
  mesh_volume_test.cpp
  align_test.cpp
  map_metrics_test.cpp
  merge_test.cpp
  octomap_io_test.cpp
  queries_test.cpp
  fusion_budget_test.cpp
  relative_scan_test.cpp
  ../testing/room_sim.cpp
)
target_include_directories(core_test SYSTEM PRIVATE ${PCL_INCLUDE_DIRS})
target_link_libraries(core_test PRIVATE mapfuse_core mapfuse_octomap opencv_core opencv_imgcodecs ${PCL_LIBRARIES})
add_subdirectory(rbpf)  # rbpf_test (core/rbpf)
add_subdirectory(vslam)  # vslam_test (core/vslam)
