#include "mapfuse/rbpf/motion_model.h"

#include <cmath>
#include <numbers>

namespace mapfuse::rbpf {
namespace {

constexpr double kMinTranslationM = 1e-3;  // below it the heading of the displacement is noise: rot1 = 0

}  // namespace

OdometryIncrement DecomposeIncrement(const Pose2& from, const Pose2& to) {
  OdometryIncrement inc;
  const double dx = to.x_m - from.x_m;
  const double dy = to.y_m - from.y_m;
  inc.trans_m = std::hypot(dx, dy);
  if (inc.trans_m >= kMinTranslationM) {
    inc.rot1_rad = NormalizeAngle(std::atan2(dy, dx) - from.theta_rad);
    if (std::abs(inc.rot1_rad) > std::numbers::pi / 2) {
      inc.backward = true;
      inc.rot1_rad = NormalizeAngle(inc.rot1_rad - std::numbers::pi);
    }
  }
  inc.rot2_rad = NormalizeAngle(to.theta_rad - from.theta_rad - inc.rot1_rad);
  return inc;
}

OdometryMotionModel::Sigmas OdometryMotionModel::SigmasOf(double rot1, double trans, double rot2) const {
  const MotionModelOptions& o = options_;
  const double r2 = o.min_sigma_rot_rad * o.min_sigma_rot_rad;
  const double t2 = o.min_sigma_trans_m * o.min_sigma_trans_m;
  return {std::sqrt(o.alpha1 * rot1 * rot1 + o.alpha2 * trans * trans + r2),
          std::sqrt(o.alpha3 * trans * trans + o.alpha4 * (rot1 * rot1 + rot2 * rot2) + t2),
          std::sqrt(o.alpha1 * rot2 * rot2 + o.alpha2 * trans * trans + r2)};
}

Pose2 OdometryMotionModel::Sample(const Pose2& T_map_prev, const Pose2& odom_prev, const Pose2& odom_now,
                                  std::mt19937_64& rng) const {
  const OdometryIncrement u = DecomposeIncrement(odom_prev, odom_now);
  const Sigmas sigma = SigmasOf(u.rot1_rad, u.trans_m, u.rot2_rad);
  std::normal_distribution<double> n01(0.0, 1.0);
  const double rot1 = u.rot1_rad - sigma.rot1 * n01(rng);
  const double trans = u.trans_m - sigma.trans * n01(rng);
  const double rot2 = u.rot2_rad - sigma.rot2 * n01(rng);
  const double heading = T_map_prev.theta_rad + rot1;
  const double signed_trans = u.backward ? -trans : trans;
  return {T_map_prev.x_m + signed_trans * std::cos(heading),
          T_map_prev.y_m + signed_trans * std::sin(heading), NormalizeAngle(heading + rot2)};
}

// The density of the same model linearised about the odometry's increment: in the frame of the previous
// pose turned by rot1 (along, perpendicular to the displacement), the displacement error is
// (n_trans, trans * n_rot1) and the heading error n_rot1 + n_rot2. This is a proper 3D Gaussian even
// for a turn on the spot, where the exact rot1 of a hypothesis is undefined.
double OdometryMotionModel::LogDensity(const Pose2& T_map_now, const Pose2& T_map_prev,
                                       const Pose2& odom_prev, const Pose2& odom_now) const {
  const OdometryIncrement u = DecomposeIncrement(odom_prev, odom_now);
  const Sigmas sigma = SigmasOf(u.rot1_rad, u.trans_m, u.rot2_rad);
  const double ts = u.backward ? -u.trans_m : u.trans_m;
  const double mx = ts * std::cos(u.rot1_rad);
  const double my = ts * std::sin(u.rot1_rad);
  const double mtheta = u.rot1_rad + u.rot2_rad;
  const Pose2 h = Between(T_map_prev, T_map_now);
  const double ex = h.x_m - mx;
  const double ey = h.y_m - my;
  const double etheta = NormalizeAngle(h.theta_rad - mtheta);
  const double c = std::cos(u.rot1_rad);
  const double s = std::sin(u.rot1_rad);
  const double along = c * ex + s * ey;
  const double perp = -s * ex + c * ey;
  const double min_t2 = options_.min_sigma_trans_m * options_.min_sigma_trans_m;
  const double var_along = sigma.trans * sigma.trans;
  // (perp, theta) block: [[ts^2 s1^2 + min_t^2, ts s1^2], [ts s1^2, s1^2 + s2^2]].
  const double s1 = sigma.rot1 * sigma.rot1;
  const double a = ts * ts * s1 + min_t2;
  const double b = ts * s1;
  const double d = s1 + sigma.rot2 * sigma.rot2;
  const double det = a * d - b * b;
  const double q =
      along * along / var_along + (d * perp * perp - 2.0 * b * perp * etheta + a * etheta * etheta) / det;
  return -0.5 * q - 0.5 * std::log(var_along * det);
}

}  // namespace mapfuse::rbpf
