#include "testing/data_dir.h"

#include <cstdlib>
#include <system_error>

namespace mapfuse::testing {
namespace {

std::filesystem::path ConfiguredDataDir() {
  if (const char* env = std::getenv("MAPFUSE_DATA_DIR"); env != nullptr && *env != '\0') return env;
  return MAPFUSE_DEFAULT_DATA_DIR;
}

}  // namespace

std::optional<std::filesystem::path> DataDir() {
  std::filesystem::path dir = ConfiguredDataDir();
  std::error_code ec;
  if (!std::filesystem::is_directory(dir, ec)) return std::nullopt;
  return dir;
}

std::optional<std::filesystem::path> FindData(const std::filesystem::path& relative_path) {
  const std::optional<std::filesystem::path> dir = DataDir();
  if (!dir) return std::nullopt;
  std::filesystem::path full = *dir / relative_path;
  std::error_code ec;
  if (!std::filesystem::exists(full, ec)) return std::nullopt;
  return full;
}

std::string MissingDataMessage(const std::filesystem::path& relative_path) {
  return "dataset " + relative_path.string() + " not found under " + ConfiguredDataDir().string() +
         "; set MAPFUSE_DATA_DIR";
}

}  // namespace mapfuse::testing
