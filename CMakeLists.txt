cmake_minimum_required(VERSION 3.22)
# C is needed: Debian's PCL pulls in VTK, whose MPI target probes the C compiler.
project(mapfuse VERSION 0.1.0 LANGUAGES C CXX)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()
# Never -march=native: Debian's PCL segfaults on this CPU with it.

find_program(CCACHE_PROGRAM ccache)
if(CCACHE_PROGRAM)
  set(CMAKE_CXX_COMPILER_LAUNCHER ${CCACHE_PROGRAM})
  set(CMAKE_C_COMPILER_LAUNCHER ${CCACHE_PROGRAM})
endif()

option(MAPFUSE_BUILD_TESTS "Build the test suite" ON)
option(MAPFUSE_BUILD_BENCH "Build the benchmarks" ON)
# A separate build (tests/fuzz/run.sh, docs/fuzzing.md): with CC=clang-14 CXX=clang++-14, only core,
# storage, api and the libFuzzer targets, instrumented with ASan + UBSan.
option(MAPFUSE_FUZZ "Build only the libFuzzer targets (clang)" OFF)
if(MAPFUSE_FUZZ)
  include(tests/fuzz/FuzzFlags.cmake)
endif()

find_package(Threads REQUIRED)
find_package(octomap REQUIRED)
find_package(Eigen3 REQUIRED NO_MODULE)
find_package(nlohmann_json 3 REQUIRED)
find_package(Boost 1.74 REQUIRED COMPONENTS program_options)
find_package(OpenSSL 3 REQUIRED)  # api/: token hashes (SHA-256) and secrets (RAND_bytes); server/: TLS
find_package(PkgConfig REQUIRED)
pkg_check_modules(ZSTD REQUIRED IMPORTED_TARGET libzstd)
pkg_check_modules(SQLITE3 REQUIRED IMPORTED_TARGET sqlite3)

# octomap's config only sets variables; wrap them in a target once.
add_library(mapfuse_octomap INTERFACE)
target_include_directories(mapfuse_octomap SYSTEM INTERFACE ${OCTOMAP_INCLUDE_DIRS})
target_link_libraries(mapfuse_octomap INTERFACE ${OCTOMAP_LIBRARIES})

add_compile_options(-Wall -Wextra -Wno-unused-parameter)

add_subdirectory(core)
add_subdirectory(core/rbpf)  # mapfuse_rbpf: the laser SLAM filter (issue 12)
add_subdirectory(core/vslam)  # mapfuse_vslam: RGB-D SLAM (issue 13)
add_subdirectory(storage)
add_subdirectory(api)
if(MAPFUSE_FUZZ)
  add_subdirectory(tests/fuzz)
  return()
endif()
add_subdirectory(server)
add_subdirectory(tools)

if(MAPFUSE_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()
if(MAPFUSE_BUILD_BENCH)
  add_subdirectory(bench)
endif()
