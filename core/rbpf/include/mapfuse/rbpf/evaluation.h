// Evaluation of planar SLAM: the relation error of Kuemmerle et al., "On measuring the accuracy of
// SLAM algorithms" (Autonomous Robots 2009), and a seeded wheel-odometry noise model that turns a
// reference trajectory into the odometry a filter is fed (docs/rbpf.md#evaluation).
#pragma once

#include <cstddef>
#include <cstdint>
#include <vector>

#include "mapfuse/rbpf/pose2.h"
#include "mapfuse/rbpf/rbpf.h"

namespace mapfuse::rbpf {

/// A relation between two poses of the reference, by index into it.
struct Relation {
  size_t from = 0;
  size_t to = 0;
};

/// Which relations to score. Kuemmerle's relations are pairs of scans a human verified; here they are
/// every consecutive pair (i, i+1) and `random_pairs` pairs (i, i+s) with i uniform over the
/// trajectory and s uniform in [1, max_separation], drawn with std::mt19937_64(seed).
struct RelationOptions {
  bool consecutive = true;
  size_t random_pairs = 0;
  size_t max_separation = 50;  ///< >= 1
  uint64_t seed = 1;
};

/// The relations over a trajectory of `count` poses (none for count < 2). Thread safe.
[[nodiscard]] std::vector<Relation> MakeRelations(size_t count, const RelationOptions& options);

/// How estimate poses are found for reference poses.
enum class Association {
  kById,            ///< equal ids
  kByNearestStamp,  ///< the estimate pose nearest in stamp, within max_stamp_gap_ns
};

/// Mean and standard deviation (population) of one error.
struct ErrorStats {
  double mean = 0.0;
  double std = 0.0;
};

/// The relation error: for each relation (i, j) with reference increment d_ref = ref_i^-1 ref_j and
/// estimated d_est = est_i^-1 est_j, the translational error |t(d_ref^-1 d_est)| and the rotational
/// error |theta(d_ref^-1 d_est)|.
struct RelationError {
  ErrorStats translation_m;
  ErrorStats rotation_rad;
  size_t relations = 0;  ///< relations scored
  size_t unmatched = 0;  ///< relations skipped because an end had no estimate pose
};

/// Scores `estimate` against `reference` over `relations` (indices into reference). Throws
/// core::Error(kInvalidArgument, "invalid_relation") for an index out of range. Thread safe.
[[nodiscard]] RelationError ComputeRelationError(const std::vector<TrajectoryPose>& reference,
                                                 const std::vector<TrajectoryPose>& estimate,
                                                 const std::vector<Relation>& relations,
                                                 Association association, int64_t max_stamp_gap_ns = 0);

/// Wheel odometry made from a reference. Each reference increment (dx, dy, dtheta) in the robot frame,
/// of length d = |(dx, dy)|, becomes
///   dx' = (1 + scale_bias) dx + N(0, translation_sigma_fraction^2 * d * L),  dy' likewise,
///   dtheta' = dtheta + N(0, rotation_sigma_rad_per_m^2 * d * L + rotation_sigma_rad_per_rad^2 * |dtheta| * 1
///   rad),
/// with L = noise_length_m, drawn with std::mt19937_64(seed) in the order x, y, theta per increment;
/// the odometry is the composition of the noisy increments from the reference's first pose. The
/// variances grow with the distance (a random walk), so the drift after a path does not depend on how
/// densely the reference samples it: after L metres straight the translation error has a standard
/// deviation of translation_sigma_fraction * L per axis, and an increment exactly L long gets noise of
/// that fraction of its length (the "5 % of the distance" reading). CARMEN corrected logs: intel,
/// aces, csail ~0.3-0.9 m between scans, freiburg-079 ~0.09 m.
struct OdometryNoise {
  double translation_sigma_fraction = 0.05;  ///< >= 0
  double rotation_sigma_rad_per_m = 0.0349;  ///< >= 0 (2 deg over noise_length_m)
  double rotation_sigma_rad_per_rad = 0.02;  ///< >= 0
  double scale_bias = 0.02;                  ///< (-1, 1): odometry reads 2 % long
  uint64_t seed = 1;
  double noise_length_m = 1.0;  ///< L above; > 0
};

/// The noisy odometry for `reference` (same length, same ids and stamps). Throws core::Error(
/// kInvalidArgument, "invalid_odometry_noise") for negative or non-finite levels. Thread safe.
[[nodiscard]] std::vector<TrajectoryPose> MakeNoisyOdometry(const std::vector<TrajectoryPose>& reference,
                                                            const OdometryNoise& noise);

}  // namespace mapfuse::rbpf
