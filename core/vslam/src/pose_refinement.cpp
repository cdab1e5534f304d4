#include "pose_refinement.h"

#include <Eigen/Cholesky>
#include <algorithm>
#include <cmath>

namespace mapfuse::vslam {
namespace {

constexpr double kMinDepthM = 0.05;  // a point closer (or behind) cannot be an inlier
constexpr int kMinObservations = 6;

Eigen::Matrix3d Skew(const Eigen::Vector3d& v) {
  Eigen::Matrix3d m;
  m << 0, -v.z(), v.y(), v.z(), 0, -v.x(), -v.y(), v.x(), 0;
  return m;
}

// Whitened residual (2 or 3 rows) of one observation at T_camera_world; false behind the camera.
bool Residual(const PinholeCamera& camera, const PoseObservation& o, const Eigen::Matrix3d& R,
              const Eigen::Vector3d& t, Eigen::Vector3d& r, Eigen::Vector3d& p) {
  p = R * o.point + t;
  if (p.z() < kMinDepthM) return false;
  r.x() = (camera.fx * p.x() / p.z() + camera.cx - o.pixel.x()) / o.pixel_sigma_px;
  r.y() = (camera.fy * p.y() / p.z() + camera.cy - o.pixel.y()) / o.pixel_sigma_px;
  r.z() = o.depth_m > 0 ? (p.z() - o.depth_m) / o.depth_sigma_m : 0.0;
  return true;
}

double Chi2Threshold(const PoseObservation& o, const PoseRefinementOptions& options) {
  return o.depth_m > 0 ? options.chi2_3d : options.chi2_2d;
}

}  // namespace

PoseRefinementResult RefinePose(const PinholeCamera& camera, const std::vector<PoseObservation>& observations,
                                const Eigen::Isometry3d& T_world_camera, std::vector<uint8_t> inlier,
                                const PoseRefinementOptions& options) {
  PoseRefinementResult result;
  result.T_world_camera = T_world_camera;
  if (inlier.size() != observations.size()) inlier.assign(observations.size(), 1);
  const Eigen::Isometry3d T_camera_world = T_world_camera.inverse();
  Eigen::Matrix3d R = T_camera_world.linear();
  Eigen::Vector3d t = T_camera_world.translation();
  Eigen::Vector3d r, p;
  for (int round = 0; round < options.rounds; ++round) {
    const bool robust = round < options.robust_rounds;
    for (int it = 0; it < options.iterations; ++it) {
      Eigen::Matrix<double, 6, 6> H = Eigen::Matrix<double, 6, 6>::Zero();
      Eigen::Matrix<double, 6, 1> b = Eigen::Matrix<double, 6, 1>::Zero();
      int used = 0;
      for (size_t i = 0; i < observations.size(); ++i) {
        if (!inlier[i]) continue;
        const PoseObservation& o = observations[i];
        if (!Residual(camera, o, R, t, r, p)) continue;
        const int rows = o.depth_m > 0 ? 3 : 2;
        double w = 1.0;
        if (robust) {
          const double norm = r.head(rows).norm(), delta = std::sqrt(Chi2Threshold(o, options));
          if (norm > delta) w = delta / norm;
        }
        // d p / d (omega, nu) for the update R <- Exp(omega) R, t <- Exp(omega) t + nu.
        Eigen::Matrix<double, 3, 6> dp;
        dp.leftCols<3>() = -Skew(p);
        dp.rightCols<3>().setIdentity();
        const double iz = 1.0 / p.z();
        Eigen::Matrix<double, 3, 3> dr = Eigen::Matrix3d::Zero();
        dr.row(0) << camera.fx * iz, 0, -camera.fx * p.x() * iz * iz;
        dr.row(1) << 0, camera.fy * iz, -camera.fy * p.y() * iz * iz;
        dr.row(0) /= o.pixel_sigma_px;
        dr.row(1) /= o.pixel_sigma_px;
        if (rows == 3) dr.row(2) << 0, 0, 1.0 / o.depth_sigma_m;
        const Eigen::Matrix<double, 3, 6> J = dr * dp;
        H.noalias() += w * J.topRows(rows).transpose() * J.topRows(rows);
        b.noalias() += w * J.topRows(rows).transpose() * r.head(rows);
        ++used;
      }
      if (used < kMinObservations) return result;
      const Eigen::LDLT<Eigen::Matrix<double, 6, 6>> ldlt(H);
      if (ldlt.info() != Eigen::Success) return result;
      const Eigen::Matrix<double, 6, 1> delta = -ldlt.solve(b);
      if (!delta.allFinite()) return result;
      const double angle = delta.head<3>().norm();
      const Eigen::Matrix3d dR = angle > 0
                                     ? Eigen::AngleAxisd(angle, delta.head<3>() / angle).toRotationMatrix()
                                     : Eigen::Matrix3d::Identity();
      R = dR * R;
      t = dR * t + delta.tail<3>();
      if (angle < 1e-7 && delta.tail<3>().norm() < 1e-7) break;
    }
    // Re-classify every observation at the new pose.
    int count = 0;
    for (size_t i = 0; i < observations.size(); ++i) {
      const PoseObservation& o = observations[i];
      const bool in = Residual(camera, o, R, t, r, p) && r.squaredNorm() < Chi2Threshold(o, options);
      inlier[i] = in ? 1 : 0;
      count += in;
    }
    if (count < kMinObservations) return result;
  }
  // Re-orthonormalise after the products of small rotations.
  const Eigen::Quaterniond q(R);
  Eigen::Isometry3d T_cw = Eigen::Isometry3d::Identity();
  T_cw.linear() = q.normalized().toRotationMatrix();
  T_cw.translation() = t;
  result.T_world_camera = T_cw.inverse();
  if (!result.T_world_camera.matrix().allFinite()) {
    result.T_world_camera = T_world_camera;
    return result;
  }
  result.inlier = std::move(inlier);
  result.inliers = static_cast<int>(std::count(result.inlier.begin(), result.inlier.end(), 1));
  result.ok = true;
  return result;
}

}  // namespace mapfuse::vslam
