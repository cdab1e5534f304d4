#include "cloud_io.h"

#include <pcl/io/pcd_io.h>
#include <pcl/io/ply_io.h>
#include <pcl/point_types.h>
#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>

#include "mapfuse/core/error.h"

namespace mapfuse::api {
namespace {

// PCL reads files only: the body goes through a private temporary file, removed on every path.
class TempFile {
 public:
  explicit TempFile(const std::string& bytes, const char* suffix) {
    std::string pattern = (std::filesystem::temp_directory_path() / "mapfuse-upload-XXXXXX").string() + suffix;
    std::vector<char> name(pattern.begin(), pattern.end());
    name.push_back('\0');
    const int fd = ::mkstemps(name.data(), static_cast<int>(std::strlen(suffix)));
    if (fd < 0) throw core::Error(core::ErrorCode::kInternal, "internal", "cannot create a temporary file");
    path_ = name.data();
    size_t written = 0;
    while (written < bytes.size()) {
      const ssize_t n = ::write(fd, bytes.data() + written, bytes.size() - written);
      if (n <= 0) {
        ::close(fd);
        throw core::Error(core::ErrorCode::kInternal, "internal", "cannot write a temporary file");
      }
      written += static_cast<size_t>(n);
    }
    ::close(fd);
  }
  ~TempFile() { std::remove(path_.c_str()); }
  const std::string& path() const { return path_; }

 private:
  std::string path_;
};

}  // namespace

LoadedCloud ReadCloud(const std::string& bytes, CloudFormat format) {
  if (bytes.empty()) core::ThrowInvalid("invalid_cloud", "empty point cloud file");
  TempFile file(bytes, format == CloudFormat::kPcd ? ".pcd" : ".ply");
  pcl::PointCloud<pcl::PointXYZ> cloud;
  int rc = -1;
  try {
    rc = format == CloudFormat::kPcd ? pcl::io::loadPCDFile(file.path(), cloud) : pcl::io::loadPLYFile(file.path(), cloud);
  } catch (const std::exception& e) {
    rc = -1;
  }
  if (rc < 0) {
    core::ThrowInvalid("invalid_cloud", format == CloudFormat::kPcd ? "PCL could not read the PCD file"
                                                                   : "PCL could not read the PLY file");
  }
  LoadedCloud out;
  out.points.reserve(cloud.size());
  for (const auto& p : cloud.points) {
    if (std::isnan(p.x) || std::isnan(p.y) || std::isnan(p.z)) {
      ++out.skipped_nan;
      continue;
    }
    if (!std::isfinite(p.x) || !std::isfinite(p.y) || !std::isfinite(p.z)) {
      core::ThrowInvalid("invalid_points", "point cloud has infinite coordinates");
    }
    out.points.emplace_back(p.x, p.y, p.z);
  }
  return out;
}

std::string WritePcd(const core::Points3f& points) {
  std::string out = "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\n"
                    "COUNT 1 1 1\nWIDTH " +
                    std::to_string(points.size()) + "\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS " +
                    std::to_string(points.size()) + "\nDATA binary\n";
  const size_t header = out.size();
  out.resize(header + points.size() * 12);
  char* dst = out.data() + header;
  for (const auto& p : points) {
    std::memcpy(dst, p.data(), 12);
    dst += 12;
  }
  return out;
}

}  // namespace mapfuse::api
