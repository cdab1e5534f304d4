// Planar poses for the laser SLAM filter. Convention as in core (docs/architecture.md#frames):
// `T_a_b` maps points in frame b to frame a, and `Compose(T_a_b, T_b_c) = T_a_c`.
#pragma once

#include <cmath>
#include <cstdint>
#include <numbers>

namespace mapfuse::rbpf {

/// A rigid planar transform: rotation of theta_rad about +z (counter-clockwise), then translation.
struct Pose2 {
  double x_m = 0.0;
  double y_m = 0.0;
  double theta_rad = 0.0;  ///< kept in (-pi, pi] by the functions below
};

/// The angle in (-pi, pi].
[[nodiscard]] inline double NormalizeAngle(double a_rad) {
  a_rad = std::remainder(a_rad, 2.0 * std::numbers::pi);
  return a_rad <= -std::numbers::pi ? a_rad + 2.0 * std::numbers::pi : a_rad;
}

/// T_a_c = T_a_b * T_b_c.
[[nodiscard]] inline Pose2 Compose(const Pose2& T_a_b, const Pose2& T_b_c) {
  const double c = std::cos(T_a_b.theta_rad);
  const double s = std::sin(T_a_b.theta_rad);
  return {T_a_b.x_m + c * T_b_c.x_m - s * T_b_c.y_m, T_a_b.y_m + s * T_b_c.x_m + c * T_b_c.y_m,
          NormalizeAngle(T_a_b.theta_rad + T_b_c.theta_rad)};
}

/// T_b_a from T_a_b.
[[nodiscard]] inline Pose2 Inverse(const Pose2& T_a_b) {
  const double c = std::cos(T_a_b.theta_rad);
  const double s = std::sin(T_a_b.theta_rad);
  return {-c * T_a_b.x_m - s * T_a_b.y_m, s * T_a_b.x_m - c * T_a_b.y_m, NormalizeAngle(-T_a_b.theta_rad)};
}

/// T_a_b^-1 * T_a_c = T_b_c: pose c seen from pose b (the odometry increment from b to c).
[[nodiscard]] inline Pose2 Between(const Pose2& T_a_b, const Pose2& T_a_c) {
  return Compose(Inverse(T_a_b), T_a_c);
}

/// Whether all three values are finite.
[[nodiscard]] inline bool IsFinite(const Pose2& p) {
  return std::isfinite(p.x_m) && std::isfinite(p.y_m) && std::isfinite(p.theta_rad);
}

}  // namespace mapfuse::rbpf
