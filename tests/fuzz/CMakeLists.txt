# libFuzzer targets (docs/fuzzing.md).
#  - In the fuzz build (cmake -DMAPFUSE_FUZZ=ON with clang, as tests/fuzz/run.sh configures it) the
#    top-level CMakeLists.txt adds this directory after core, storage and api and nothing else: the
#    targets below link the same libraries the server runs, instrumented (FuzzFlags.cmake).
#  - In the normal build (tests/CMakeLists.txt) it only registers run.sh as the ctest test
#    `fuzz_smoke`, which builds the fuzz build in build-fuzz/ and runs each target for a bounded time;
#    it is skipped (exit 77) with a message when clang-14 or libFuzzer is missing.
if(NOT MAPFUSE_FUZZ)
  add_test(NAME fuzz_smoke COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/run.sh 15)
  set_tests_properties(fuzz_smoke PROPERTIES SKIP_RETURN_CODE 77 TIMEOUT 1800 LABELS fuzz)
  return()
endif()

find_package(PCL 1.10 REQUIRED COMPONENTS common io)
find_package(OpenCV REQUIRED COMPONENTS core imgcodecs)

# mapfuse_api's private headers (cloud_io.h, stream_codec.h, stream_session.h) for the targets that
# call its decoders directly: the library's own object code, nothing compiled twice.
add_library(mapfuse_api_private INTERFACE)
target_include_directories(mapfuse_api_private INTERFACE ${PROJECT_SOURCE_DIR}/api/src)
target_link_libraries(mapfuse_api_private INTERFACE mapfuse_api mapfuse_rbpf mapfuse_vslam nlohmann_json::nlohmann_json)

set(MAPFUSE_FUZZ_TARGETS)
function(mapfuse_fuzzer name)
  add_executable(${name} ${name}.cpp)
  target_link_options(${name} PRIVATE -fsanitize=fuzzer)
  target_link_libraries(${name} PRIVATE ${ARGN})
  set(MAPFUSE_FUZZ_TARGETS ${MAPFUSE_FUZZ_TARGETS} ${name} PARENT_SCOPE)
endfunction()

mapfuse_fuzzer(octomap_fuzz mapfuse_core)
mapfuse_fuzzer(change_set_fuzz mapfuse_core)
mapfuse_fuzzer(recorded_scan_fuzz mapfuse_core)
mapfuse_fuzzer(stored_blob_fuzz mapfuse_storage mapfuse_core)
mapfuse_fuzzer(mesh_fuzz mapfuse_core)
mapfuse_fuzzer(cloud_fuzz mapfuse_api_private)
mapfuse_fuzzer(stream_frame_fuzz mapfuse_api_private mapfuse_core)
mapfuse_fuzzer(hello_fuzz mapfuse_api_private mapfuse_core)
mapfuse_fuzzer(api_fuzz mapfuse_api mapfuse_storage nlohmann_json::nlohmann_json)

# The CLI's file readers (tools/): its sources, instrumented, without the renderer and the client.
find_package(ZLIB REQUIRED)
set(TOOLS_SRC ${PROJECT_SOURCE_DIR}/tools/src)
add_library(mapfuse_tools_readers STATIC ${TOOLS_SRC}/text.cpp ${TOOLS_SRC}/line_reader.cpp ${TOOLS_SRC}/protocol.cpp
            ${TOOLS_SRC}/hello.cpp ${TOOLS_SRC}/replay.cpp ${TOOLS_SRC}/carmen.cpp ${TOOLS_SRC}/breezy.cpp
            ${TOOLS_SRC}/tum.cpp ${TOOLS_SRC}/eval.cpp)
target_include_directories(mapfuse_tools_readers PUBLIC ${PROJECT_SOURCE_DIR}/tools/include PRIVATE ${TOOLS_SRC})
target_include_directories(mapfuse_tools_readers SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
target_link_libraries(mapfuse_tools_readers PUBLIC mapfuse_rbpf mapfuse_core Eigen3::Eigen nlohmann_json::nlohmann_json
                      ${OpenCV_LIBS} ZLIB::ZLIB Threads::Threads)
mapfuse_fuzzer(tools_readers_fuzz mapfuse_tools_readers)

# Writes the generated seed corpora (run.sh): not a fuzzer, so it has a main of its own.
add_executable(make_seeds make_seeds.cpp)
target_include_directories(make_seeds SYSTEM PRIVATE ${PCL_INCLUDE_DIRS} ${OpenCV_INCLUDE_DIRS})
target_compile_definitions(make_seeds PRIVATE ${PCL_DEFINITIONS})
target_link_libraries(make_seeds PRIVATE mapfuse_api_private mapfuse_storage mapfuse_core ${PCL_LIBRARIES}
                      ${OpenCV_LIBS} PkgConfig::ZSTD)

add_custom_target(fuzz_all DEPENDS ${MAPFUSE_FUZZ_TARGETS} make_seeds)
