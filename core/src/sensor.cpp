#include "mapfuse/core/sensor.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <string>

#include "mapfuse/core/error.h"

namespace mapfuse::core {
namespace {

constexpr uint32_t kMaxImageSide = 4096;
constexpr int kMaxStride = 4096;
/// How far beyond the cut a max-range beam's point is put, so the fusion treats it as a cut ray.
constexpr double kBeyondMaxRangeM = 1.0;

std::string Num(double v) { return std::to_string(v); }

}  // namespace

void Validate(const CameraIntrinsics& k) {
  if (!std::isfinite(k.fx) || !std::isfinite(k.fy) || !std::isfinite(k.cx) || !std::isfinite(k.cy)) {
    ThrowInvalid("invalid_intrinsics", "intrinsics fx, fy, cx, cy must be finite numbers");
  }
  if (!(k.fx > 0.0)) ThrowInvalid("invalid_intrinsics", "intrinsics.fx must be > 0 (got " + Num(k.fx) + ")");
  if (!(k.fy > 0.0)) ThrowInvalid("invalid_intrinsics", "intrinsics.fy must be > 0 (got " + Num(k.fy) + ")");
  if (k.width < 1 || k.width > kMaxImageSide) {
    ThrowInvalid("invalid_intrinsics",
                 "intrinsics.width must be in [1, 4096] (got " + std::to_string(k.width) + ")");
  }
  if (k.height < 1 || k.height > kMaxImageSide) {
    ThrowInvalid("invalid_intrinsics",
                 "intrinsics.height must be in [1, 4096] (got " + std::to_string(k.height) + ")");
  }
}

void Validate(const DepthOptions& o) {
  if (!std::isfinite(o.min_range_m) || o.min_range_m < 0.0) {
    ThrowInvalid("invalid_sensor",
                 "min_range_m must be a finite number >= 0 (got " + Num(o.min_range_m) + ")");
  }
  if (!std::isfinite(o.max_range_m) || o.max_range_m < 0.0) {
    ThrowInvalid("invalid_sensor",
                 "max_range_m must be a finite number >= 0 (got " + Num(o.max_range_m) + ")");
  }
  if (o.max_range_m > 0.0 && o.max_range_m <= o.min_range_m) {
    ThrowInvalid("invalid_sensor",
                 "max_range_m must be 0 (none) or > min_range_m (got " + Num(o.max_range_m) + ")");
  }
  if (o.stride < 1 || o.stride > kMaxStride) {
    ThrowInvalid("invalid_sensor", "stride must be in [1, 4096] (got " + std::to_string(o.stride) + ")");
  }
}

Points3f BackProject(const uint16_t* depth, uint32_t width, uint32_t height, const CameraIntrinsics& k,
                     float depth_scale, const DepthOptions& o) {
  Validate(k);
  Validate(o);
  if (width != k.width || height != k.height) {
    ThrowInvalid("wrong_image_size", "depth image is " + std::to_string(width) + "x" +
                                         std::to_string(height) + " but the intrinsics say " +
                                         std::to_string(k.width) + "x" + std::to_string(k.height));
  }
  if (!std::isfinite(depth_scale) || !(depth_scale > 0.0f)) {
    ThrowInvalid("invalid_frame", "depth_scale must be a finite number > 0 (got " + Num(depth_scale) + ")");
  }

  const auto stride = static_cast<uint32_t>(o.stride);
  const uint32_t columns = (width + stride - 1) / stride;
  const uint32_t rows = (height + stride - 1) / stride;
  // Per-column and per-row factors, so the pixel loop is two multiplies and a divide.
  std::vector<float> x_per_z(columns);
  for (uint32_t i = 0; i < columns; ++i) x_per_z[i] = static_cast<float>((i * stride - k.cx) / k.fx);
  const float min_z = static_cast<float>(o.min_range_m);

  Points3f points_camera;
  points_camera.reserve(static_cast<size_t>(columns) * rows);
  for (uint32_t v = 0; v < height; v += stride) {
    const uint16_t* row = depth + static_cast<size_t>(v) * width;
    const float y_per_z = static_cast<float>((v - k.cy) / k.fy);
    for (uint32_t i = 0; i < columns; ++i) {
      const uint16_t d = row[i * stride];
      if (d == 0) continue;
      const float z = static_cast<float>(d) / depth_scale;
      if (z < min_z) continue;
      points_camera.emplace_back(x_per_z[i] * z, y_per_z * z, z);
    }
  }
  return points_camera;
}

ScanPoints LaserToPoints(const LaserScan& scan, double sensor_max_range_m) {
  if (!std::isfinite(scan.angle_min) || !std::isfinite(scan.angle_increment)) {
    ThrowInvalid("invalid_frame", "laser scan angles must be finite numbers");
  }
  if (scan.angle_increment == 0.0f) ThrowInvalid("invalid_frame", "laser scan angle_increment must not be 0");
  if (scan.ranges.size() > kMaxLaserRanges) {
    ThrowInvalid("invalid_frame", "laser scan has " + std::to_string(scan.ranges.size()) +
                                      " ranges, more than the limit of 100000");
  }
  if (!std::isfinite(scan.range_min) || scan.range_min < 0.0f) {
    ThrowInvalid("invalid_frame",
                 "laser scan range_min must be a finite number >= 0 (got " + Num(scan.range_min) + ")");
  }
  if (!(scan.range_max > scan.range_min)) {  // also rejects NaN
    ThrowInvalid("invalid_frame",
                 "laser scan range_max must be > range_min (got " + Num(scan.range_max) + ")");
  }
  if (!std::isfinite(sensor_max_range_m) || sensor_max_range_m < 0.0) {
    ThrowInvalid("invalid_sensor",
                 "max_range_m must be a finite number >= 0 (got " + Num(sensor_max_range_m) + ")");
  }

  double cut_m = static_cast<double>(scan.range_max);  // may be +inf
  if (sensor_max_range_m > 0.0) cut_m = std::min(cut_m, sensor_max_range_m);
  const bool limited = std::isfinite(cut_m);
  const double beyond_m = cut_m + kBeyondMaxRangeM;

  ScanPoints out;
  out.max_range_m = limited ? cut_m : -1.0;
  out.points_sensor.reserve(scan.ranges.size());
  for (size_t i = 0; i < scan.ranges.size(); ++i) {
    const float r = scan.ranges[i];
    if (!std::isfinite(r) || r < scan.range_min) continue;
    const double range_m = (limited && r >= cut_m) ? beyond_m : static_cast<double>(r);
    const double angle = static_cast<double>(scan.angle_min) + static_cast<double>(i) * scan.angle_increment;
    out.points_sensor.emplace_back(static_cast<float>(range_m * std::cos(angle)),
                                   static_cast<float>(range_m * std::sin(angle)), 0.0f);
  }
  return out;
}

Points3f Transform(const Points3f& points_a, const Pose3& T_b_a) {
  const Eigen::Matrix3d R = T_b_a.linear();
  const Eigen::Vector3d t = T_b_a.translation();
  Points3f points_b;
  points_b.reserve(points_a.size());
  for (const Eigen::Vector3f& p : points_a) points_b.emplace_back((R * p.cast<double>() + t).cast<float>());
  return points_b;
}

}  // namespace mapfuse::core
