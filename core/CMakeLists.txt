add_library(mapfuse_core
  src/sensor_model.cpp
  src/change_set.cpp
  src/occupancy_map.cpp
  src/fusion.cpp
  src/queries.cpp
  src/shared_map.cpp
)
target_include_directories(mapfuse_core PUBLIC include PRIVATE src)
target_link_libraries(mapfuse_core PUBLIC Eigen3::Eigen PRIVATE mapfuse_octomap Threads::Threads)
