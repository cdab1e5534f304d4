#include "mapfuse/tools/carmen.h"

#include <cmath>
#include <numbers>

#include "line_reader.h"
#include "mapfuse/rbpf/evaluation.h"
#include "mapfuse/tools/text.h"

namespace mapfuse::tools {
namespace {

constexpr size_t kOdomFields = 10;          // ODOM + 6 values + ipc_ts host logger_ts
constexpr size_t kLaserFieldsBesides = 11;  // FLASER n + 6 pose values + ipc_ts host logger_ts
constexpr size_t kMaxBeams = 100'000;       // the protocol's limit for one scan

[[noreturn]] void Fail(std::string_view where, const std::string& message) {
  throw InputError(std::string(where) + ": " + message);
}

double Number(std::string_view field, std::string_view where, const char* what) {
  const std::optional<double> v = ParseDouble(field);
  if (!v) Fail(where, std::string(what) + " '" + std::string(field) + "' is not a finite number");
  return *v;
}

}  // namespace

std::optional<int64_t> CarmenMessage::stamp_ns() const {
  const auto& logger = kind == Kind::kOdom ? odom.logger_stamp_ns : laser.logger_stamp_ns;
  const auto& ipc = kind == Kind::kOdom ? odom.ipc_stamp_ns : laser.ipc_stamp_ns;
  return logger ? logger : ipc;
}

std::optional<CarmenMessage> ParseCarmenLine(std::string_view line, std::string_view where,
                                             std::string* skipped_tag) {
  const std::vector<std::string_view> f = SplitFields(line);
  if (f.empty() || f[0].front() == '#') return std::nullopt;
  CarmenMessage m;
  if (f[0] == "ODOM") {
    if (f.size() != kOdomFields) {
      Fail(where, "ODOM needs " + std::to_string(kOdomFields) + " fields, got " + std::to_string(f.size()));
    }
    m.kind = CarmenMessage::Kind::kOdom;
    m.odom.x_m = Number(f[1], where, "ODOM x");
    m.odom.y_m = Number(f[2], where, "ODOM y");
    m.odom.theta_rad = Number(f[3], where, "ODOM theta");
    m.odom.ipc_stamp_ns = ParseSecondsToNs(f[7]);
    m.odom.logger_stamp_ns = ParseSecondsToNs(f[9]);
    return m;
  }
  if (f[0] == "FLASER") {
    if (f.size() < 2) Fail(where, "FLASER without a range count");
    const std::optional<int64_t> n = ParseInt(f[1]);
    if (!n || *n < 2 || *n > static_cast<int64_t>(kMaxBeams)) {
      Fail(where, "FLASER range count '" + std::string(f[1]) + "' is not an integer in [2, " +
                      std::to_string(kMaxBeams) + "]");
    }
    const auto count = static_cast<size_t>(*n);
    if (f.size() != count + kLaserFieldsBesides) {
      Fail(where, "FLASER says " + std::to_string(count) + " ranges, so " +
                      std::to_string(count + kLaserFieldsBesides) + " fields, but the line has " +
                      std::to_string(f.size()));
    }
    m.kind = CarmenMessage::Kind::kLaser;
    CarmenLaser& l = m.laser;
    l.ranges_m.resize(count);
    for (size_t i = 0; i < count; ++i) {
      const double r = Number(f[2 + i], where, "FLASER range");
      if (r < 0) Fail(where, "FLASER range " + std::to_string(i) + " is negative");
      l.ranges_m[i] = static_cast<float>(r);
    }
    const size_t p = 2 + count;
    l.x_m = Number(f[p], where, "FLASER x");
    l.y_m = Number(f[p + 1], where, "FLASER y");
    l.theta_rad = Number(f[p + 2], where, "FLASER theta");
    l.odom_x_m = Number(f[p + 3], where, "FLASER odom_x");
    l.odom_y_m = Number(f[p + 4], where, "FLASER odom_y");
    l.odom_theta_rad = Number(f[p + 5], where, "FLASER odom_theta");
    l.ipc_stamp_ns = ParseSecondsToNs(f[p + 6]);
    l.logger_stamp_ns = ParseSecondsToNs(f[p + 8]);
    return m;
  }
  if (skipped_tag != nullptr) *skipped_tag = std::string(f[0]);
  return std::nullopt;
}

CarmenLog ReadCarmenLog(const std::filesystem::path& path) {
  LineReader reader(path);
  CarmenLog log;
  std::string line;
  std::string tag;
  while (reader.Next(line)) {
    tag.clear();
    std::optional<CarmenMessage> m = ParseCarmenLine(line, reader.Where(), &tag);
    if (!m) {
      if (!tag.empty()) {
        ++log.skipped_tags[tag];
      } else if (line.find_first_not_of(" \t\r") != std::string::npos) {
        ++log.comment_lines;
      }
      continue;
    }
    if (m->kind == CarmenMessage::Kind::kOdom) {
      m->odom.line = reader.line_number();
      ++log.odom_count;
    } else {
      m->laser.line = reader.line_number();
      ++log.laser_count;
    }
    log.messages.push_back(std::move(*m));
  }
  if (log.laser_count == 0) throw InputError(path.string() + ": no FLASER line: not a CARMEN laser log");
  return log;
}

BeamGeometry CarmenBeamGeometry(size_t beam_count) {
  const size_t steps = beam_count % 2 == 0 ? beam_count : beam_count - 1;
  return {-std::numbers::pi / 2, std::numbers::pi / static_cast<double>(steps)};
}

bool LogStampsUsable(const CarmenLog& log) {
  size_t pairs = 0;
  size_t increasing = 0;
  std::optional<int64_t> previous;
  for (const CarmenMessage& m : log.messages) {
    if (m.kind != CarmenMessage::Kind::kLaser) continue;
    const std::optional<int64_t> stamp = m.stamp_ns();
    if (!stamp || *stamp < 0) return false;
    if (previous) {
      ++pairs;
      if (*stamp > *previous) ++increasing;
    }
    previous = stamp;
  }
  return pairs == 0 ? previous.has_value() : increasing * 100 >= pairs * 95;
}

namespace {
CarmenFrames BuildCarmenFrames(const CarmenLog& log, const CarmenReplayOptions& options, bool with_poses);
}  // namespace

std::vector<CarmenScanPose> CarmenScanPoses(const CarmenLog& log, const CarmenReplayOptions& options) {
  // The same stamps as BuildCarmenFrames' client mode: ODOM lines are not sent, so they do not
  // advance the synthetic clock.
  CarmenReplayOptions client = options;
  client.pose_source = PoseSource::kClient;
  const bool log_stamps =
      client.stamps == StampMode::kLog || (client.stamps == StampMode::kAuto && LogStampsUsable(log));
  const auto period_ns = static_cast<int64_t>(std::llround(client.synthetic_period_s * 1e9));
  std::vector<CarmenScanPose> out;
  int64_t synthetic_ns = 0;
  for (const CarmenMessage& m : log.messages) {
    if (m.kind != CarmenMessage::Kind::kLaser) continue;
    if (options.max_scans != 0 && out.size() >= options.max_scans) break;
    const std::optional<int64_t> stamp = log_stamps ? m.stamp_ns() : std::optional<int64_t>(synthetic_ns);
    synthetic_ns += period_ns;
    // A pose source that reads odometry needs stamps that only grow: a scan stamped at or before
    // the previous one is left out (intel has one).
    if (!stamp || (!out.empty() && *stamp <= out.back().stamp_ns)) continue;
    out.push_back({*stamp, m.laser.x_m, m.laser.y_m, m.laser.theta_rad});
  }
  return out;
}

std::vector<CarmenScanPose> NoisyOdometry(const std::vector<CarmenScanPose>& poses, const CarmenReplayOptions& options) {
  std::vector<rbpf::TrajectoryPose> reference;
  reference.reserve(poses.size());
  for (size_t i = 0; i < poses.size(); ++i) {
    reference.push_back({static_cast<int64_t>(i), poses[i].stamp_ns, {poses[i].x_m, poses[i].y_m, poses[i].theta_rad}});
  }
  rbpf::OdometryNoise noise;
  noise.translation_sigma_fraction = options.noise_translation_fraction;
  noise.rotation_sigma_rad_per_m = options.noise_rotation_deg_per_m * std::numbers::pi / 180.0;
  noise.scale_bias = options.noise_scale_bias;
  noise.seed = options.seed;
  std::vector<CarmenScanPose> out;
  out.reserve(poses.size());
  for (const rbpf::TrajectoryPose& p : rbpf::MakeNoisyOdometry(reference, noise)) {
    out.push_back({p.stamp_ns, p.T_map_base.x_m, p.T_map_base.y_m, p.T_map_base.theta_rad});
  }
  return out;
}

namespace {
// with_poses: laser frames carry the log's pose (client mode).
CarmenFrames BuildCarmenFrames(const CarmenLog& log, const CarmenReplayOptions& options, bool with_poses) {
  CarmenFrames out;
  if (options.pose_source == PoseSource::kRbpf) {
    // Scans with the noisy wheel odometry at their stamps: the filter must find the poses.
    const std::vector<CarmenScanPose> poses = CarmenScanPoses(log, options);
    const std::vector<CarmenScanPose> odometry = NoisyOdometry(poses, options);
    if (!poses.empty()) out.first_pose = poses.front();
    CarmenReplayOptions scan_options = options;
    scan_options.pose_source = PoseSource::kClient;
    scan_options.max_scans = 0;  // the poses are already cut to max_scans (after leaving scans out)
    CarmenFrames scans = BuildCarmenFrames(log, scan_options, /*with_poses=*/false);
    out.log_stamps = scans.log_stamps;
    size_t k = 0;
    for (OutgoingFrame& f : scans.frames) {
      if (k >= odometry.size()) break;
      if (f.stamp_ns != odometry[k].stamp_ns) continue;  // a scan CarmenScanPoses left out
      FrameMeta meta;
      meta.stamp_ns = odometry[k].stamp_ns;
      out.frames.push_back({FrameType::kOdometry, meta.stamp_ns,
                            EncodeOdometry(meta, PlanarPose{odometry[k].x_m, odometry[k].y_m, odometry[k].theta_rad})});
      ++out.odometry;
      out.frames.push_back(std::move(f));
      ++out.scans;
      ++k;
    }
    return out;
  }
  out.log_stamps =
      options.stamps == StampMode::kLog || (options.stamps == StampMode::kAuto && LogStampsUsable(log));
  const auto period_ns = static_cast<int64_t>(std::llround(options.synthetic_period_s * 1e9));
  const bool odometry = options.pose_source == PoseSource::kOdometry;
  int64_t synthetic_ns = 0;
  std::optional<int64_t> last_odometry_ns;

  auto add_odometry = [&](double x, double y, double theta, int64_t stamp_ns) {
    FrameMeta meta;
    meta.stamp_ns = stamp_ns;
    out.frames.push_back({FrameType::kOdometry, stamp_ns, EncodeOdometry(meta, PlanarPose{x, y, theta})});
    last_odometry_ns = stamp_ns;
    ++out.odometry;
  };

  for (const CarmenMessage& m : log.messages) {
    if (options.max_scans != 0 && out.scans >= options.max_scans) break;
    std::optional<int64_t> stamp = out.log_stamps ? m.stamp_ns() : std::optional<int64_t>(synthetic_ns);
    if (m.kind == CarmenMessage::Kind::kOdom) {
      if (!odometry) continue;
      if (!stamp || (last_odometry_ns && *stamp < *last_odometry_ns)) {
        ++out.dropped_odometry;
        continue;
      }
      add_odometry(m.odom.x_m, m.odom.y_m, m.odom.theta_rad, *stamp);
      synthetic_ns += period_ns;
      continue;
    }
    if (!stamp) continue;  // only with log stamps: a scan whose stamp is not a number
    const CarmenLaser& l = m.laser;
    if (odometry && (!last_odometry_ns || *stamp > *last_odometry_ns)) {
      add_odometry(l.odom_x_m, l.odom_y_m, l.odom_theta_rad, *stamp);
    }
    const BeamGeometry beams = CarmenBeamGeometry(l.ranges_m.size());
    LaserScan scan;
    scan.angle_min_rad = static_cast<float>(beams.angle_min_rad);
    scan.angle_increment_rad = static_cast<float>(beams.angle_increment_rad);
    scan.range_min_m = static_cast<float>(options.min_range_m);
    scan.range_max_m = static_cast<float>(options.max_range_m);
    scan.ranges_m = l.ranges_m;
    if (!options.misses_are_free) {
      for (float& r : scan.ranges_m) {
        if (r >= options.max_range_m) r = 0.0f;  // below range_min: no return
      }
    }
    FrameMeta meta;
    meta.sensor_id = 0;
    meta.stamp_ns = *stamp;
    if (with_poses) meta.T_map_base = PlanarPose7(l.x_m, l.y_m, l.theta_rad);
    out.frames.push_back({FrameType::kLaserScan, *stamp, EncodeLaserScan(meta, scan)});
    ++out.scans;
    synthetic_ns += period_ns;
  }
  return out;
}

}  // namespace

CarmenFrames BuildCarmenFrames(const CarmenLog& log, const CarmenReplayOptions& options) {
  return BuildCarmenFrames(log, options, options.pose_source == PoseSource::kClient);
}

SessionConfig CarmenSession(const CarmenReplayOptions& options) {
  SessionConfig config;
  config.robot = "carmen";
  config.pose_source = options.pose_source;
  config.rbpf_particles = options.particles;
  config.rbpf_seed = options.seed;
  SensorConfig laser;
  laser.id = 0;
  laser.type = SensorType::kLaser;
  laser.name = "front_laser";
  laser.T_base_sensor = {0, 0, options.laser_height_m, 0, 0, 0, 1};
  laser.max_range_m = options.max_range_m;
  config.sensors.push_back(laser);
  return config;
}

}  // namespace mapfuse::tools
