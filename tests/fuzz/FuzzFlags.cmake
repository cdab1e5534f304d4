# Compiler flags of the fuzz build (cmake -DMAPFUSE_FUZZ=ON, docs/fuzzing.md). Included by the
# top-level CMakeLists.txt before any library target is created, so that core, storage and api are
# instrumented for coverage (-fsanitize=fuzzer-no-link) and checked by ASan and UBSan; the fuzz
# executables alone link libFuzzer's main (-fsanitize=fuzzer, tests/fuzz/CMakeLists.txt).
if(NOT CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
  message(FATAL_ERROR "MAPFUSE_FUZZ needs clang and libFuzzer: CC=clang-14 CXX=clang++-14 cmake -DMAPFUSE_FUZZ=ON ... "
                      "(or run tests/fuzz/run.sh)")
endif()

# Optimised enough to run millions of inputs, with asserts kept: a failed assertion is a finding.
foreach(config RELEASE RELWITHDEBINFO)
  set(CMAKE_C_FLAGS_${config} "-O1 -g")
  set(CMAKE_CXX_FLAGS_${config} "-O1 -g")
endforeach()

set(MAPFUSE_SANITIZERS -fsanitize=address,undefined -fno-sanitize-recover=all)
add_compile_options(-fsanitize=fuzzer-no-link ${MAPFUSE_SANITIZERS} -fno-omit-frame-pointer
                    # Bounds checks in std::vector/string operator[] and friends.
                    -D_GLIBCXX_ASSERTIONS)
add_link_options(${MAPFUSE_SANITIZERS})
