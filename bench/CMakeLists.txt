# Benchmarks print figures; they never assert timings. Commands and results: docs/performance.md.
find_package(PCL 1.10 REQUIRED COMPONENTS common io)
get_filename_component(MAPFUSE_BENCH_DATA_DIR "${CMAKE_SOURCE_DIR}/../shared/data" ABSOLUTE)

add_executable(fusion_bench fusion_bench.cpp)
target_include_directories(fusion_bench SYSTEM PRIVATE ${PCL_INCLUDE_DIRS})
target_compile_definitions(fusion_bench PRIVATE MAPFUSE_DEFAULT_DATA_DIR="${MAPFUSE_BENCH_DATA_DIR}")
target_link_libraries(fusion_bench PRIVATE mapfuse_storage mapfuse_core mapfuse_octomap ${PCL_LIBRARIES})

if(TARGET mapfuse_testing)  # reuses the tests' server launcher and HTTP client
  add_executable(query_bench query_bench.cpp)
  target_link_libraries(query_bench PRIVATE mapfuse_testing mapfuse_storage mapfuse_core mapfuse_octomap)
endif()

if(TARGET mapfuse_testing)
  add_executable(stream_bench stream_bench.cpp ${CMAKE_SOURCE_DIR}/tests/testing/room_sim.cpp)
  target_link_libraries(stream_bench PRIVATE mapfuse_testing mapfuse_core nlohmann_json::nlohmann_json)
endif()

add_executable(initial_guess_bench initial_guess_bench.cpp)
target_include_directories(initial_guess_bench SYSTEM PRIVATE ${PCL_INCLUDE_DIRS})
target_compile_definitions(initial_guess_bench PRIVATE MAPFUSE_DEFAULT_DATA_DIR="${MAPFUSE_BENCH_DATA_DIR}")
target_link_libraries(initial_guess_bench PRIVATE mapfuse_core ${PCL_LIBRARIES})

# The merge strategies on the simulated room (docs/merging.md); the simulator lives in the test tree.
add_executable(merge_report merge_report.cpp ${CMAKE_SOURCE_DIR}/tests/testing/room_sim.cpp)
target_include_directories(merge_report PRIVATE ${CMAKE_SOURCE_DIR}/tests)
target_link_libraries(merge_report PRIVATE mapfuse_core mapfuse_octomap)

# Pose corrections and re-fusion end to end (issue 10, docs/refusion.md) on the real TUM frame, Intel
# log and office1.pcd; also computes record sizes with the core API.
if(TARGET mapfuse_testing)
  find_package(OpenCV REQUIRED COMPONENTS core imgcodecs)
  add_executable(refusion_bench refusion_bench.cpp)
  target_include_directories(refusion_bench SYSTEM PRIVATE ${PCL_INCLUDE_DIRS} ${OpenCV_INCLUDE_DIRS})
  target_compile_definitions(refusion_bench PRIVATE MAPFUSE_BENCH_DATA_DIR="${MAPFUSE_BENCH_DATA_DIR}")
  target_link_libraries(refusion_bench PRIVATE mapfuse_testing mapfuse_tools mapfuse_storage mapfuse_core
                        nlohmann_json::nlohmann_json ${PCL_LIBRARIES} ${OpenCV_LIBS})
endif()

# Fusion against the floor and the peers (issue 11): Bonxai is compiled in from ../shared/peers when
# it is there (bench only, never linked into mapfused; MPL 2.0, see the peers' README).
get_filename_component(MAPFUSE_PEERS_DIR "${CMAKE_SOURCE_DIR}/../shared/peers" ABSOLUTE)
add_executable(fusion_peers_bench fusion_peers_bench.cpp ${CMAKE_SOURCE_DIR}/tests/testing/room_sim.cpp)
target_include_directories(fusion_peers_bench PRIVATE ${CMAKE_SOURCE_DIR}/tests)
target_include_directories(fusion_peers_bench SYSTEM PRIVATE ${PCL_INCLUDE_DIRS})
target_compile_definitions(fusion_peers_bench PRIVATE MAPFUSE_DEFAULT_DATA_DIR="${MAPFUSE_BENCH_DATA_DIR}")
target_link_libraries(fusion_peers_bench PRIVATE mapfuse_core mapfuse_octomap ${PCL_LIBRARIES})
if(EXISTS "${MAPFUSE_PEERS_DIR}/bonxai/bonxai_map/src/probabilistic_map.cpp")
  set(bonxai_src "${MAPFUSE_PEERS_DIR}/bonxai/bonxai_map/src/probabilistic_map.cpp")
  target_sources(fusion_peers_bench PRIVATE ${bonxai_src})
  set_source_files_properties(${bonxai_src} PROPERTIES COMPILE_OPTIONS "-w")
  target_include_directories(fusion_peers_bench SYSTEM PRIVATE "${MAPFUSE_PEERS_DIR}/bonxai/bonxai_core/include"
                             "${MAPFUSE_PEERS_DIR}/bonxai/bonxai_map/include")
  target_compile_definitions(fusion_peers_bench PRIVATE MAPFUSE_HAVE_BONXAI)
