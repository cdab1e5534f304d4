// Rigid alignment of an initial-guess cloud to the measured cloud (issue 4): PCL's ICP or GICP behind
// a PCL-free interface.
#pragma once

#include <Eigen/Geometry>
#include <cstddef>
#include <cstdint>

#include "mapfuse/core/geometry.h"

namespace mapfuse::core {

/// Registration algorithm.
enum class AlignMethod : uint8_t {
  kIcp,   ///< point-to-point ICP (pcl::IterativeClosestPoint)
  kGicp,  ///< plane-to-plane generalised ICP, Segal et al. 2009 (pcl::GeneralizedIterativeClosestPoint)
};

/// How to align; checked by AlignCloud.
struct AlignOptions {
  AlignMethod method = AlignMethod::kIcp;
  double max_correspondence_m = 0.25;  ///< > 0: pairs farther apart are ignored, and are not inliers
  int max_iterations = 50;             ///< 1..1000
  double downsample_m = 0.0;  ///< voxel-grid both clouds first with this leaf (0: no; else 0.001..10)
  /// Either cloud with more points after downsampling: Error(kPayloadTooLarge, "too_large"), before any
  /// work (GICP's cost grows with points x iterations).
  size_t max_points = 1'000'000;
};

/// What the alignment found.
struct AlignResult {
  Eigen::Isometry3d correction = Eigen::Isometry3d::Identity();  ///< target ≈ correction * source
  /// Mean squared distance from the aligned source points to their nearest target point, over the
  /// points with one within max_correspondence_m (PCL's getFitnessScore, but thresholded on the
  /// distance, where PCL compares the squared distance); max_correspondence_m^2 if there are none.
  double fitness_m2 = 0.0;
  double inlier_ratio =
      0.0;  ///< share of aligned source points with a target point within max_correspondence_m
  bool converged =
      false;  ///< PCL's criteria met before max_iterations (hitting the limit is not convergence)
  size_t source_points = 0, target_points = 0;  ///< after dropping non-finite points and downsampling
};

/// Aligns `source_map` (the initial-guess samples already placed by the user's transform) to
/// `target_map` (the measured cloud), both in the map frame, starting from identity. Non-finite points
/// are dropped. Throws Error(kInvalidArgument, "invalid_parameter") for bad options and
/// Error(kInvalidArgument, "alignment_failed") when either cloud has fewer than 10 points (after
/// downsampling). Pure function, thread safe; cost grows with the cloud sizes times the iterations
/// (downsample large clouds).
[[nodiscard]] AlignResult AlignCloud(const Points3f& source_map, const Points3f& target_map,
                                     const AlignOptions& options);

}  // namespace mapfuse::core
