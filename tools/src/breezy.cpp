#include "mapfuse/tools/breezy.h"

#include <cmath>
#include <numbers>

#include "line_reader.h"
#include "mapfuse/tools/text.h"

namespace mapfuse::tools {
namespace {

int64_t Integer(std::string_view field, std::string_view where, const char* what) {
  const std::optional<int64_t> v = ParseInt(field);
  if (!v)
    throw InputError(std::string(where) + ": " + what + " '" + std::string(field) + "' is not an integer");
  return *v;
}

}  // namespace

BreezyRecord ParseBreezyLine(std::string_view line, std::string_view where, const BreezyModel& model) {
  const std::vector<std::string_view> f = SplitFields(line);
  const size_t needed = model.first_range_field + model.ranges;
  if (f.size() < needed) {
    throw InputError(std::string(where) + ": expected at least " + std::to_string(needed) + " fields (" +
                     std::to_string(model.ranges) + " ranges from field " +
                     std::to_string(model.first_range_field) + "), got " + std::to_string(f.size()));
  }
  BreezyRecord r;
  r.stamp_us = Integer(f[0], where, "timestamp");
  r.left_ticks = Integer(f[2], where, "left wheel ticks");
  r.right_ticks = Integer(f[3], where, "right wheel ticks");
  r.ranges_mm.resize(model.ranges);
  for (size_t i = 0; i < model.ranges; ++i) {
    const int64_t mm = Integer(f[model.first_range_field + i], where, "range");
    if (mm < 0 || mm > 1'000'000)
      throw InputError(std::string(where) + ": range " + std::to_string(i) + " out of [0, 1000 m]");
    r.ranges_mm[i] = static_cast<int32_t>(mm);
  }
  return r;
}

std::vector<BreezyRecord> ReadBreezyLog(const std::filesystem::path& path, const BreezyModel& model) {
  LineReader reader(path);
  std::vector<BreezyRecord> records;
  std::string line;
  while (reader.Next(line)) {
    if (line.find_first_not_of(" \t\r") == std::string::npos) continue;
    records.push_back(ParseBreezyLine(line, reader.Where(), model));
    records.back().line = reader.line_number();
  }
  if (records.empty()) throw InputError(path.string() + ": no scan line");
  return records;
}

std::vector<PlanarPose> BreezyOdometry(const std::vector<BreezyRecord>& records, const BreezyModel& model) {
  std::vector<PlanarPose> poses;
  poses.reserve(records.size());
  PlanarPose pose;
  constexpr double kDegToRad = std::numbers::pi / 180.0;
  for (size_t i = 0; i < records.size(); ++i) {
    if (i > 0) {
      const double left_rad = static_cast<double>(records[i].left_ticks - records[i - 1].left_ticks) *
                              model.ticks_to_degrees * kDegToRad;
      const double right_rad = static_cast<double>(records[i].right_ticks - records[i - 1].right_ticks) *
                               model.ticks_to_degrees * kDegToRad;
      const double forward_m = model.wheel_radius_m * (left_rad + right_rad);
      const double dtheta_rad = model.wheel_radius_m / model.half_axle_m * (right_rad - left_rad);
      const double heading = pose.theta_rad + dtheta_rad / 2;
      pose.x_m += forward_m * std::cos(heading);
      pose.y_m += forward_m * std::sin(heading);
      pose.theta_rad = std::remainder(pose.theta_rad + dtheta_rad, 2 * std::numbers::pi);
    }
    poses.push_back(pose);
  }
  return poses;
}

LaserScan BreezyScan(const BreezyRecord& record, const BreezyModel& model) {
  LaserScan scan;
  scan.angle_min_rad = static_cast<float>(-model.detection_angle_rad / 2);
  scan.angle_increment_rad =
      static_cast<float>(model.detection_angle_rad / static_cast<double>(model.ranges - 1));
  scan.range_min_m = static_cast<float>(model.min_range_m);
  scan.range_max_m = static_cast<float>(model.max_range_m);
  scan.ranges_m.resize(record.ranges_mm.size());
  if (model.clockwise) {
    scan.angle_min_rad = -scan.angle_min_rad;
    scan.angle_increment_rad = -scan.angle_increment_rad;
  }
  for (size_t i = 0; i < record.ranges_mm.size(); ++i) {
    const double r_m = record.ranges_mm[i] * 1e-3;
    const bool in_margin =
        i < model.detection_margin || i + model.detection_margin >= record.ranges_mm.size();
    if (in_margin) {
      scan.ranges_m[i] = 0;  // the rover's own body: no return
    } else if (record.ranges_mm[i] == 0) {
      scan.ranges_m[i] =
          model.zero_is_miss ? scan.range_max_m : 0;  // no detection: free up to the range limit
    } else if (r_m < model.min_range_m) {
      scan.ranges_m[i] = 0;  // an error code: below range_min, so no return
    } else {
      scan.ranges_m[i] = static_cast<float>(r_m);
    }
  }
  return scan;
}

std::vector<OutgoingFrame> BuildBreezyFrames(const std::vector<BreezyRecord>& records,
                                             const BreezyModel& model, size_t max_scans) {
  const std::vector<PlanarPose> odometry = BreezyOdometry(records, model);
  std::vector<OutgoingFrame> frames;
  const size_t n = max_scans == 0 ? records.size() : std::min(max_scans, records.size());
  frames.reserve(2 * n);
  for (size_t i = 0; i < n; ++i) {
    FrameMeta meta;
    meta.stamp_ns = records[i].stamp_us * 1000;
    frames.push_back({FrameType::kOdometry, meta.stamp_ns, EncodeOdometry(meta, odometry[i])});
    meta.sensor_id = 0;
    frames.push_back(
        {FrameType::kLaserScan, meta.stamp_ns, EncodeLaserScan(meta, BreezyScan(records[i], model))});
  }
  return frames;
}

SessionConfig BreezySession(const BreezyModel& model) {
  SessionConfig config;
  config.robot = "mines-rover";
  config.pose_source = PoseSource::kOdometry;
  SensorConfig laser;
  laser.id = 0;
  laser.type = SensorType::kLaser;
  laser.name = "urg04lx";
  laser.T_base_sensor = {model.laser_offset_x_m, 0, model.laser_height_m, 0, 0, 0, 1};
  laser.max_range_m = model.max_range_m;
  config.sensors.push_back(laser);
  return config;
}

}  // namespace mapfuse::tools
