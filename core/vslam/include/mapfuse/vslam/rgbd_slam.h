// Server-side RGB-D SLAM (issue 13, docs/rgbd-slam.md). Tracking follows ORB-SLAM2's RGB-D front end
// (Mur-Artal and Tardos 2017) in a reduced form: ORB features with depth become 3D points; each
// frame is matched against the points of the recent keyframes projected at a constant-velocity
// prediction, its pose found by PnP RANSAC and refined by a motion-only bundle adjustment
// (reprojection and depth residuals, Huber, then chi-square outlier rounds: src/pose_refinement.*). A
// keyframe is taken after enough motion or when few of the reference keyframe's points are still
// seen. Loop closure: place recognition by a bag of binary words (words from fixed random bit
// selections of the descriptors, tf-idf scored: no trained vocabulary to ship), geometric
// verification by PnP RANSAC, then an SE(3) pose graph of the keyframes in Ceres; every frame is
// anchored to a keyframe, so its pose follows the keyframe's correction.
#pragma once

#include <Eigen/Geometry>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <vector>

#include "mapfuse/vslam/options.h"

namespace mapfuse::vslam {

/// One RGB-D frame, not owned: a grey image and a depth image registered to it, both width x height
/// of the camera, row-major.
struct RgbdImage {
  int64_t stamp_ns = 0;
  const uint8_t* gray = nullptr;
  const float* depth_m = nullptr;  ///< metres along the optical axis; 0 or non-finite: no depth
};

enum class TrackingState {
  kInitialised,  ///< the first frame: a keyframe at the initial pose
  kTracked,
  kRelocalised,  ///< lost before, placed again against a keyframe
  kLost,         ///< not trusted: too few inliers, or too few features with depth to start
};

/// What Track() found for one frame.
struct TrackResult {
  TrackingState state = TrackingState::kLost;
  Eigen::Isometry3d T_world_camera = Eigen::Isometry3d::Identity();  ///< valid unless kLost
  int features = 0;        ///< ORB keypoints detected
  int matches = 0;         ///< map points matched before RANSAC
  int inliers = 0;         ///< after the pose refinement
  bool keyframe = false;   ///< the frame became a keyframe
  bool loop_closed = false;  ///< a loop closed at this frame: earlier poses moved (FramePoses)
};

/// A tracked frame's current pose (after every correction so far).
struct FramePose {
  uint64_t frame_id = 0;
  int64_t stamp_ns = 0;
  Eigen::Isometry3d T_world_camera = Eigen::Isometry3d::Identity();
};

/// Not thread safe: one session's worker calls it. Deterministic for a given input.
class RgbdSlam {
 public:
  /// Throws core::Error(kInvalidArgument, "invalid_rgbd_slam_options") for options or a camera out of range.
  RgbdSlam(const RgbdSlamOptions& options, const PinholeCamera& camera,
           const Eigen::Isometry3d& T_world_camera_initial = Eigen::Isometry3d::Identity());
  ~RgbdSlam();
  RgbdSlam(const RgbdSlam&) = delete;
  RgbdSlam& operator=(const RgbdSlam&) = delete;

  /// Tracks one frame `frame_id` (any increasing id; the session's seq). A lost frame changes nothing
  /// but the tracker's state. Throws core::Error "invalid_rgbd_frame" for null images.
  TrackResult Track(uint64_t frame_id, const RgbdImage& image);

  /// Every tracked (not lost) frame's pose at the current keyframe poses, in frame order.
  [[nodiscard]] std::vector<FramePose> FramePoses() const;
  /// The keyframes' poses, in the order they were taken.
  [[nodiscard]] std::vector<Eigen::Isometry3d> KeyframePoses() const;
  [[nodiscard]] size_t keyframes() const;
  [[nodiscard]] size_t loops_closed() const;
  /// Bytes held (keyframes' descriptors, keypoints and points; frame anchors).
  [[nodiscard]] size_t MemoryBytes() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace mapfuse::vslam
