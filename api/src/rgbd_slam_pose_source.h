// Private: a streaming session's RGB-D SLAM pose source (pose_source {"kind":"rgbd_slam"},
// docs/rgbd-slam.md): the session's colour images (decoded to grey) are paired by stamp with its
// depth images and tracked (mapfuse::vslam::RgbdSlam); each depth frame the tracker trusts is fused
// at its pose, the others are acknowledged as tracking_lost and not fused. When a loop closes, the
// committed frames' new poses go to the map as a pose correction (docs/refusion.md).
#pragma once

#include <nlohmann/json_fwd.hpp>

#include <cstdint>
#include <deque>
#include <memory>
#include <optional>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "mapfuse/core/pose.h"
#include "mapfuse/core/sensor.h"
#include "mapfuse/storage/store.h"
#include "mapfuse/vslam/options.h"

namespace mapfuse::vslam {
class RgbdSlam;
}

namespace mapfuse::api {

/// The options the hello gives (ParseRgbdSlamOptions).
struct RgbdSlamSourceConfig {
  vslam::RgbdSlamOptions slam;
  core::Pose3 T_map_base_initial = core::Pose3::Identity();  ///< hello's initial_pose
  double max_color_diff_s = 0.02;       ///< a depth frame pairs with the colour image this near in stamp
  size_t color_buffer = 16;             ///< colour images kept while their depth frames arrive
  double correction_tolerance_m = 0.002;  ///< frames that moved less are left out of a correction
  double correction_tolerance_rad = 0.002;
};

/// What the tracker said about one depth frame.
struct RgbdTrackOutcome {
  bool tracked = false;  ///< false: tracking lost, the frame is not fused
  bool relocalised = false;
  bool keyframe = false;
  bool loop_closed = false;
  int inliers = 0;
};

/// Not thread safe: the session's worker thread alone calls it.
class RgbdSlamPoseSource {
 public:
  /// `T_base_camera`: the depth sensor in the base frame; `intrinsics` the depth image's (the colour
  /// image must be registered to it, with the same size). Throws core::Error "invalid_hello" for bad
  /// options.
  RgbdSlamPoseSource(const RgbdSlamSourceConfig& config, const core::Pose3& T_base_camera,
                     const core::CameraIntrinsics& intrinsics);
  ~RgbdSlamPoseSource();
  RgbdSlamPoseSource(const RgbdSlamPoseSource&) = delete;
  RgbdSlamPoseSource& operator=(const RgbdSlamPoseSource&) = delete;

  /// Decodes a colour frame's payload (PNG or JPEG) to grey and keeps it for the depth frame of its
  /// stamp. Throws core::Error "rgbd_size_mismatch" when its size is not the depth camera's (checked
  /// from the file's header, before decoding), "invalid_frame" when it does not decode.
  void AddColor(int64_t stamp_ns, std::string_view payload);

  enum class ColorLookup { kFound, kNotYet, kMissing };
  /// Whether the colour image for a depth frame at `stamp_ns` is here (the nearest in stamp, within
  /// max_color_diff_s, once a colour image at or after the stamp arrived: colour comes in stamp order),
  /// may still come (none at or after the stamp yet), or will not.
  [[nodiscard]] ColorLookup FindColor(int64_t stamp_ns) const;

  /// Tracks depth frame `seq` (depth in metres = pixel / depth_scale) with its colour image (FindColor
  /// must have found it). The pose of the base to fuse the frame at, or nullopt when tracking is lost.
  std::optional<core::Pose3> OnDepth(uint64_t seq, int64_t stamp_ns, const std::vector<uint16_t>& pixels,
                                     float depth_scale, RgbdTrackOutcome& outcome);

  /// Frame `seq` is in the map (committed): corrections may move it.
  void MarkCommitted(uint64_t seq);
  /// The committed frames whose pose moved (by more than the tolerances) since they were fused or last
  /// corrected, at the tracker's current keyframe poses, as a correction of session `session`.
  [[nodiscard]] std::vector<storage::NodePose> CorrectedPoses(const std::string& session);

  [[nodiscard]] size_t keyframes() const;
  [[nodiscard]] size_t loops_closed() const;

 private:
  struct Color {
    int64_t stamp_ns = 0;
    std::vector<uint8_t> gray;
  };
  struct FrameRecord {
    uint64_t seq = 0;
    int64_t stamp_ns = 0;
    bool committed = false;
    core::Pose3 T_map_base = core::Pose3::Identity();  ///< fused at, or last corrected to
  };

  RgbdSlamSourceConfig config_;
  core::Pose3 T_base_camera_;
  core::CameraIntrinsics intrinsics_;
  std::unique_ptr<vslam::RgbdSlam> slam_;
  std::deque<Color> colors_;
  int64_t newest_color_ns_ = INT64_MIN;
  std::vector<FrameRecord> frames_;
};

/// The width and height a PNG (IHDR) or JPEG (first start-of-frame) file's header gives, read without
/// decoding (a colour frame's size is checked before any pixel is allocated); nullopt for neither.
[[nodiscard]] std::optional<std::pair<uint32_t, uint32_t>> ColorImageSize(std::string_view file);

/// Parses pose_source {"kind":"rgbd_slam", ...} (docs/rgbd-slam.md#parameters): every
/// RgbdSlamOptions field by its name ("orb" an object), and the session's max_color_diff_s. Unknown
/// keys and bad values throw core::Error "invalid_hello" naming the field.
RgbdSlamSourceConfig ParseRgbdSlamOptions(const nlohmann::json& object);

}  // namespace mapfuse::api
