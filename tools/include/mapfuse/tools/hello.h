// The session's `hello` message (docs/protocol.md, "Session start"), built from typed options.
#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "mapfuse/tools/protocol.h"

namespace mapfuse::tools {

/// Where the poses of a session's frames come from.
enum class PoseSource {
  kClient,    ///< each sensor frame carries T_map_base in its pose block
  kOdometry,  ///< the server interpolates the session's odometry messages (T_odom_base)
  kRbpf,      ///< the server's particle filter (laser + odometry), docs/rbpf.md
  kRgbdSlam,  ///< the server's RGB-D SLAM (depth + colour frames), docs/rgbd-slam.md
};

/// `hello.sensors[].type`.
enum class SensorType { kDepth, kLaser, kCloud, kColor };

/// One entry of `hello.sensors`.
struct SensorConfig {
  uint16_t id = 0;
  SensorType type = SensorType::kLaser;
  std::string name;  ///< optional; omitted when empty
  Pose7 T_base_sensor = kIdentityPose7;
  std::optional<Intrinsics> intrinsics;  ///< required by the server for depth sensors
  std::optional<double> min_range_m;
  std::optional<double> max_range_m;
};

/// Everything `hello` says. Unset optionals are left out, so the server's defaults apply.
struct SessionConfig {
  std::string robot = "mapfuse-cli";
  PoseSource pose_source = PoseSource::kClient;
  Pose7 T_map_odom = kIdentityPose7;  ///< sent with PoseSource::kOdometry only
  int rbpf_particles = 30;             ///< PoseSource::kRbpf: pose_source.particles
  uint64_t rbpf_seed = 1;              ///< PoseSource::kRbpf: pose_source.seed
  Pose7 initial_pose = kIdentityPose7;  ///< PoseSource::kRbpf, kRgbdSlam: where the robot starts in the map
  /// PoseSource::kRbpf, kRgbdSlam: more pose_source fields, a JSON object (RbpfOptions or
  /// RgbdSlamOptions by name, docs/rbpf.md, docs/rgbd-slam.md), added over the defaults; empty = none.
  std::string rbpf_options_json;
  std::vector<SensorConfig> sensors;
  std::optional<double> voxel_grid_leaf_m;
  std::optional<int> commit_every_frames;
  std::optional<double> commit_every_s;
  int queue_max_frames = 64;  ///< 1..4096
};

/// The `hello` JSON text. Thread safe.
[[nodiscard]] std::string BuildHello(const SessionConfig& config);

/// "client" / "odometry" / "rbpf" / "rgbd_slam"; and back (nullopt for an unknown name).
[[nodiscard]] const char* PoseSourceName(PoseSource source);
[[nodiscard]] std::optional<PoseSource> ParsePoseSource(std::string_view name);

}  // namespace mapfuse::tools
