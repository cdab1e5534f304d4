find_package(PCL 1.10 REQUIRED COMPONENTS common io)
find_package(OpenCV REQUIRED COMPONENTS core imgcodecs)
# Prometheus metrics (issue 9): the core library only; /metrics is served by our own HTTP server.
pkg_check_modules(PROMETHEUS_CPP REQUIRED IMPORTED_TARGET prometheus-cpp-core)

add_library(mapfuse_api
  src/http.cpp
  src/api.cpp
  src/map_service.cpp
  src/refusion.cpp
  src/json_io.cpp
  src/cloud_io.cpp
  src/grid_io.cpp
  src/initial_guess.cpp
  src/stream_codec.cpp
  src/stream_session.cpp
  src/rbpf_pose_source.cpp
  src/rgbd_slam_pose_source.cpp
  src/version_feed.cpp
  src/trajectory.cpp
  src/auth.cpp
  src/metrics.cpp
)
target_include_directories(mapfuse_api PUBLIC include PRIVATE src)
target_include_directories(mapfuse_api SYSTEM PRIVATE ${PCL_INCLUDE_DIRS} ${OpenCV_INCLUDE_DIRS})
target_compile_definitions(mapfuse_api PRIVATE ${PCL_DEFINITIONS})
target_link_libraries(mapfuse_api
  PUBLIC mapfuse_storage mapfuse_core
  PRIVATE mapfuse_rbpf mapfuse_vslam mapfuse_octomap nlohmann_json::nlohmann_json ${PCL_LIBRARIES} ${OpenCV_LIBS} PkgConfig::PROMETHEUS_CPP PkgConfig::ZSTD OpenSSL::Crypto Threads::Threads)
