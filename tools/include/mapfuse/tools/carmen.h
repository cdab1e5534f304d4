// CARMEN log reader (ODOM and FLASER lines; gzip read directly) and the frames a replay sends for it.
// Format: one message per line, `# comment`, `ODOM x y theta tv rv accel ipc_ts host logger_ts`,
// `FLASER n r1..rn x y theta odom_x odom_y odom_theta ipc_ts host logger_ts`; other tags are skipped.
// The field of view is not stored: 180 or 360 beams span 180° (π/n steps), 181 or 361 beams span 180°
// end to end (π/(n−1) steps), first beam at −90°, counter-clockwise.
#pragma once

#include <cstdint>
#include <filesystem>
#include <map>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "mapfuse/tools/hello.h"
#include "mapfuse/tools/protocol.h"
#include "mapfuse/tools/replay.h"

namespace mapfuse::tools {

/// `ODOM`: the robot's odometry pose (T_odom_base in the plane).
struct CarmenOdom {
  double x_m = 0;
  double y_m = 0;
  double theta_rad = 0;
  std::optional<int64_t> ipc_stamp_ns;  ///< nullopt if the field is not a number
  std::optional<int64_t> logger_stamp_ns;
  size_t line = 0;
};

/// `FLASER`: a front laser scan with the laser's pose and the odometry at scan time.
struct CarmenLaser {
  std::vector<float> ranges_m;
  double x_m = 0, y_m = 0, theta_rad = 0;                 ///< pose of the scan (T_map_base here)
  double odom_x_m = 0, odom_y_m = 0, odom_theta_rad = 0;  ///< odometry at scan time
  std::optional<int64_t> ipc_stamp_ns;
  std::optional<int64_t> logger_stamp_ns;
  size_t line = 0;
};

/// One ODOM or FLASER, in file order.
struct CarmenMessage {
  enum class Kind { kOdom, kLaser } kind = Kind::kOdom;
  CarmenOdom odom;    ///< when kind == kOdom
  CarmenLaser laser;  ///< when kind == kLaser

  /// The logger stamp if it is a number, else the IPC stamp, else nullopt.
  [[nodiscard]] std::optional<int64_t> stamp_ns() const;
};

/// A whole log.
struct CarmenLog {
  std::vector<CarmenMessage> messages;
  size_t odom_count = 0;
  size_t laser_count = 0;
  std::map<std::string, size_t, std::less<>> skipped_tags;  ///< PARAM, NEFF, ... and how often
  size_t comment_lines = 0;
};

/// Parses one line. nullopt for empty lines, comments and unknown tags (their tag is stored in
/// `skipped_tag` if given). Throws InputError prefixed with `where` ("intel.log:17") for a truncated or
/// malformed ODOM / FLASER line (wrong count, non-numeric values).
[[nodiscard]] std::optional<CarmenMessage> ParseCarmenLine(std::string_view line, std::string_view where,
                                                           std::string* skipped_tag = nullptr);

/// Reads a log, plain or gzip-compressed. Throws InputError (missing file, malformed line with its
/// number, a log with no FLASER line).
[[nodiscard]] CarmenLog ReadCarmenLog(const std::filesystem::path& path);

/// Angle of the first beam and step between beams for an n-beam CARMEN scan (n >= 2).
struct BeamGeometry {
  double angle_min_rad = 0;
  double angle_increment_rad = 0;
};
[[nodiscard]] BeamGeometry CarmenBeamGeometry(size_t beam_count);

/// Which timestamps a replay stamps its frames with.
enum class StampMode {
  kAuto,       ///< the log's when usable (see LogStampsUsable), else synthetic
  kLog,        ///< the log's (messages without a usable stamp are dropped)
  kSynthetic,  ///< 0.1 s per message sent, from 0
};

/// Whether the log's FLASER stamps can pace and associate: every one a finite number >= 0, and at least
/// 95 % of consecutive pairs strictly increasing (csail's 6-digit stamps, all-zero or wrapped stamps
/// fail; intel's 4 small steps back in 910 pass).
[[nodiscard]] bool LogStampsUsable(const CarmenLog& log);

/// Options of `mapfuse replay carmen`.
struct CarmenReplayOptions {
  PoseSource pose_source = PoseSource::kClient;
  double max_range_m = 30;      ///< ranges >= this are misses
  /// Misses clear a free ray of max_range_m (OctoMap's maxrange, GMapping's maxUrange) when true;
  /// when false they are no return at all (what the published CARMEN map pictures show: nothing
  /// seen through windows).
  bool misses_are_free = true;
  double min_range_m = 0.01;    ///< ranges below are no return
  double laser_height_m = 0.3;  ///< T_base_sensor z
  StampMode stamps = StampMode::kAuto;
  double synthetic_period_s = 0.1;
  size_t max_scans = 0;  ///< 0 = all
  /// PoseSource::kRbpf: the wheel odometry sent is made from the FLASER poses (the corrected logs'
  /// ODOM lines are the corrected poses) with this noise (rbpf::MakeNoisyOdometry, docs/rbpf.md).
  double noise_translation_fraction = 0.05;
  double noise_rotation_deg_per_m = 2.0;
  double noise_scale_bias = 0.02;
  uint64_t seed = 1;  ///< the odometry noise's and the filter's seed
  int particles = 30;
};

/// A FLASER line's pose (the log's T_map_base) at the stamp a replay sends the scan with.
struct CarmenScanPose {
  int64_t stamp_ns = 0;
  double x_m = 0, y_m = 0, theta_rad = 0;
};

/// The stamped FLASER poses, with the stamps BuildCarmenFrames uses (options.stamps,
/// synthetic_period_s, max_scans); scans stamped at or before the previous one are left out (a
/// pose source reading odometry refuses them). Thread safe.
[[nodiscard]] std::vector<CarmenScanPose> CarmenScanPoses(const CarmenLog& log, const CarmenReplayOptions& options);

/// The wheel odometry of a PoseSource::kRbpf replay: `poses` with the options' noise and seed.
[[nodiscard]] std::vector<CarmenScanPose> NoisyOdometry(const std::vector<CarmenScanPose>& poses,
                                                        const CarmenReplayOptions& options);

/// The frames of a CARMEN replay, in order, plus what was decided on the way.
struct CarmenFrames {
  std::vector<OutgoingFrame> frames;
  bool log_stamps = false;  ///< the log's stamps were used (else synthetic)
  size_t scans = 0;
  size_t odometry = 0;
  size_t dropped_odometry = 0;  ///< ODOM lines whose stamp was missing or went back (odometry mode)
  std::optional<CarmenScanPose> first_pose;  ///< kRbpf: the log's pose of the first scan sent
};

/// Builds the frames. kClient: one laser frame per FLASER with T_map_base from its x, y, theta.
/// kOdometry: planar odometry frames from the ODOM lines (stamps never going back), plus one from a
/// FLASER's own odom_x/y/theta when the scan is newer than every odometry sent so far (so every scan
/// has odometry at or after its stamp); laser frames without a pose. kRbpf: before each scan, an
/// odometry frame at its stamp from NoisyOdometry of the FLASER poses; laser frames without a pose.
/// Sensor id 0. Thread safe.
[[nodiscard]] CarmenFrames BuildCarmenFrames(const CarmenLog& log, const CarmenReplayOptions& options);

/// The hello of a CARMEN replay: one laser (id 0) at (0, 0, laser_height_m), max_range_m.
[[nodiscard]] SessionConfig CarmenSession(const CarmenReplayOptions& options);

}  // namespace mapfuse::tools
