# The RBPF laser SLAM filter (issue 12, docs/rbpf.md): core's domain types and Eigen only, no I/O.
add_library(mapfuse_rbpf
  src/options.cpp
  src/scan.cpp
  src/grid.cpp
  src/motion_model.cpp
  src/scan_matcher.cpp
  src/rbpf.cpp
  src/evaluation.cpp
)
target_include_directories(mapfuse_rbpf PUBLIC include PRIVATE src)
target_link_libraries(mapfuse_rbpf PUBLIC mapfuse_core Eigen3::Eigen)
