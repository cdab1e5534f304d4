// Scans as the filter sees them: a stamped core::LaserScan in, beam end points in the laser frame
// out, with every range the filter will not use for a hit already sorted out (docs/rbpf.md#beams).
#pragma once

#include <cstdint>
#include <vector>

#include "mapfuse/core/sensor.h"
#include "mapfuse/rbpf/options.h"
#include "mapfuse/rbpf/pose2.h"

namespace mapfuse::rbpf {

/// One laser scan with the id and stamp the trajectory keeps for it.
struct LaserScan2 {
  int64_t id = 0;        ///< the caller's id (a frame's sequence number); kept, never interpreted
  int64_t stamp_ns = 0;  ///< must not decrease from scan to scan
  core::LaserScan scan;  ///< beam i at angle_min + i * angle_increment, counter-clockwise from +x
};

/// The odometry pose of the robot's base at the scan's stamp (T_odom_base; the session interpolates
/// it from its OdometryBuffer).
struct Odometry2 {
  int64_t stamp_ns = 0;
  Pose2 T_odom_base;
};

/// One usable beam in the laser frame.
struct Beam {
  float x_m = 0.0f;  ///< end point (the hit, or the end of a clearing beam)
  float y_m = 0.0f;
  float dir_x = 0.0f;  ///< unit direction from the laser
  float dir_y = 0.0f;
  bool hit = true;  ///< false: clear cells up to the end point, mark nothing there, not matched
};

/// The beams of one scan that the map and the matcher use.
struct PreparedScan {
  std::vector<Beam> beams;
  size_t hits = 0;  ///< beams with hit == true
};

/// Sorts the beams out (docs/rbpf.md#beams): NaN, +-inf, negative and < range_min ranges are dropped;
/// ranges >= min(range_max, options.max_range_m) are no return (dropped, or clearing beams of
/// max_usable_range_m with NoReturnPolicy::kClearToUsableRange); ranges > max_usable_range_m become
/// clearing beams of that length. Assumes the geometry was checked (CheckScanGeometry). Thread safe.
[[nodiscard]] PreparedScan PrepareScan(const core::LaserScan& scan, const RbpfOptions& options);

/// Throws core::Error(kInvalidArgument, "rbpf_invalid_scan") for non-finite angles, angle_increment
/// == 0, no ranges or more than core::kMaxLaserRanges, or not range_max > range_min >= 0.
void CheckScanGeometry(const core::LaserScan& scan);

}  // namespace mapfuse::rbpf