endif()

# Start-up: time to listening and to ready on a database with one big map (issue 11, docs/performance.md).
if(TARGET mapfuse_testing)
  add_executable(startup_bench startup_bench.cpp)
  target_link_libraries(startup_bench PRIVATE mapfuse_testing mapfuse_core)
  # Memory per leaf: import and restore, peak and steady, against stock OctoMap (issue 11).
  add_executable(memory_bench memory_bench.cpp)
  target_link_libraries(memory_bench PRIVATE mapfuse_testing mapfuse_core mapfuse_octomap)
endif()

# History cost (issue 11): diffs and past versions at 10, 500 and 50 000 versions, the snapshot rule
# before schema 5 against the current one, in process on the storage API.
add_executable(history_bench history_bench.cpp)
target_link_libraries(history_bench PRIVATE mapfuse_storage mapfuse_core)

# The RBPF laser SLAM filter on the CARMEN corrected logs (issue 12, docs/rbpf.md).
find_package(ZLIB REQUIRED)
add_executable(rbpf_bench rbpf_bench.cpp ${CMAKE_SOURCE_DIR}/tests/testing/carmen_log.cpp)
target_include_directories(rbpf_bench PRIVATE ${CMAKE_SOURCE_DIR}/tests)
target_compile_definitions(rbpf_bench PRIVATE MAPFUSE_DEFAULT_DATA_DIR="${MAPFUSE_BENCH_DATA_DIR}")
target_link_libraries(rbpf_bench PRIVATE mapfuse_rbpf ZLIB::ZLIB)

# RGB-D SLAM on the simulated textured sequences (issue 13, docs/rgbd-slam.md).
find_package(OpenCV REQUIRED COMPONENTS core imgproc)
add_executable(vslam_bench vslam_bench.cpp ${CMAKE_SOURCE_DIR}/tests/testing/room_sim.cpp)
target_include_directories(vslam_bench PRIVATE ${CMAKE_SOURCE_DIR}/tests)
target_include_directories(vslam_bench SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
target_link_libraries(vslam_bench PRIVATE mapfuse_vslam mapfuse_core mapfuse_octomap ${OpenCV_LIBS})

# Pose sources through the server (issue 13): rgbd_slam sessions and RBPF laser sessions at once.
if(TARGET mapfuse_testing)
  find_package(OpenCV REQUIRED COMPONENTS core imgproc imgcodecs)
  add_executable(slam_sessions_bench slam_sessions_bench.cpp ${CMAKE_SOURCE_DIR}/tests/testing/room_sim.cpp
                 ${CMAKE_SOURCE_DIR}/tests/testing/carmen_log.cpp)
  target_include_directories(slam_sessions_bench PRIVATE ${CMAKE_SOURCE_DIR}/tests)
  target_include_directories(slam_sessions_bench SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
  target_link_libraries(slam_sessions_bench PRIVATE mapfuse_testing mapfuse_rbpf mapfuse_core mapfuse_octomap
                        nlohmann_json::nlohmann_json ZLIB::ZLIB ${OpenCV_LIBS})
endif()

# A simulated room sequence as a TUM folder, for `mapfuse replay tum` (bench/rgbd_slam_pictures.sh).
find_package(OpenCV REQUIRED COMPONENTS core imgproc imgcodecs)
add_executable(make_tum_sim make_tum_sim.cpp ${CMAKE_SOURCE_DIR}/tests/testing/room_sim.cpp)
target_include_directories(make_tum_sim PRIVATE ${CMAKE_SOURCE_DIR}/tests)
target_include_directories(make_tum_sim SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
target_link_libraries(make_tum_sim PRIVATE mapfuse_core mapfuse_octomap ${OpenCV_LIBS})
