// Trajectory evaluation with the TUM RGB-D benchmark's semantics (Sturm et al., "A Benchmark for the
// Evaluation of RGB-D SLAM Systems", IROS 2012; its tools associate.py, evaluate_ate.py and
// evaluate_rpe.py): greedy timestamp association, the absolute trajectory error after a closed-form
// rigid (Horn) alignment, and the relative pose error over a fixed time / distance delta.
// docs/rgbd-slam.md#evaluation says where we differ from the scripts (random pair sampling).
#pragma once

#include <Eigen/Geometry>
#include <cstddef>
#include <cstdint>
#include <utility>
#include <vector>

namespace mapfuse::vslam {

/// A camera pose with its stamp: T_world_camera (the TUM file's pose).
struct StampedPose {
  int64_t stamp_ns = 0;
  Eigen::Isometry3d T_world_camera = Eigen::Isometry3d::Identity();
};

/// associate.py: every pair (a, b) with |a - (b + offset)| < max_difference is a candidate; candidates
/// are taken in increasing difference (ties by a, then b) while both stamps are unused.
struct AssociationOptions {
  double max_difference_s = 0.02;  ///< >= 0; associate.py's default
  double offset_s = 0.0;           ///< added to the second list's stamps
};

/// Index pairs (into `first`, into `second`) sorted by the first index. Neither list needs to be
/// sorted. Thread safe.
[[nodiscard]] std::vector<std::pair<size_t, size_t>> AssociateStamps(const std::vector<int64_t>& first,
                                                                     const std::vector<int64_t>& second,
                                                                     const AssociationOptions& options);

/// The statistics both scripts print, over a list of errors.
struct ErrorSummary {
  size_t count = 0;
  double rmse = 0, mean = 0, median = 0, std = 0, min = 0, max = 0;  ///< std: population (numpy.std)
};

/// rmse, mean, median (numpy's: the mean of the two middle values for an even count), std, min, max.
[[nodiscard]] ErrorSummary Summarize(std::vector<double> errors);

/// How the estimate is aligned to the reference before the ATE is taken.
enum class Alignment {
  kNone,        ///< as given (both already in one frame)
  kRigid,       ///< evaluate_ate.py: Horn's closed form, rotation and translation (the default)
  kSimilarity,  ///< Umeyama with scale (monocular estimates; evo's --correct_scale)
};

struct AteOptions {
  AssociationOptions association;
  Alignment alignment = Alignment::kRigid;
};

struct AteResult {
  ErrorSummary translation_m;                                           ///< |T_ref_est p_est - p_ref| per pair
  Eigen::Isometry3d T_reference_estimate = Eigen::Isometry3d::Identity(); ///< the alignment found
  double scale = 1.0;                                                   ///< 1 unless kSimilarity
  size_t reference_poses = 0, estimate_poses = 0;
};

/// evaluate_ate.py REFERENCE ESTIMATE: associates by stamp, aligns the estimated positions to the
/// reference positions, and summarises the position errors. Throws core::Error(kInvalidArgument,
/// "too_few_matches") with fewer than 3 associated pairs (2 for kNone). Thread safe.
[[nodiscard]] AteResult ComputeAte(const std::vector<StampedPose>& reference, const std::vector<StampedPose>& estimate,
                                   const AteOptions& options);

/// What evaluate_rpe.py's --delta is measured in.
enum class DeltaUnit {
  kSeconds,  ///< "s": drift per second with delta 1 (the benchmark's default)
  kMetres,   ///< "m": along the estimate's path; drift per metre with delta 1
  kRadians,  ///< "rad": of rotation along the estimate's path
  kFrames,   ///< "f": estimate poses
};

struct RpeOptions {
  double delta = 1.0;  ///< > 0, in `unit`
  DeltaUnit unit = DeltaUnit::kSeconds;
  /// Pairs (i, j) of estimate poses: with fixed_delta, j is the pose whose index (time, distance...)
  /// is closest to index(i) + delta, for every i (pairs ending on the last pose dropped, as the
  /// script does); without, every pair (i, j) — or max_pairs of them drawn at random.
  bool fixed_delta = true;
  /// 0: all. Over it, max_pairs pairs are drawn with std::mt19937_64(seed) (the script uses Python's
  /// random: the same distribution, not the same draws).
  size_t max_pairs = 10000;
  uint64_t seed = 1;
  double offset_s = 0.0;  ///< added to estimate stamps when looking up reference poses
};

struct RpeResult {
  ErrorSummary translation_m;   ///< |t(E)|, E = (est_i^-1 est_j)^-1 (ref_i^-1 ref_j)
  ErrorSummary rotation_rad;    ///< angle of R(E)
  size_t pairs_skipped = 0;     ///< an end had no reference pose within twice the reference's median interval
};

/// evaluate_rpe.py REFERENCE ESTIMATE --fixed_delta --delta D --delta_unit U: each estimate pose is
/// matched to the reference pose nearest in stamp. Throws core::Error(kInvalidArgument,
/// "too_few_matches") when no pair can be scored, "invalid_rpe_options" for delta <= 0. Thread safe.
[[nodiscard]] RpeResult ComputeRpe(const std::vector<StampedPose>& reference, const std::vector<StampedPose>& estimate,
                                   const RpeOptions& options);

}  // namespace mapfuse::vslam
