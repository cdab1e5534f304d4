# Server-side RGB-D SLAM (issue 13, docs/rgbd-slam.md): ORB tracking, keyframes, loop closure and a
# Ceres pose graph. OpenCV and Ceres are private: they stay in this folder's .cpp files, and
# dependants see only Eigen and core's types.
find_package(OpenCV 4 REQUIRED COMPONENTS core imgproc features2d calib3d)
find_package(Ceres 2 REQUIRED)

add_library(mapfuse_vslam
  src/evaluation.cpp
  src/pose_graph.cpp
  src/bag_of_words.cpp
  src/pose_refinement.cpp
  src/rgbd_slam.cpp
)
target_include_directories(mapfuse_vslam PUBLIC include PRIVATE src)
target_include_directories(mapfuse_vslam SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
target_link_libraries(mapfuse_vslam PUBLIC mapfuse_core Eigen3::Eigen PRIVATE ${OpenCV_LIBS} Ceres::ceres)
