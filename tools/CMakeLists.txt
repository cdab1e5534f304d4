# mapfuse_tools: log parsers (TUM, CARMEN, BreezySLAM), the mapfuse.v1 frame encoder, the replay
# logic and the voxel renderer of `mapfuse render` (src/render.h, private: it exposes cv::Mat), all
# network-free and unit-tested. The `mapfuse` CLI adds the Beast client (src/client.cpp, the
# only tools file that includes Beast).
find_package(OpenCV REQUIRED COMPONENTS core imgcodecs imgproc)
find_package(ZLIB REQUIRED)

add_library(mapfuse_tools STATIC
  src/text.cpp
  src/line_reader.cpp
  src/protocol.cpp
  src/hello.cpp
  src/replay.cpp
  src/carmen.cpp
  src/breezy.cpp
  src/tum.cpp
  src/render.cpp
  src/eval.cpp
)
target_include_directories(mapfuse_tools PUBLIC include PRIVATE src)
target_include_directories(mapfuse_tools SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
# mapfuse_rbpf: the odometry noise model and relation error of `replay carmen --pose-source rbpf`
# and `eval relations` (pure functions; the CLI still talks to the server over HTTP only).
target_link_libraries(mapfuse_tools
  PRIVATE mapfuse_rbpf Eigen3::Eigen nlohmann_json::nlohmann_json ${OpenCV_LIBS} ZLIB::ZLIB Threads::Threads)

add_executable(mapfuse main.cpp src/client.cpp)
target_include_directories(mapfuse PRIVATE src)
target_include_directories(mapfuse SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
# mapfuse_vslam: the TUM ATE/RPE of `eval ate|rpe` (pure functions).
target_link_libraries(mapfuse PRIVATE mapfuse_tools mapfuse_vslam nlohmann_json::nlohmann_json Boost::boost Threads::Threads
  ${OpenCV_LIBS})
