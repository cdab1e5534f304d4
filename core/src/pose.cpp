#include "mapfuse/core/pose.h"

#include <algorithm>
#include <cassert>
#include <cmath>
#include <iterator>
#include <limits>
#include <string>

#include "mapfuse/core/error.h"

namespace mapfuse::core {
namespace {

constexpr double kMinQuaternionNorm = 1e-6;
constexpr double kMaxKeepS = 1e6;

// b - a for b >= a, exact even when the difference does not fit in int64.
uint64_t StampDifference(int64_t a, int64_t b) { return static_cast<uint64_t>(b) - static_cast<uint64_t>(a); }

}  // namespace

Pose3 PoseFromArray(const std::array<double, 7>& v) {
  for (double x : v) {
    if (!std::isfinite(x)) ThrowInvalid("invalid_pose", "pose values must be finite numbers");
  }
  Eigen::Quaterniond q(v[6], v[3], v[4], v[5]);
  const double norm = q.norm();
  if (norm < kMinQuaternionNorm) {
    ThrowInvalid("invalid_pose",
                 "pose quaternion [qx, qy, qz, qw] must not be zero (norm " + std::to_string(norm) + ")");
  }
  q.coeffs() /= norm;
  Pose3 pose = Pose3::Identity();
  pose.linear() = q.toRotationMatrix();
  pose.translation() = Eigen::Vector3d(v[0], v[1], v[2]);
  return pose;
}

std::array<double, 7> PoseToArray(const Pose3& pose) {
  Eigen::Quaterniond q(pose.linear());
  if (q.w() < 0.0) q.coeffs() = -q.coeffs();
  const Eigen::Vector3d& t = pose.translation();
  return {t.x(), t.y(), t.z(), q.x(), q.y(), q.z(), q.w()};
}

Pose3 PoseFromPlanar(double x_m, double y_m, double theta_rad) {
  if (!std::isfinite(x_m) || !std::isfinite(y_m) || !std::isfinite(theta_rad)) {
    ThrowInvalid("invalid_pose", "planar pose x, y, theta must be finite numbers");
  }
  Pose3 pose = Pose3::Identity();
  pose.linear() = Eigen::AngleAxisd(theta_rad, Eigen::Vector3d::UnitZ()).toRotationMatrix();
  pose.translation() = Eigen::Vector3d(x_m, y_m, 0.0);
  return pose;
}

Pose3 Interpolate(const Pose3& a, const Pose3& b, double t) {
  assert(t >= 0.0 && t <= 1.0);
  const Eigen::Quaterniond qa(a.linear());
  const Eigen::Quaterniond qb(b.linear());
  Pose3 pose = Pose3::Identity();
  // Eigen's slerp takes the shorter arc (it flips qb when qa·qb < 0).
  pose.linear() = qa.slerp(t, qb).normalized().toRotationMatrix();
  pose.translation() = (1.0 - t) * a.translation() + t * b.translation();
  return pose;
}

OdometryBuffer::OdometryBuffer(const Options& options) {
  if (!std::isfinite(options.keep_s) || options.keep_s <= 0.0 || options.keep_s > kMaxKeepS) {
    ThrowInvalid("invalid_options",
                 "odometry keep_s must be in (0, 1e6] seconds (got " + std::to_string(options.keep_s) + ")");
  }
  keep_ns_ = static_cast<int64_t>(std::llround(options.keep_s * 1e9));
}

OdometryBuffer::OdometryBuffer() : OdometryBuffer(Options()) {}

void OdometryBuffer::Add(int64_t stamp_ns, const Pose3& T_odom_base) {
  if (!entries_.empty()) {
    Entry& newest = entries_.back();
    if (stamp_ns < newest.stamp_ns) {
      ThrowInvalid("out_of_order", "odometry stamp " + std::to_string(stamp_ns) +
                                       " ns is before the last one (" + std::to_string(newest.stamp_ns) +
                                       " ns)");
    }
    if (stamp_ns == newest.stamp_ns) {
      newest.T_odom_base = T_odom_base;
      return;
    }
  }
  entries_.push_back({stamp_ns, T_odom_base});
  // Saturate instead of overflowing for stamps near the bottom of the int64 range.
  const int64_t cutoff_ns = stamp_ns < std::numeric_limits<int64_t>::min() + keep_ns_
                                ? std::numeric_limits<int64_t>::min()
                                : stamp_ns - keep_ns_;
  while (entries_.size() > 2 && entries_.front().stamp_ns < cutoff_ns) entries_.pop_front();
}

OdometryBuffer::Lookup OdometryBuffer::At(int64_t stamp_ns, Pose3& T_odom_base) const {
  if (entries_.empty()) return Lookup::kEmpty;
  if (stamp_ns < entries_.front().stamp_ns) return Lookup::kTooOld;
  if (stamp_ns > entries_.back().stamp_ns) return Lookup::kNotYet;
  // First entry at or after the stamp; exists because stamp <= newest.
  const auto after = std::lower_bound(entries_.begin(), entries_.end(), stamp_ns,
                                      [](const Entry& e, int64_t s) { return e.stamp_ns < s; });
  if (after->stamp_ns == stamp_ns) {
    T_odom_base = after->T_odom_base;
    return Lookup::kOk;
  }
  // stamp > oldest, so a strictly earlier entry exists.
  const auto before = std::prev(after);
  const double t = static_cast<double>(StampDifference(before->stamp_ns, stamp_ns)) /
                   static_cast<double>(StampDifference(before->stamp_ns, after->stamp_ns));
  T_odom_base = Interpolate(before->T_odom_base, after->T_odom_base, std::clamp(t, 0.0, 1.0));
  return Lookup::kOk;
}

}  // namespace mapfuse::core
