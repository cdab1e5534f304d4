// Where the real datasets are, and a way for tests that need one to skip cleanly when it is absent.
#pragma once

#include <gtest/gtest.h>

#include <filesystem>
#include <optional>
#include <string>

namespace mapfuse::testing {

/// The dataset root: $MAPFUSE_DATA_DIR if set, else the build's default (shared/data beside the
/// repo); nullopt if that directory does not exist. Thread safe.
[[nodiscard]] std::optional<std::filesystem::path> DataDir();

/// The full path of `relative_path` under DataDir(), or nullopt if there is no such file.
[[nodiscard]] std::optional<std::filesystem::path> FindData(const std::filesystem::path& relative_path);

/// "dataset X not found under D; set MAPFUSE_DATA_DIR" for a missing dataset.
[[nodiscard]] std::string MissingDataMessage(const std::filesystem::path& relative_path);

}  // namespace mapfuse::testing

/// In a test body (or a void SetUp), the full path of a dataset file, or a GTEST_SKIP() of the test
/// when the file is missing:
///   const std::filesystem::path scan = MAPFUSE_REQUIRE_DATA("pcl-office/office1.pcd");
/// A GNU statement expression (GCC and Clang), so that it can both skip and yield a value.
#define MAPFUSE_REQUIRE_DATA(relative_path)                                                         \
  ({                                                                                                \
    const std::filesystem::path mapfuse_relative_(relative_path);                                   \
    const std::optional<std::filesystem::path> mapfuse_found_ =                                     \
        ::mapfuse::testing::FindData(mapfuse_relative_);                                            \
    if (!mapfuse_found_) GTEST_SKIP() << ::mapfuse::testing::MissingDataMessage(mapfuse_relative_); \
    *mapfuse_found_;                                                                                \
  })
