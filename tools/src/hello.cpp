#include "mapfuse/tools/hello.h"

#include <stdexcept>

#include <nlohmann/json.hpp>

namespace mapfuse::tools {
namespace {

using nlohmann::json;

json PoseJson(const Pose7& pose) {
  return json::array({pose[0], pose[1], pose[2], pose[3], pose[4], pose[5], pose[6]});
}

const char* SensorTypeName(SensorType type) {
  switch (type) {
    case SensorType::kDepth:
      return "depth";
    case SensorType::kLaser:
      return "laser";
    case SensorType::kCloud:
      return "cloud";
    case SensorType::kColor:
      return "color";
  }
  return "?";
}

}  // namespace

const char* PoseSourceName(PoseSource source) {
  switch (source) {
    case PoseSource::kClient:
      return "client";
    case PoseSource::kOdometry:
      return "odometry";
    case PoseSource::kRbpf:
      return "rbpf";
    case PoseSource::kRgbdSlam:
      return "rgbd_slam";
  }
  return "client";
}

std::optional<PoseSource> ParsePoseSource(std::string_view name) {
  if (name == "client") return PoseSource::kClient;
  if (name == "odometry") return PoseSource::kOdometry;
  if (name == "rbpf") return PoseSource::kRbpf;
  if (name == "rgbd_slam") return PoseSource::kRgbdSlam;
  return std::nullopt;
}

std::string BuildHello(const SessionConfig& config) {
  json hello = {{"op", "hello"},
                {"protocol", 1},
                {"robot", config.robot},
                {"pose_source", PoseSourceName(config.pose_source)}};
  if (config.pose_source == PoseSource::kOdometry) hello["T_map_odom"] = PoseJson(config.T_map_odom);
  if (config.pose_source == PoseSource::kRbpf) {
    hello["pose_source"] = {{"kind", "rbpf"}, {"particles", config.rbpf_particles}, {"seed", config.rbpf_seed}};
  }
  if (config.pose_source == PoseSource::kRgbdSlam) hello["pose_source"] = {{"kind", "rgbd_slam"}};
  if (config.pose_source == PoseSource::kRbpf || config.pose_source == PoseSource::kRgbdSlam) {
    if (!config.rbpf_options_json.empty()) {
      const json extra = json::parse(config.rbpf_options_json, nullptr, false);
      if (!extra.is_object()) {
        throw std::invalid_argument(std::string(PoseSourceName(config.pose_source)) + " options must be a JSON object");
      }
      hello["pose_source"].update(extra);  // the server validates names and values (invalid_hello)
    }
    hello["initial_pose"] = PoseJson(config.initial_pose);
  }
  json sensors = json::array();
  for (const SensorConfig& s : config.sensors) {
    json sensor = {{"id", s.id}, {"type", SensorTypeName(s.type)}};
    if (!s.name.empty()) sensor["name"] = s.name;
    if (s.type != SensorType::kColor) sensor["T_base_sensor"] = PoseJson(s.T_base_sensor);
    if (s.intrinsics) {
      sensor["intrinsics"] = {{"fx", s.intrinsics->fx},       {"fy", s.intrinsics->fy},
                              {"cx", s.intrinsics->cx},       {"cy", s.intrinsics->cy},
                              {"width", s.intrinsics->width}, {"height", s.intrinsics->height}};
    }
    if (s.min_range_m) sensor["min_range_m"] = *s.min_range_m;
    if (s.max_range_m) sensor["max_range_m"] = *s.max_range_m;
    sensors.push_back(std::move(sensor));
  }
  hello["sensors"] = std::move(sensors);
  if (config.voxel_grid_leaf_m)
    hello["filters"] = {{"voxel_grid", {{"leaf_size_m", *config.voxel_grid_leaf_m}}}};
  if (config.commit_every_frames || config.commit_every_s) {
    json commit = json::object();
    if (config.commit_every_frames) commit["every_frames"] = *config.commit_every_frames;
    if (config.commit_every_s) commit["every_s"] = *config.commit_every_s;
    hello["commit"] = std::move(commit);
  }
  hello["queue"] = {{"max_frames", config.queue_max_frames}};
  return hello.dump();
}

}  // namespace mapfuse::tools
