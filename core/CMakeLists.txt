# PCL only for the filters and alignment; private, so its headers and definitions stay out of dependants' builds.
find_package(PCL 1.10 REQUIRED COMPONENTS common filters surface search kdtree registration)

add_library(mapfuse_core
  src/sensor_model.cpp
  src/change_set.cpp
  src/occupancy_map.cpp
  src/octomap_io.cpp
  src/fusion.cpp
  src/recorded_scan.cpp
  src/relative_scan.cpp
  src/queries.cpp
  src/shared_map.cpp
  src/pose.cpp
  src/sensor.cpp
  src/filters.cpp
  src/mesh.cpp
  src/mesh_volume.cpp
  src/align.cpp
  src/map_metrics.cpp
  src/merge.cpp
)
target_include_directories(mapfuse_core PUBLIC include PRIVATE src)
target_include_directories(mapfuse_core SYSTEM PRIVATE ${PCL_INCLUDE_DIRS})
target_compile_definitions(mapfuse_core PRIVATE ${PCL_DEFINITIONS})
target_link_libraries(mapfuse_core PUBLIC Eigen3::Eigen PRIVATE mapfuse_octomap Threads::Threads ${PCL_LIBRARIES})
# GCC 12 reports a false -Warray-bounds inside Eigen's umeyama (instantiated by PCL's ICP); not our code.
set_source_files_properties(src/align.cpp PROPERTIES COMPILE_OPTIONS -Wno-array-bounds)
