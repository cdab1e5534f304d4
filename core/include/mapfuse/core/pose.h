// Rigid poses and the odometry buffer that interpolates them at sensor timestamps.
// Convention (docs/architecture.md#frames): `T_a_b` maps points expressed in frame b to frame a, so
// `points_a = T_a_b * points_b` and `T_a_c = T_a_b * T_b_c`.
#pragma once

#include <Eigen/Geometry>
#include <array>
#include <cstdint>
#include <deque>

namespace mapfuse::core {

/// A rigid transform; `T_a_b` maps points in frame b to frame a.
using Pose3 = Eigen::Isometry3d;

/// A pose from the wire form `[tx, ty, tz, qx, qy, qz, qw]` (metres; vector part first, as TUM).
/// The quaternion is normalised. Throws Error(kInvalidArgument, "invalid_pose") on a non-finite value
/// or a quaternion of norm < 1e-6.
[[nodiscard]] Pose3 PoseFromArray(const std::array<double, 7>& values);

/// The wire form `[tx, ty, tz, qx, qy, qz, qw]` of a pose, with qw >= 0 (q and -q are the same rotation).
[[nodiscard]] std::array<double, 7> PoseToArray(const Pose3& pose);

/// A planar pose: translation (x, y, 0), rotation of `theta` radians about +z (counter-clockwise).
/// Throws Error(kInvalidArgument, "invalid_pose") on a non-finite value.
[[nodiscard]] Pose3 PoseFromPlanar(double x_m, double y_m, double theta_rad);

/// The pose a fraction `t` in [0, 1] of the way from `a` to `b`: translations interpolated linearly,
/// rotations by slerp along the shorter arc. t = 0 gives a, t = 1 gives b.
[[nodiscard]] Pose3 Interpolate(const Pose3& a, const Pose3& b, double t);

/// Recent odometry `T_odom_base` by timestamp, looked up at sensor timestamps by interpolation.
/// Keeps the last `keep_s` seconds (at least two entries). Not thread safe: one session owns it and
/// calls it from one thread at a time.
class OdometryBuffer {
 public:
  struct Options {
    double keep_s = 10.0;  ///< entries older than newest - keep_s are dropped; in (0, 1e6]
  };

  /// Result of a lookup.
  enum class Lookup {
    kOk,      ///< the pose was found or interpolated
    kTooOld,  ///< the stamp is before the oldest entry kept: it will never be answered
    kNotYet,  ///< the stamp is after the newest entry: odometry at or after it has not arrived yet
    kEmpty,   ///< no odometry at all yet
  };

  /// Throws Error(kInvalidArgument, "invalid_options") when keep_s is out of range.
  explicit OdometryBuffer(const Options& options);
  /// With the default Options.
  OdometryBuffer();

  /// Appends odometry at `stamp_ns`. An equal stamp replaces the newest entry; an older one throws
  /// Error(kInvalidArgument, "out_of_order") and changes nothing. Drops entries that fell out of the
  /// time window.
  void Add(int64_t stamp_ns, const Pose3& T_odom_base);

  /// The pose at `stamp_ns`, interpolated between the bracketing entries (exact at an entry's stamp).
  /// `T_odom_base` is written only when the result is kOk.
  [[nodiscard]] Lookup At(int64_t stamp_ns, Pose3& T_odom_base) const;

  [[nodiscard]] size_t size() const { return entries_.size(); }
  [[nodiscard]] bool empty() const { return entries_.empty(); }
  /// Stamp of the oldest / newest entry kept; only when not empty.
  [[nodiscard]] int64_t oldest_stamp_ns() const { return entries_.front().stamp_ns; }
  [[nodiscard]] int64_t newest_stamp_ns() const { return entries_.back().stamp_ns; }

 private:
  struct Entry {
    int64_t stamp_ns;
    Pose3 T_odom_base;
  };
  int64_t keep_ns_;
  std::deque<Entry> entries_;  ///< strictly increasing stamps
};

}  // namespace mapfuse::core
