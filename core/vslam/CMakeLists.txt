# Server-side RGB-D SLAM (issue 13, docs/rgbd-slam.md). So far: the TUM benchmark's trajectory
# evaluation (ATE/RPE), Eigen only.
add_library(mapfuse_vslam
  src/evaluation.cpp
)
target_include_directories(mapfuse_vslam PUBLIC include PRIVATE src)
target_link_libraries(mapfuse_vslam PUBLIC mapfuse_core Eigen3::Eigen)
