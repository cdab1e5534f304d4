// Sensor data to point clouds in the sensor's frame: depth images back-projected with pinhole
// intrinsics, planar laser scans, and rigid transforms of clouds between frames.
//
// Range limits follow OctoMap's maxrange: a return beyond the sensor's max range is not an obstacle
// but still proves the space in front of it free. So these functions keep such returns (or make one
// for a laser's max-range beam), and the caller passes the range to
// OccupancyMap::InsertPointCloud(points_map, origin_map, max_range_m), which clears each ray up to
// max_range_m (Euclidean distance from the origin) and marks no end point.
#pragma once

#include <cstdint>
#include <vector>

#include "mapfuse/core/geometry.h"
#include "mapfuse/core/pose.h"

namespace mapfuse::core {

/// Pinhole intrinsics of a depth camera, in pixels. Defaults: the TUM RGB-D "ROS default" camera.
struct CameraIntrinsics {
  double fx = 525.0;  ///< focal lengths, > 0
  double fy = 525.0;
  double cx = 319.5;  ///< principal point
  double cy = 239.5;
  uint32_t width = 640;  ///< image size, in [1, 4096]
  uint32_t height = 480;
};

/// Throws Error(kInvalidArgument, "invalid_intrinsics") naming the bad field: non-finite values,
/// fx or fy <= 0, width or height outside [1, 4096].
void Validate(const CameraIntrinsics& intrinsics);

/// How a depth image becomes points.
struct DepthOptions {
  double min_range_m = 0.0;  ///< pixels with depth z < min_range_m are dropped; >= 0
  /// 0 = none. Pixels beyond it are KEPT: pass it to InsertPointCloud, which cuts their rays there.
  double max_range_m = 0.0;
  int stride = 1;  ///< use every stride-th pixel of every stride-th row; in [1, 4096]
};

/// Throws Error(kInvalidArgument, "invalid_sensor") naming the bad field: non-finite or negative
/// ranges, max_range_m in (0, min_range_m], stride outside [1, 4096].
void Validate(const DepthOptions& options);

/// Back-projects a row-major depth image (`depth[v * width + u]`, raw units; 0 = no return) into the
/// camera optical frame (z forward, x right, y down): z = d / depth_scale, x = (u - cx) z / fx,
/// y = (v - cy) z / fy. Drops 0 and z < min_range_m; keeps pixels beyond max_range_m (see the file
/// comment). Points come out in row-major pixel order.
/// Throws Error(kInvalidArgument): "wrong_image_size" if width/height differ from the intrinsics',
/// "invalid_intrinsics", "invalid_sensor" (options), "invalid_frame" (depth_scale not finite > 0).
/// Thread safe.
[[nodiscard]] Points3f BackProject(const uint16_t* depth, uint32_t width, uint32_t height,
                                   const CameraIntrinsics& intrinsics, float depth_scale,
                                   const DepthOptions& options);

/// One planar laser scan, as on the wire (ROS sensor_msgs/LaserScan without the timing fields).
struct LaserScan {
  float angle_min = 0.0f;        ///< angle of ranges[0], radians; angle 0 is along +x
  float angle_increment = 0.0f;  ///< radians between beams, != 0; > 0 is counter-clockwise
  float range_min = 0.0f;        ///< returns below it are no return; >= 0
  float range_max = 0.0f;  ///< returns at or beyond it are free rays of that length; > range_min, may be +inf
  std::vector<float> ranges;  ///< metres; NaN and +-inf are no return; at most kMaxLaserRanges
};

/// Most ranges in one scan (docs/protocol.md limits).
inline constexpr size_t kMaxLaserRanges = 100000;

/// A scan's points and the range to cut its rays at.
struct ScanPoints {
  Points3f points_sensor;     ///< in the sensor's x-y plane (z = 0)
  double max_range_m = -1.0;  ///< pass to InsertPointCloud; -1 = no limit
};

/// Turns a scan into points in the sensor frame (beam i at angle angle_min + i * angle_increment,
/// counter-clockwise from +x). NaN, +-inf and ranges < range_min are dropped. The effective max range
/// is R = min(range_max, sensor_max_range_m if > 0); a range >= R becomes a point at R + 1 m along its
/// beam so that InsertPointCloud(..., max_range_m = R) clears the beam up to R without an end point.
/// `max_range_m` is R, or -1 when neither limit is set (range_max = +inf, sensor_max_range_m = 0).
/// Throws Error(kInvalidArgument): "invalid_frame" for non-finite angles, angle_increment == 0, more
/// than kMaxLaserRanges ranges, or not range_max > range_min >= 0; "invalid_sensor" when
/// sensor_max_range_m is not finite >= 0. Thread safe.
[[nodiscard]] ScanPoints LaserToPoints(const LaserScan& scan, double sensor_max_range_m);

/// The points of frame a expressed in frame b: T_b_a * p for each p (double math, float output).
/// Thread safe.
[[nodiscard]] Points3f Transform(const Points3f& points_a, const Pose3& T_b_a);

}  // namespace mapfuse::core
