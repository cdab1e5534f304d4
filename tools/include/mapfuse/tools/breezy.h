// BreezySLAM / CoreSLAM "Paris Mines" logs (shared/data/breezyslam-mines/exp1.dat; Steux & El
// Hamzaoui, ICARCV 2010): one line per scan, field 0 the time in µs, fields 2 and 3 the left and right
// wheel encoder ticks (cumulative), fields 24.. the 682 ranges in mm (0 = no return) of a Hokuyo
// URG-04LX over 240° centred forward; the loader ignores the last field and fields 1, 4–23.
//
// Odometry follows BreezySLAM's WheeledVehicle: wheel angle in degrees = ticks · 180 / 2000, forward
// distance = r · (Δφ_left + Δφ_right) [rad], heading change = r / half_axle · (Δφ_right − Δφ_left),
// integrated with the mid-point heading.
#pragma once

#include <cstdint>
#include <filesystem>
#include <string_view>
#include <vector>

#include "mapfuse/tools/hello.h"
#include "mapfuse/tools/protocol.h"
#include "mapfuse/tools/replay.h"

namespace mapfuse::tools {

/// One line of the log.
struct BreezyRecord {
  int64_t stamp_us = 0;
  int64_t left_ticks = 0;
  int64_t right_ticks = 0;
  std::vector<int32_t> ranges_mm;  ///< 0 = no return
  size_t line = 0;
};

/// The rover and its laser (defaults: BreezySLAM's examples/mines.py).
struct BreezyModel {
  size_t ranges = 682;
  size_t first_range_field = 24;
  double wheel_radius_m = 0.077;
  double half_axle_m = 0.165;
  double ticks_to_degrees = 180.0 / 2000.0;
  double detection_angle_rad = 240.0 * 3.14159265358979323846 / 180.0;
  double laser_offset_x_m = 0.145;  ///< laser ahead of the base (T_base_sensor x)
  double laser_height_m = 0.0;      ///< T_base_sensor z
  double max_range_m = 4.0;         ///< distance_no_detection: 0 readings become free rays this long
  double min_range_m = 0.02;        ///< URG-04LX readings below 20 mm are error codes: no return
  size_t detection_margin = 70;  ///< beams this close to either end are no return (BreezySLAM's MinesLaser)
  bool zero_is_miss = true;      ///< 0 mm = nothing within max_range_m (a free ray); false: no return
  bool clockwise = false;        ///< range 0 is at +120° (the log does not say; see docs/rbpf.md)
};

/// Parses one line. Throws InputError prefixed with `where` (too few fields, non-integer values).
[[nodiscard]] BreezyRecord ParseBreezyLine(std::string_view line, std::string_view where,
                                           const BreezyModel& model = {});

/// Reads a whole log (blank lines skipped). Throws InputError (missing file, malformed line, empty log).
[[nodiscard]] std::vector<BreezyRecord> ReadBreezyLog(const std::filesystem::path& path,
                                                      const BreezyModel& model = {});

/// T_odom_base of every record: the first at the origin, then the wheel increments integrated.
[[nodiscard]] std::vector<PlanarPose> BreezyOdometry(const std::vector<BreezyRecord>& records,
                                                     const BreezyModel& model = {});

/// The scan of a record: angle_min −120°, 681 steps to +120°, ranges in metres, 0 mm → max_range_m
/// (a free ray; with zero_is_miss), readings below min_range_m and the detection_margin beams at both
/// ends → 0 (no return).
[[nodiscard]] LaserScan BreezyScan(const BreezyRecord& record, const BreezyModel& model = {});

/// Per record: a planar odometry frame, then the laser frame (sensor 0, no pose), both at the record's
/// time. `max_scans` 0 = all.
[[nodiscard]] std::vector<OutgoingFrame> BuildBreezyFrames(const std::vector<BreezyRecord>& records,
                                                           const BreezyModel& model = {},
                                                           size_t max_scans = 0);

/// The hello of a breezy replay: pose_source odometry, one laser at (laser_offset_x_m, 0, laser_height_m).
[[nodiscard]] SessionConfig BreezySession(const BreezyModel& model = {});

}  // namespace mapfuse::tools
