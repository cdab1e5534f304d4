mapfuse_test(e2e_test
  maps_test.cpp
)
target_link_libraries(e2e_test PRIVATE mapfuse_core mapfuse_octomap nlohmann_json::nlohmann_json)
