# tools_test: parsers, frame encoder and replay logic (tools_test.cpp, no server), the voxel renderer
# (render_test.cpp, the CLI's private tools/src/render.h), and the mapfuse CLI
# run against a real mapfused (cli_test.cpp; OpenCV reads the published map pictures and exported grids).
find_package(OpenCV REQUIRED COMPONENTS core imgcodecs imgproc)

# room_sim.cpp: cli_test writes a simulated TUM sequence for `replay tum --pose-source rgbd_slam`.
mapfuse_test(tools_test tools_test.cpp render_test.cpp cli_test.cpp ${PROJECT_SOURCE_DIR}/tests/testing/room_sim.cpp)
target_include_directories(tools_test SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
target_include_directories(tools_test PRIVATE ${PROJECT_SOURCE_DIR}/tools/src)
target_link_libraries(tools_test PRIVATE mapfuse_tools mapfuse_core mapfuse_octomap nlohmann_json::nlohmann_json ${OpenCV_LIBS})
target_compile_definitions(tools_test PRIVATE MAPFUSE_CLI_PATH="$<TARGET_FILE:mapfuse>")
add_dependencies(tools_test mapfuse)
