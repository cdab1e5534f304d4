#include "rgbd_slam_pose_source.h"

#include <nlohmann/json.hpp>

#include <cmath>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <string>
#include <utility>

#include "json_io.h"
#include "mapfuse/core/error.h"
#include "mapfuse/vslam/rgbd_slam.h"
#include "stream_codec.h"

namespace mapfuse::api {
namespace {

using nlohmann::json;

[[noreturn]] void Bad(const std::string& message) { core::ThrowInvalid("invalid_hello", message); }

void Set(const json& object, const char* key, const std::string& where, double& value) {
  const json* v = Member(object, key);
  if (v == nullptr) return;
  if (!v->is_number() || !std::isfinite(v->get<double>())) Bad(where + "." + key + " must be a finite number");
  value = v->get<double>();
}

template <typename Int>
void SetInt(const json& object, const char* key, const std::string& where, Int& value) {
  const json* v = Member(object, key);
  if (v == nullptr) return;
  if (!v->is_number_integer() || v->get<int64_t>() < 0 || v->get<int64_t>() > 1'000'000) {
    Bad(where + "." + key + " must be an integer in 0..1000000");
  }
  value = static_cast<Int>(v->get<int64_t>());
}

uint32_t BigEndian(const uint8_t* p, int bytes) {
  uint32_t v = 0;
  for (int i = 0; i < bytes; ++i) v = (v << 8) | p[i];
  return v;
}

}  // namespace

std::optional<std::pair<uint32_t, uint32_t>> ColorImageSize(std::string_view file) {
  const auto* d = reinterpret_cast<const uint8_t*>(file.data());
  const size_t n = file.size();
  if (n >= 24 && file.substr(0, 8) == std::string_view("\x89PNG\r\n\x1a\n", 8) && file.substr(12, 4) == "IHDR") {
    return std::make_pair(BigEndian(d + 16, 4), BigEndian(d + 20, 4));
  }
  if (n < 4 || d[0] != 0xFF || d[1] != 0xD8) return std::nullopt;
  // JPEG: walk the marker segments to the first start-of-frame (SOF0..SOF15 but DHT, JPG, DAC).
  size_t i = 2;
  while (i + 4 <= n) {
    if (d[i] != 0xFF) return std::nullopt;
    const uint8_t marker = d[i + 1];
    if (marker == 0xFF) {  // fill byte
      ++i;
      continue;
    }
    if (marker == 0xD8 || marker == 0x01 || (marker >= 0xD0 && marker <= 0xD7)) {  // no length
      i += 2;
      continue;
    }
    const size_t length = BigEndian(d + i + 2, 2);
    if (length < 2) return std::nullopt;
    if (marker >= 0xC0 && marker <= 0xCF && marker != 0xC4 && marker != 0xC8 && marker != 0xCC) {
      if (i + 9 > n) return std::nullopt;
      return std::make_pair(BigEndian(d + i + 7, 2), BigEndian(d + i + 5, 2));  // width, height
    }
    if (marker == 0xD9 || marker == 0xDA) return std::nullopt;  // end, or scan data before any frame header
    i += 2 + length;
  }
  return std::nullopt;
}

RgbdSlamSourceConfig ParseRgbdSlamOptions(const json& object) {
  const std::string where = "pose_source";
  RejectUnknownKeys(object,
                    {"kind", "orb", "min_depth_m", "max_depth_m", "max_depth_edge_fraction", "max_descriptor_distance",
                     "match_ratio", "search_radius_px", "ransac_reprojection_px", "ransac_iterations", "min_inliers",
                     "max_frame_motion_m", "local_map_keyframes", "keyframe_translation_m", "keyframe_rotation_rad",
                     "keyframe_min_tracked_fraction", "max_keyframes", "loop_closure", "loop_min_separation_keyframes",
                     "loop_min_inliers", "loop_candidates", "loop_min_score", "pose_graph_max_time_s", "seed",
                     "max_color_diff_s", "correction_tolerance_m", "correction_tolerance_rad", "depth_plane_fit",
                     "motion_only_ba", "depth_residuals", "pixel_sigma_px", "depth_sigma_base_m",
                     "depth_sigma_quadratic_per_m", "newer_point_margin_bits", "min_inlier_fraction"},
                    where);
  RgbdSlamSourceConfig c;
  vslam::RgbdSlamOptions& o = c.slam;
  if (const json* orb = Member(object, "orb")) {
    if (!orb->is_object()) Bad(where + ".orb must be an object");
    const std::string w = where + ".orb";
    RejectUnknownKeys(*orb, {"features", "scale_factor", "levels", "fast_threshold"}, w);
    SetInt(*orb, "features", w, o.orb.features);
    Set(*orb, "scale_factor", w, o.orb.scale_factor);
    SetInt(*orb, "levels", w, o.orb.levels);
    SetInt(*orb, "fast_threshold", w, o.orb.fast_threshold);
  }
  for (const auto& [key, flag] : {std::pair<const char*, bool*>{"depth_plane_fit", &o.depth_plane_fit},
                                  {"motion_only_ba", &o.motion_only_ba}, {"depth_residuals", &o.depth_residuals}}) {
    if (const json* v = Member(object, key)) {
      if (!v->is_boolean()) Bad(where + "." + key + " must be true or false");
      *flag = v->get<bool>();
    }
  }
  Set(object, "pixel_sigma_px", where, o.pixel_sigma_px);
  Set(object, "depth_sigma_base_m", where, o.depth_sigma_base_m);
  Set(object, "depth_sigma_quadratic_per_m", where, o.depth_sigma_quadratic_per_m);
  SetInt(object, "newer_point_margin_bits", where, o.newer_point_margin_bits);
  Set(object, "min_inlier_fraction", where, o.min_inlier_fraction);
  Set(object, "min_depth_m", where, o.min_depth_m);
  Set(object, "max_depth_m", where, o.max_depth_m);
  Set(object, "max_depth_edge_fraction", where, o.max_depth_edge_fraction);
  SetInt(object, "max_descriptor_distance", where, o.max_descriptor_distance);
  Set(object, "match_ratio", where, o.match_ratio);
  Set(object, "search_radius_px", where, o.search_radius_px);
  Set(object, "ransac_reprojection_px", where, o.ransac_reprojection_px);
  SetInt(object, "ransac_iterations", where, o.ransac_iterations);
  SetInt(object, "min_inliers", where, o.min_inliers);
  Set(object, "max_frame_motion_m", where, o.max_frame_motion_m);
  SetInt(object, "local_map_keyframes", where, o.local_map_keyframes);
  Set(object, "keyframe_translation_m", where, o.keyframe_translation_m);
  Set(object, "keyframe_rotation_rad", where, o.keyframe_rotation_rad);
  Set(object, "keyframe_min_tracked_fraction", where, o.keyframe_min_tracked_fraction);
  SetInt(object, "max_keyframes", where, o.max_keyframes);
  if (const json* lc = Member(object, "loop_closure")) {
    if (!lc->is_boolean()) Bad(where + ".loop_closure must be true or false");
    o.loop_closure = lc->get<bool>();
  }
  SetInt(object, "loop_min_separation_keyframes", where, o.loop_min_separation_keyframes);
  SetInt(object, "loop_min_inliers", where, o.loop_min_inliers);
  SetInt(object, "loop_candidates", where, o.loop_candidates);
  Set(object, "loop_min_score", where, o.loop_min_score);
  Set(object, "pose_graph_max_time_s", where, o.pose_graph_max_time_s);
  if (const json* seed = Member(object, "seed")) {
    if (!seed->is_number_unsigned()) Bad(where + ".seed must be an unsigned integer");
    o.seed = seed->get<uint64_t>();
  }
  Set(object, "max_color_diff_s", where, c.max_color_diff_s);
  Set(object, "correction_tolerance_m", where, c.correction_tolerance_m);
  Set(object, "correction_tolerance_rad", where, c.correction_tolerance_rad);
  if (!(c.max_color_diff_s >= 0 && c.max_color_diff_s <= 1)) Bad(where + ".max_color_diff_s must be in [0, 1]");
  if (!(c.correction_tolerance_m >= 0) || !(c.correction_tolerance_rad >= 0)) {
    Bad(where + ".correction_tolerance_m and _rad must be >= 0");
  }
  if (o.ransac_iterations < 10 || o.ransac_iterations > 10000) Bad(where + ".ransac_iterations must be 10..10000");
  if (o.max_descriptor_distance < 1 || o.max_descriptor_distance > 256) Bad(where + ".max_descriptor_distance must be 1..256");
  if (o.local_map_keyframes > 100) Bad(where + ".local_map_keyframes must be at most 100");
  if (o.loop_candidates < 1 || o.loop_candidates > 20) Bad(where + ".loop_candidates must be 1..20");
  if (!(o.pose_graph_max_time_s > 0 && o.pose_graph_max_time_s <= 30)) Bad(where + ".pose_graph_max_time_s must be in (0, 30]");
  return c;
}

RgbdSlamPoseSource::RgbdSlamPoseSource(const RgbdSlamSourceConfig& config, const core::Pose3& T_base_camera,
                                       const core::CameraIntrinsics& intrinsics)
    : config_(config), T_base_camera_(T_base_camera), intrinsics_(intrinsics) {
  const vslam::PinholeCamera camera{intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy,
                                    static_cast<int>(intrinsics.width), static_cast<int>(intrinsics.height)};
  try {
    slam_ = std::make_unique<vslam::RgbdSlam>(config.slam, camera, config.T_map_base_initial * T_base_camera);
  } catch (const core::Error& e) {
    Bad(std::string("pose_source: ") + e.what());
  }
}

RgbdSlamPoseSource::~RgbdSlamPoseSource() = default;

void RgbdSlamPoseSource::AddColor(int64_t stamp_ns, std::string_view payload) {
  ValidateColor(payload);  // encoding byte and signature
  const std::string_view file = payload.substr(4);
  const auto size = ColorImageSize(file);
  if (!size) core::ThrowInvalid("invalid_frame", "the colour image's header gives no size");
  if (size->first != intrinsics_.width || size->second != intrinsics_.height) {
    core::ThrowInvalid("rgbd_size_mismatch", "the colour image is " + std::to_string(size->first) + "x" +
                                                 std::to_string(size->second) + ", the depth camera " +
                                                 std::to_string(intrinsics_.width) + "x" +
                                                 std::to_string(intrinsics_.height));
  }
  cv::Mat gray;
  try {
    const cv::Mat bytes(1, static_cast<int>(file.size()), CV_8UC1, const_cast<char*>(file.data()));
    gray = cv::imdecode(bytes, cv::IMREAD_GRAYSCALE);
  } catch (const cv::Exception&) {
    gray.release();
  }
  if (gray.empty() || gray.cols != static_cast<int>(intrinsics_.width) || gray.rows != static_cast<int>(intrinsics_.height) ||
      gray.type() != CV_8UC1) {
    core::ThrowInvalid("invalid_frame", "the colour image does not decode");
  }
  Color c;
  c.stamp_ns = stamp_ns;
  c.gray.assign(gray.data, gray.data + gray.total());
  if (!gray.isContinuous()) {
    for (int r = 0; r < gray.rows; ++r) std::copy(gray.ptr(r), gray.ptr(r) + gray.cols, c.gray.begin() + r * gray.cols);
  }
  colors_.push_back(std::move(c));
  newest_color_ns_ = std::max(newest_color_ns_, stamp_ns);
  while (colors_.size() > config_.color_buffer) colors_.pop_front();
}

RgbdSlamPoseSource::ColorLookup RgbdSlamPoseSource::FindColor(int64_t stamp_ns) const {
  // Colour images come in stamp order: once one at or after the depth frame's stamp is here, no
  // nearer one can follow, and the nearest within max_color_diff_s is its pair.
  const auto max_diff_ns = static_cast<int64_t>(config_.max_color_diff_s * 1e9);
  if (newest_color_ns_ < stamp_ns) return ColorLookup::kNotYet;
  for (const Color& c : colors_) {
    if (std::llabs(c.stamp_ns - stamp_ns) <= max_diff_ns) return ColorLookup::kFound;
  }
  return ColorLookup::kMissing;
}

std::optional<core::Pose3> RgbdSlamPoseSource::OnDepth(uint64_t seq, int64_t stamp_ns, const std::vector<uint16_t>& pixels,
                                                       float depth_scale, RgbdTrackOutcome& outcome) {
  const Color* best = nullptr;
  for (const Color& c : colors_) {
    if (best == nullptr || std::llabs(c.stamp_ns - stamp_ns) < std::llabs(best->stamp_ns - stamp_ns)) best = &c;
  }
  if (best == nullptr || pixels.size() != best->gray.size()) {
    core::ThrowInvalid("missing_color", "no colour image of the depth frame's size at its stamp");
  }
  std::vector<float> depth_m(pixels.size());
  const float inverse = depth_scale > 0 ? 1.0f / depth_scale : 0.0f;
  for (size_t i = 0; i < pixels.size(); ++i) depth_m[i] = static_cast<float>(pixels[i]) * inverse;
  const vslam::TrackResult r = slam_->Track(seq, {stamp_ns, best->gray.data(), depth_m.data()});
  outcome = {};
  outcome.inliers = r.inliers;
  outcome.keyframe = r.keyframe;
  outcome.loop_closed = r.loop_closed;
  outcome.relocalised = r.state == vslam::TrackingState::kRelocalised;
  if (r.state == vslam::TrackingState::kLost) return std::nullopt;
  outcome.tracked = true;
  const core::Pose3 T_map_base = r.T_world_camera * T_base_camera_.inverse();
  frames_.push_back({seq, stamp_ns, false, T_map_base});
  return T_map_base;
}

void RgbdSlamPoseSource::MarkCommitted(uint64_t seq) {
  // Frames arrive in seq order; the ones marked are near the end.
  for (auto it = frames_.rbegin(); it != frames_.rend(); ++it) {
    if (it->seq == seq) {
      it->committed = true;
      return;
    }
    if (it->seq < seq) return;
  }
}

std::vector<storage::NodePose> RgbdSlamPoseSource::CorrectedPoses(const std::string& session) {
  std::vector<storage::NodePose> out;
  const std::vector<vslam::FramePose> poses = slam_->FramePoses();
  // Both lists are in frame order and hold the same tracked frames.
  size_t p = 0;
  for (FrameRecord& f : frames_) {
    while (p < poses.size() && poses[p].frame_id < f.seq) ++p;
    if (p == poses.size()) break;
    if (poses[p].frame_id != f.seq || !f.committed) continue;
    const core::Pose3 T_map_base = poses[p].T_world_camera * T_base_camera_.inverse();
    const core::Pose3 delta = f.T_map_base.inverse() * T_map_base;
    if (delta.translation().norm() <= config_.correction_tolerance_m &&
        Eigen::AngleAxisd(delta.linear()).angle() <= config_.correction_tolerance_rad) {
      continue;
    }
    f.T_map_base = T_map_base;
    out.push_back({session, f.seq, f.stamp_ns, T_map_base});
  }
  return out;
}

size_t RgbdSlamPoseSource::keyframes() const { return slam_->keyframes(); }
size_t RgbdSlamPoseSource::loops_closed() const { return slam_->loops_closed(); }

}  // namespace mapfuse::api
