// Private: motion-only bundle adjustment of one camera pose against fixed 3D points, as ORB-SLAM2's
// PoseOptimization for RGB-D (Mur-Artal and Tardos 2017): whitened reprojection residuals and, where
// the frame measured the keypoint's depth, a depth residual (ORB-SLAM2 uses a virtual stereo
// coordinate; a depth in metres weighted by the sensor's sigma(z) carries the same information). Huber
// loss in the first rounds, then rounds that re-classify outliers by chi-square and drop them.
// Gauss-Newton on SE(3) with analytic Jacobians in Eigen rather than Ceres: one 6 x 6 system per
// iteration and no problem to build at each of the up to four calls a frame: about 3 % of the bench's
// CPU samples on the corridor loop (perf), half a millisecond a frame.
#pragma once

#include <Eigen/Geometry>
#include <cstdint>
#include <vector>

#include "mapfuse/vslam/options.h"

namespace mapfuse::vslam {

/// A fixed point seen by the camera.
struct PoseObservation {
  Eigen::Vector3d point;  ///< in the frame the pose is wanted in
  Eigen::Vector2d pixel;
  double pixel_sigma_px = 1.0;
  double depth_m = 0.0;        ///< measured by this frame at the keypoint; 0: none (2D only)
  double depth_sigma_m = 0.0;  ///< of the difference between the point's depth and depth_m
};

struct PoseRefinementOptions {
  int rounds = 4;
  int iterations = 10;     ///< Gauss-Newton iterations per round
  double chi2_2d = 5.991;  ///< 95 % of chi-square with 2 degrees of freedom
  double chi2_3d = 7.815;  ///< with 3
  int robust_rounds = 2;   ///< the first rounds with the Huber loss (at sqrt(chi2)), later ones plain
};

struct PoseRefinementResult {
  Eigen::Isometry3d T_world_camera = Eigen::Isometry3d::Identity();
  std::vector<uint8_t> inlier;  ///< per observation, after the last round
  int inliers = 0;
  bool ok = false;  ///< false: too few inliers or a degenerate system (T_world_camera is the input)
};

/// Refines T_world_camera starting from `inlier` (per observation; empty: all). Pure function.
[[nodiscard]] PoseRefinementResult RefinePose(const PinholeCamera& camera,
                                              const std::vector<PoseObservation>& observations,
                                              const Eigen::Isometry3d& T_world_camera,
                                              std::vector<uint8_t> inlier,
                                              const PoseRefinementOptions& options = {});

}  // namespace mapfuse::vslam
