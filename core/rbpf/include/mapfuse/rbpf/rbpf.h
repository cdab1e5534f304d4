// A Rao-Blackwellized particle filter for 2D laser SLAM with the improved proposal of Grisetti,
// Stachniss, Burgard, "Improved techniques for grid mapping with Rao-Blackwellized particle filters"
// (IEEE T-RO 2007): each particle matches its scan against its own grid from the odometry's
// prediction, samples its pose from the Gaussian fitted to the likelihood around the match (eq. 9-11;
// from the motion model when the match fails), is weighted by that Gaussian's normaliser eta, and the
// filter resamples selectively when N_eff drops under a threshold. The algorithm as built and its
// evaluation: docs/rbpf.md.
#pragma once

#include <cstddef>
#include <cstdint>
#include <memory>
#include <random>
#include <vector>

#include "mapfuse/rbpf/grid.h"
#include "mapfuse/rbpf/motion_model.h"
#include "mapfuse/rbpf/options.h"
#include "mapfuse/rbpf/pose2.h"
#include "mapfuse/rbpf/scan.h"
#include "mapfuse/rbpf/scan_matcher.h"

namespace mapfuse::rbpf {

/// The pose of the base at one processed scan, with the scan's id and stamp.
struct TrajectoryPose {
  int64_t id = 0;
  int64_t stamp_ns = 0;
  Pose2 T_map_base;
};

/// What one Process() call did.
struct UpdateResult {
  size_t scan_index = 0;  ///< 0-based count of the scans processed before this one
  bool updated = false;   ///< the filter ran (first scan, or moved past linear/angular_update)
  /// The best particle's pose at this scan; between updates the last best pose composed with the
  /// odometry increment since.
  Pose2 T_map_base;
  double n_eff = 0.0;  ///< effective number of particles after this update's weighting; NaN when not updated
  bool resampled = false;
  int matched_particles = 0;  ///< particles whose scan match succeeded (the rest used the motion model)
  /// The best trajectory moved by more than correction_tolerance_m/_rad at some scan already reported
  /// (the best particle changed lineage): the session should send BestTrajectory() as a correction.
  bool trajectory_changed = false;
  size_t first_changed_scan = 0;  ///< when trajectory_changed: the first scan index that moved
};

/// The filter. Not thread safe: one owner calls it from one thread at a time; the const methods may
/// run concurrently with each other but not with Process().
class Rbpf {
 public:
  /// Throws core::Error(kInvalidArgument, "invalid_rbpf_options") (Validate). The robot starts at
  /// `T_map_base_initial` (the session's initial_pose) in every particle.
  Rbpf(const RbpfOptions& options, const Pose2& T_map_base_initial);
  ~Rbpf();
  Rbpf(const Rbpf&) = delete;
  Rbpf& operator=(const Rbpf&) = delete;
  Rbpf(Rbpf&&) noexcept;
  Rbpf& operator=(Rbpf&&) noexcept;

  /// Feeds one scan with the odometry at its stamp. Bad input throws core::Error(kInvalidArgument)
  /// and leaves the filter as it was: "rbpf_invalid_scan" (CheckScanGeometry), "rbpf_beam_count"
  /// (angle_min, angle_increment or the number of ranges differ from the first scan's),
  /// "rbpf_invalid_odometry" (non-finite pose), "rbpf_out_of_order" (scan or odometry stamp older than
  /// the previous one), "rbpf_odometry_jump" (increment over max_odometry_step_m). NaN, inf, negative
  /// and out-of-range ranges are not errors: see PrepareScan.
  UpdateResult Process(const Odometry2& odom, const LaserScan2& scan);

  /// The best particle's pose at every processed scan, in processing order.
  [[nodiscard]] std::vector<TrajectoryPose> BestTrajectory() const;
  /// The best particle's grid (empty before the first scan). The reference is valid until the next
  /// Process(); a reader on another thread (the grid endpoint) needs the owner to Export() it, e.g.
  /// under the session's lock or on its worker thread.
  [[nodiscard]] const TiledGrid& BestGrid() const;
  /// The best particle's pose at the last processed scan (the initial pose before any).
  [[nodiscard]] Pose2 BestPose() const;

  [[nodiscard]] const RbpfOptions& options() const { return options_; }
  [[nodiscard]] size_t ScanCount() const { return scans_.size(); }
  [[nodiscard]] size_t UpdateCount() const { return updates_; }
  /// Bytes of the particles' grids and trajectory nodes, each shared object counted once, divided by
  /// the number of particles; plus the per-scan records once.
  [[nodiscard]] double MemoryPerParticleBytes() const;

 private:
  struct Node;
  struct Particle;
  struct ScanRecord {
    int64_t id;
    int64_t stamp_ns;
    Pose2 odom;
  };

  void Initialise(const PreparedScan& scan);
  void Update(const PreparedScan& scan, UpdateResult& result);
  [[nodiscard]] Pose2 PoseAt(const Node& node, size_t scan_index) const;
  void CheckCorrection(UpdateResult& result);

  RbpfOptions options_;
  OdometryMotionModel motion_;
  ScanMatcher matcher_;
  std::mt19937_64 rng_;
  std::vector<Particle> particles_;
  size_t best_ = 0;
  std::vector<ScanRecord> scans_;
  Pose2 odom_last_update_;
  double linear_since_update_m_ = 0.0;
  double angular_since_update_rad_ = 0.0;
  size_t updates_ = 0;
  bool have_geometry_ = false;
  float angle_min_ = 0.0f;
  float angle_increment_ = 0.0f;
  size_t beam_count_ = 0;
  int64_t odom_stamp_ns_ = 0;
  std::shared_ptr<Node> reported_head_;  ///< best particle's node when poses were last reported
  std::vector<Pose2> reported_;          ///< the pose reported for each scan (the session's view)
  Pose2 initial_;
  TiledGrid empty_grid_{options_.resolution_m};
};

}  // namespace mapfuse::rbpf
