find_package(PCL 1.10 REQUIRED COMPONENTS common io)
mapfuse_test(e2e_test
  maps_test.cpp
  scans_test.cpp
  queries_test.cpp
  versions_test.cpp
  server_test.cpp
  stream_test.cpp
  merge_test.cpp
  ../testing/room_sim.cpp
  events_test.cpp
  fuzz_regressions_test.cpp
  auth_test.cpp
  operations_test.cpp
  metrics_test.cpp
  hostile_test.cpp
  chaos_test.cpp
  hardening_test.cpp
  transport_test.cpp
  refusion_test.cpp
  startup_test.cpp
  ../testing/tls_client.cpp
  rbpf_stream_test.cpp
  rgbd_slam_stream_test.cpp
  ../testing/carmen_log.cpp
)
target_include_directories(e2e_test SYSTEM PRIVATE ${PCL_INCLUDE_DIRS})
target_link_libraries(e2e_test PRIVATE mapfuse_tools mapfuse_storage mapfuse_core mapfuse_octomap nlohmann_json::nlohmann_json
  ${PCL_LIBRARIES})
# sqlite3 directly: operations_test damages a stopped server's database as a failing disk would.
target_link_libraries(e2e_test PRIVATE PkgConfig::SQLITE3)
# rbpf_stream_test: the relation error and odometry noise model of core/rbpf, the CARMEN reader (zlib).
find_package(ZLIB REQUIRED)
target_link_libraries(e2e_test PRIVATE mapfuse_rbpf ZLIB::ZLIB)
# transport_test's HTTPS/WSS clients (tests/testing/tls_client.*): Beast over OpenSSL.
target_link_libraries(e2e_test PRIVATE Boost::boost OpenSSL::SSL OpenSSL::Crypto)
# rgbd_slam_stream_test: PNG colour frames (OpenCV) and the TUM ATE of core/vslam.
find_package(OpenCV 4 REQUIRED COMPONENTS core imgproc imgcodecs)
target_include_directories(e2e_test SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
target_link_libraries(e2e_test PRIVATE mapfuse_vslam ${OpenCV_LIBS})
