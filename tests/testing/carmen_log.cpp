#include "testing/carmen_log.h"

#include <zlib.h>

#include <cstdlib>
#include <cstring>
#include <numbers>
#include <stdexcept>
#include <string>

namespace mapfuse::testing {

std::vector<CarmenScan> ReadCarmenScans(const std::filesystem::path& path, size_t max_scans) {
  gzFile file = gzopen(path.c_str(), "rb");  // reads plain files too
  if (file == nullptr) throw std::runtime_error("cannot open " + path.string());
  std::vector<CarmenScan> out;
  std::string line;
  char buffer[1 << 16];
  size_t line_no = 0;
  const auto fail = [&](const char* what) {
    gzclose(file);
    throw std::runtime_error(path.string() + ":" + std::to_string(line_no) + ": " + what);
  };
  while (max_scans == 0 || out.size() < max_scans) {
    line.clear();
    bool got = false;
    while (gzgets(file, buffer, sizeof(buffer)) != nullptr) {
      got = true;
      line += buffer;
      if (!line.empty() && line.back() == '\n') break;
    }
    if (!got) break;
    ++line_no;
    if (line.rfind("FLASER ", 0) != 0) continue;
    const char* p = line.c_str() + 7;
    char* end = nullptr;
    const long n = std::strtol(p, &end, 10);
    if (end == p || n < 2 || n > 100000) fail("bad FLASER range count");
    p = end;
    CarmenScan scan;
    scan.ranges_m.resize(static_cast<size_t>(n));
    double values[3];
    for (long i = 0; i < n + 3; ++i) {
      const double v = std::strtod(p, &end);
      if (end == p) fail("FLASER line too short");
      p = end;
      if (i < n) {
        scan.ranges_m[static_cast<size_t>(i)] = static_cast<float>(v);
      } else {
        values[i - n] = v;
      }
    }
    scan.pose = {values[0], values[1], rbpf::NormalizeAngle(values[2])};
    out.push_back(std::move(scan));
  }
  gzclose(file);
  return out;
}

core::LaserScan CarmenLaserScan(const CarmenScan& scan) {
  core::LaserScan out;
  const size_t n = scan.ranges_m.size();
  const size_t steps = n % 2 == 0 ? n : n - 1;
  out.angle_min = static_cast<float>(-std::numbers::pi / 2);
  out.angle_increment = static_cast<float>(std::numbers::pi / static_cast<double>(steps));
  out.range_min = 0.0f;
  out.range_max = 81.8f;
  out.ranges = scan.ranges_m;
  return out;
}

std::vector<rbpf::TrajectoryPose> CarmenReference(const std::vector<CarmenScan>& scans) {
  std::vector<rbpf::TrajectoryPose> out;
  out.reserve(scans.size());
  for (size_t i = 0; i < scans.size(); ++i) {
    out.push_back({static_cast<int64_t>(i), static_cast<int64_t>(i) * 100'000'000, scans[i].pose});
  }
  return out;
}

}  // namespace mapfuse::testing
