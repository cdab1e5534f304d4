// Private: a streaming session's RBPF pose source (pose_source {"kind":"rbpf"}, docs/rbpf.md): the
// session's laser scans and odometry go into the particle filter (mapfuse::rbpf::Rbpf); every frame
// of the session (the scans, depth and cloud frames) is fused at the filter's pose; when the best
// particle's trajectory departs from what was fused, the session sends the corrected poses of the
// frames it committed as a pose correction (docs/refusion.md), and the best particle's grid is
// served live. Planar: the filter works in the map's x-y plane; z, roll and pitch come from the
// session's initial_pose.
#pragma once

#include <nlohmann/json_fwd.hpp>

#include <cstdint>
#include <string>
#include <memory>
#include <optional>
#include <vector>

#include "mapfuse/core/occupancy_map.h"
#include "mapfuse/core/pose.h"
#include "mapfuse/core/sensor.h"
#include "mapfuse/rbpf/options.h"
#include "mapfuse/rbpf/pose2.h"
#include "mapfuse/storage/store.h"

namespace mapfuse::rbpf {
class Rbpf;
}

namespace mapfuse::api {

/// A session's filter memory budget (RbpfSourceConfig::max_bytes): 2 GiB.
inline constexpr double kRbpfSessionMaxBytes = 2.0 * 1024 * 1024 * 1024;

/// The most one update can allocate: every particle clones each grid tile (64 x 64 cells) within
/// max_usable_range_m of the laser (what a 360-degree scan in open space touches).
[[nodiscard]] double RbpfWorstUpdateBytes(const rbpf::RbpfOptions& options);

/// The options the hello gives (ParseRbpfPoseSource).
struct RbpfSourceConfig {
  rbpf::RbpfOptions filter;
  core::Pose3 T_map_base_initial = core::Pose3::Identity();  ///< hello's initial_pose
  /// Grid snapshots for GET .../sessions/{sid}/grid are taken at most this often (worker thread).
  double grid_period_s = 0.5;
  /// The filter's memory (every particle's grid tiles and trajectory nodes) at most; past it, scans
  /// are refused with "rbpf_memory_limit" (docs/rbpf.md). The hello is refused when one update could
  /// need more (ParseRbpfOptions: particles x the tiles a scan may touch).
  double max_bytes = kRbpfSessionMaxBytes;
};

/// What the filter said about one scan.
struct RbpfScanOutcome {
  double n_eff = 0.0;
  bool updated = false;
  bool resampled = false;
  bool trajectory_changed = false;
};

/// Not thread safe: the session's worker thread alone calls it.
class RbpfPoseSource {
 public:
  /// `T_base_laser`: the session's laser sensor in the base frame (flattened to the plane for the
  /// filter). Throws core::Error "invalid_rbpf_options" for bad options.
  RbpfPoseSource(const RbpfSourceConfig& config, const core::Pose3& T_base_laser);
  ~RbpfPoseSource();
  RbpfPoseSource(const RbpfPoseSource&) = delete;
  RbpfPoseSource& operator=(const RbpfPoseSource&) = delete;

  /// Runs the filter on a laser scan (frame `seq` at `stamp_ns`) with the odometry at its stamp and
  /// gives the base's pose in the map frame to fuse the scan at. Throws the filter's core::Error
  /// (rbpf_beam_count, rbpf_out_of_order, rbpf_odometry_jump, ...) and then changes nothing.
  core::Pose3 OnScan(uint64_t seq, int64_t stamp_ns, const core::Pose3& T_odom_base, const core::LaserScan& scan,
                     RbpfScanOutcome& outcome);
  /// The pose of another frame (depth, cloud) at odometry `T_odom_base`: the last scan's filter pose
  /// composed with the odometry increment since that scan (before the first scan: the initial pose
  /// composed with the increment since the first odometry seen). Remembered for corrections.
  core::Pose3 OnFrame(uint64_t seq, int64_t stamp_ns, const core::Pose3& T_odom_base);

  /// Frame `seq` is in the map (committed): corrections may move it. Frames never marked (refused
  /// after the filter saw them) are left out of corrections.
  void MarkCommitted(uint64_t seq);
  /// The committed frames' poses at the filter's current best trajectory, as a correction of
  /// session `session`; only frames whose pose moved since the last call (or since they were fused)
  /// by more than the filter's correction tolerance.
  [[nodiscard]] std::vector<storage::NodePose> CorrectedPoses(const std::string& session);

  /// The best particle's grid as percentages (-1 unknown), or an empty grid before the first scan.
  [[nodiscard]] core::Grid2d Grid() const;
  [[nodiscard]] size_t scans() const;
  [[nodiscard]] size_t updates() const;
  [[nodiscard]] double MemoryPerParticleBytes() const;

 private:
  struct FrameRecord {
    uint64_t seq = 0;
    int64_t stamp_ns = 0;
    int64_t scan_index = -1;  ///< the scan the frame hangs from (its own for a scan); -1: before the first
    rbpf::Pose2 increment;    ///< planar odometry from that scan (or from the first odometry) to the frame
    bool is_scan = false;
    bool committed = false;
    rbpf::Pose2 pose;  ///< the planar pose it was fused at, or last corrected to
  };
  [[nodiscard]] core::Pose3 ToPose3(const rbpf::Pose2& p) const;

  RbpfSourceConfig config_;
  rbpf::Pose2 initial_;                 ///< config_.T_map_base_initial in the plane
  std::unique_ptr<rbpf::Rbpf> filter_;  ///< made at the first scan the filter takes
  std::optional<rbpf::Pose2> anchor_;   ///< the first odometry seen
  rbpf::Pose2 last_odom_;               ///< at the last scan
  std::vector<FrameRecord> frames_;
  double memory_bytes_ = 0.0;  ///< the filter's, after the last update
  bool over_budget_ = false;   ///< the next update could pass config_.max_bytes: scans are refused
};

/// Parses pose_source {"kind":"rbpf", ...} (docs/protocol.md): every RbpfOptions field by its name,
/// "motion" and "matcher" objects, "no_return" "skip" | "clear_to_usable_range". Unknown keys and bad
/// values throw core::Error "invalid_hello" naming the field.
rbpf::RbpfOptions ParseRbpfOptions(const nlohmann::json& object);

}  // namespace mapfuse::api
