// Options of the RGB-D SLAM pipeline (docs/rgbd-slam.md#parameters), with units. Built from the
// session's hello at the edge (api/), never parsed here.
#pragma once

#include <cstddef>
#include <cstdint>

namespace mapfuse::vslam {

/// A pinhole camera without distortion (the depth image registered to the colour image, as Kinect
/// drivers and TUM sequences give it): pixel (u, v) of a point (x, y, z) in the optical frame is
/// (fx x / z + cx, fy y / z + cy).
struct PinholeCamera {
  double fx = 525.0, fy = 525.0, cx = 319.5, cy = 239.5;
  int width = 640, height = 480;
};

struct OrbOptions {
  int features = 1000;        ///< per frame, 50..20000
  double scale_factor = 1.2;  ///< between pyramid levels, 1.05..2
  int levels = 8;             ///< 1..16
  int fast_threshold = 12;    ///< 1..100; lower finds corners on weaker texture
};

struct RgbdSlamOptions {
  OrbOptions orb;
  double min_depth_m = 0.3;  ///< keypoints with depth outside [min, max] get no 3D point
  double max_depth_m = 6.0;
  /// A keypoint whose 3 x 3 depth neighbourhood spans more than this fraction of its depth sits on a
  /// depth edge (foreground or background?): it gets no 3D point.
  double max_depth_edge_fraction = 0.03;
  /// A keypoint's depth from a plane fitted to its 3 x 3 pixels, read at its sub-pixel position.
  bool depth_plane_fit = true;

  // Matching and pose.
  int max_descriptor_distance = 60;     ///< Hamming bits of 256
  double match_ratio = 0.8;             ///< best / second best (Lowe)
  double search_radius_px = 12.0;       ///< around a map point's predicted pixel (level 0)
  double ransac_reprojection_px = 2.5;  ///< inlier threshold of PnP RANSAC and refinement
  int ransac_iterations = 200;
  /// Motion-only bundle adjustment (reprojection and depth residuals, Huber) refines PnP RANSAC's pose.
  bool motion_only_ba = true;
  /// Its depth residuals, for keypoints with a depth in the frame (false: reprojection only).
  bool depth_residuals = true;
  /// Sigma of a level-0 keypoint's position (times scale_factor^level on coarser levels).
  double pixel_sigma_px = 1.0;
  /// A keypoint's depth sigma(z) = base + quadratic (z - 0.4 m)^2: half a Kinect pixel's (plane fit).
  double depth_sigma_base_m = 0.0006;
  /// See depth_sigma_base_m.
  double depth_sigma_quadratic_per_m = 0.00095;
  int min_inliers = 30;                 ///< fewer: the frame is not trusted (tracking lost)
  double max_frame_motion_m = 0.5;      ///< between consecutive tracked frames; more: lost
  /// Fewer inliers than this fraction of the frame's final matches (TrackResult::matches): not trusted.
  double min_inlier_fraction = 0.3;
  size_t local_map_keyframes = 6;       ///< recent keyframes whose points frames are tracked against
  /// A keypoint matching several local-map keyframes keeps the oldest's point unless a newer is this many bits closer.
  int newer_point_margin_bits = 8;

  // Keyframes.
  double keyframe_translation_m = 0.12;  ///< from the reference keyframe
  double keyframe_rotation_rad = 0.20;
  /// A new keyframe also when fewer than this fraction of the reference keyframe's points are inliers.
  double keyframe_min_tracked_fraction = 0.4;
  size_t max_keyframes = 5000;  ///< per session; past it no keyframes are added (frames still tracked)

  // Loop closure and relocalisation.
  bool loop_closure = true;
  size_t loop_min_separation_keyframes = 15;  ///< a loop candidate is at least this many keyframes older
  int loop_min_inliers = 40;                  ///< PnP RANSAC inliers to accept a loop or a relocalisation
  size_t loop_candidates = 3;                 ///< best place-recognition scores verified geometrically
  double loop_min_score = 0.03;               ///< bag-of-words similarity (0..1) to be a candidate
  double pose_graph_max_time_s = 2.0;
  uint64_t seed = 1;  ///< of the bag-of-words hash functions
};

}  // namespace mapfuse::vslam
