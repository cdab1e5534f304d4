#include "mapfuse/rbpf/scan.h"

#include <algorithm>
#include <cmath>

#include "mapfuse/core/error.h"

namespace mapfuse::rbpf {

void CheckScanGeometry(const core::LaserScan& scan) {
  const auto bad = [](const char* message) { core::ThrowInvalid("rbpf_invalid_scan", message); };
  if (!std::isfinite(scan.angle_min) || !std::isfinite(scan.angle_increment))
    bad("scan angles must be finite");
  if (scan.angle_increment == 0.0f) bad("scan angle_increment must not be 0");
  if (scan.ranges.empty()) bad("scan has no ranges");
  if (scan.ranges.size() > core::kMaxLaserRanges) bad("scan has more ranges than kMaxLaserRanges");
  if (!(scan.range_min >= 0.0f) || std::isinf(scan.range_min)) bad("scan range_min must be finite and >= 0");
  if (!(scan.range_max > scan.range_min)) bad("scan range_max must be > range_min");
}

PreparedScan PrepareScan(const core::LaserScan& scan, const RbpfOptions& options) {
  PreparedScan out;
  out.beams.reserve(scan.ranges.size());
  const double no_return = std::min(static_cast<double>(scan.range_max), options.max_range_m);
  const double usable = options.max_usable_range_m;
  for (size_t i = 0; i < scan.ranges.size(); ++i) {
    const double r = scan.ranges[i];
    if (!std::isfinite(r) || r < scan.range_min || r <= 0.0) continue;
    const double a = scan.angle_min + static_cast<double>(i) * scan.angle_increment;
    Beam b;
    b.dir_x = static_cast<float>(std::cos(a));
    b.dir_y = static_cast<float>(std::sin(a));
    double length = r;
    if (r >= no_return) {
      if (options.no_return == NoReturnPolicy::kSkip) continue;
      length = usable;
      b.hit = false;
    } else if (r > usable) {
      length = usable;
      b.hit = false;
    }
    b.x_m = static_cast<float>(length * b.dir_x);
    b.y_m = static_cast<float>(length * b.dir_y);
    if (b.hit) ++out.hits;
    out.beams.push_back(b);
  }
  return out;
}

}  // namespace mapfuse::rbpf
