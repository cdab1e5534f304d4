// The textured room simulator (tests/testing/room_sim.h) seen through a real ORB detector: enough
// keypoints, a texture fixed to the world (matches between frames reproject with the true pose and
// the simulator's K), depth unchanged from RenderDepthImage, plain regions plain, and the issue-13
// sequences' geometry (step sizes, the corridor loop closing on its start).
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>
#include <opencv2/core.hpp>
#include <opencv2/features2d.hpp>
#include <opencv2/imgproc.hpp>
#include <utility>
#include <vector>

#include "testing/room_sim.h"

namespace mapfuse::testing {
namespace {

constexpr int kOrbFeatures = 1000;
constexpr double kPi = 3.14159265358979323846;

struct Features {
  std::vector<cv::KeyPoint> keypoints;
  cv::Mat descriptors;
};

Features DetectOrb(const RgbdFrame& frame) {
  // RgbdFrame::rgb is row-major R, G, B: a CV_8UC3 image in RGB order.
  const cv::Mat rgb(frame.height_px, frame.width_px, CV_8UC3, const_cast<uint8_t*>(frame.rgb.data()));
  cv::Mat grey;
  cv::cvtColor(rgb, grey, cv::COLOR_RGB2GRAY);
  Features f;
  cv::ORB::create(kOrbFeatures)->detectAndCompute(grey, cv::noArray(), f.keypoints, f.descriptors);
  return f;
}

double Median(std::vector<double> values) {
  if (values.empty()) return std::numeric_limits<double>::infinity();
  std::nth_element(values.begin(), values.begin() + values.size() / 2, values.end());
  return values[values.size() / 2];
}

struct Reprojection {
  int matches = 0;         ///< passing the ratio test, with depth in frame A
  double median_px = 0.0;  ///< of |project(T_b_a X_a) - keypoint_b|
};

/// Matches A to B (ratio test), back-projects A's keypoints with A's depth and K, moves them with
/// T_b_a and measures the distance to the matched keypoint in B.
Reprojection Reproject(const RgbdFrame& a, const Features& fa, const Features& fb, const PinholeIntrinsics& k,
                       const Eigen::Isometry3d& T_b_a, double ratio) {
  std::vector<std::vector<cv::DMatch>> knn;
  cv::BFMatcher(cv::NORM_HAMMING).knnMatch(fa.descriptors, fb.descriptors, knn, 2);
  std::vector<double> errors_px;
  for (const std::vector<cv::DMatch>& m : knn) {
    if (m.size() < 2 || m[0].distance >= ratio * m[1].distance) continue;
    const cv::Point2f pa = fa.keypoints[static_cast<size_t>(m[0].queryIdx)].pt;
    const cv::Point2f pb = fb.keypoints[static_cast<size_t>(m[0].trainIdx)].pt;
    const int u = static_cast<int>(std::lround(pa.x)), v = static_cast<int>(std::lround(pa.y));
    if (u < 0 || v < 0 || u >= a.width_px || v >= a.height_px) continue;
    const double z = a.depth_m[static_cast<size_t>(v) * a.width_px + u];
    if (z <= 0.0) continue;
    const Eigen::Vector3d x_a(z * (pa.x - k.cx) / k.fx, z * (pa.y - k.cy) / k.fy, z);
    const Eigen::Vector3d x_b = T_b_a * x_a;
    if (x_b.z() <= 0.0) continue;
    const double du = k.fx * x_b.x() / x_b.z() + k.cx - pb.x;
    const double dv = k.fy * x_b.y() / x_b.z() + k.cy - pb.y;
    errors_px.push_back(std::hypot(du, dv));
  }
  return {static_cast<int>(errors_px.size()), Median(errors_px)};
}

/// Largest translation (m) and rotation (rad) between consecutive poses.
std::pair<double, double> LargestSteps(const std::vector<Eigen::Isometry3d>& poses) {
  double step_m = 0.0, turn_rad = 0.0;
  for (size_t i = 1; i < poses.size(); ++i) {
    const Eigen::Isometry3d d = poses[i - 1].inverse() * poses[i];
    step_m = std::max(step_m, d.translation().norm());
    turn_rad = std::max(turn_rad, Eigen::AngleAxisd(d.linear()).angle());
  }
  return {step_m, turn_rad};
}

/// Distance from p to the nearest of the boxes (0 inside one).
double Clearance(const std::vector<core::Box3d>& boxes, const Eigen::Vector3d& p) {
  double best = std::numeric_limits<double>::infinity();
  for (const core::Box3d& b : boxes) {
    const Eigen::Vector3d outside = (b.min - p).cwiseMax(p - b.max).cwiseMax(0.0);
    best = std::min(best, outside.norm());
  }
  return best;
}

// ---- Texture and ORB ------------------------------------------------------------------------------

TEST(RoomSimTextureTest, OrbFindsHundredsOfKeypointsInTheRoom) {
  constexpr size_t kMinKeypoints = 800;
  const RgbdSequence seq = MakeSlowRoomLoop();
  for (const int i : {0, 150, 300}) {
    const RgbdFrame frame =
        RenderRgbdFrame(seq.room, seq.poses[static_cast<size_t>(i)], seq.camera, 1, seq.colour);
    ASSERT_EQ(frame.rgb.size(), 3u * 640 * 480);
    const size_t keypoints = DetectOrb(frame).keypoints.size();
    std::printf("slow loop pose %d: %zu ORB keypoints\n", i, keypoints);
    EXPECT_GE(keypoints, kMinKeypoints) << "pose " << i;
  }
}

TEST(RoomSimTextureTest, ConsecutiveFramesReprojectWithTheTruePose) {
  constexpr double kRatio = 0.8;
  constexpr double kMaxMedianError_px = 1.5;
  constexpr int kMinMatches = 150;
  // A pose 1 degree off in yaw must be seen: the check is sensitive enough to fail.
  constexpr double kWrongYaw_rad = 1.0 * kPi / 180.0;
  constexpr double kMinMedianErrorWrongPose_px = 4.0;
  const RgbdSequence seq = MakeSlowRoomLoop();
  const PinholeIntrinsics k = CameraIntrinsics(seq.camera);
  for (const int i : {10, 160, 310, 460}) {
    const Eigen::Isometry3d& T_map_a = seq.poses[static_cast<size_t>(i)];
    const Eigen::Isometry3d& T_map_b = seq.poses[static_cast<size_t>(i + 1)];
    const RgbdFrame a = RenderRgbdFrame(seq.room, T_map_a, seq.camera, 100 + i, seq.colour);
    const RgbdFrame b = RenderRgbdFrame(seq.room, T_map_b, seq.camera, 101 + i, seq.colour);
    const Features fa = DetectOrb(a), fb = DetectOrb(b);
    const Eigen::Isometry3d T_b_a = T_map_b.inverse() * T_map_a;
    const Reprojection r = Reproject(a, fa, fb, k, T_b_a, kRatio);
    const Eigen::Isometry3d T_wrong = Eigen::AngleAxisd(kWrongYaw_rad, Eigen::Vector3d::UnitY()) * T_b_a;
    const Reprojection wrong = Reproject(a, fa, fb, k, T_wrong, kRatio);
    std::printf("slow loop %d -> %d: %zu / %zu keypoints, %d matches, median %.3f px (1 deg off: %.3f px)\n",
                i, i + 1, fa.keypoints.size(), fb.keypoints.size(), r.matches, r.median_px, wrong.median_px);
    EXPECT_GE(r.matches, kMinMatches) << "pose " << i;
    EXPECT_LT(r.median_px, kMaxMedianError_px) << "pose " << i;
    EXPECT_GT(wrong.median_px, kMinMedianErrorWrongPose_px) << "pose " << i;
  }
}

TEST(RoomSimTextureTest, FastSweepFramesStillMatch) {
  constexpr double kRatio = 0.8;
  constexpr double kMaxMedianError_px = 1.5;
  constexpr int kMinMatches = 50;
  const RgbdSequence seq = MakeFastRoomSweep();
  const PinholeIntrinsics k = CameraIntrinsics(seq.camera);
  const auto [step_m, turn_rad] = LargestSteps(seq.poses);
  // The pair with the largest turn between frames.
  size_t worst = 0;
  double worst_rad = 0.0;
  for (size_t i = 0; i + 1 < seq.poses.size(); ++i) {
    const double turn = Eigen::AngleAxisd((seq.poses[i].inverse() * seq.poses[i + 1]).linear()).angle();
    if (turn > worst_rad) worst_rad = turn, worst = i;
  }
  const RgbdFrame a = RenderRgbdFrame(seq.room, seq.poses[worst], seq.camera, 7, seq.colour);
  const RgbdFrame b = RenderRgbdFrame(seq.room, seq.poses[worst + 1], seq.camera, 8, seq.colour);
  const Reprojection r =
      Reproject(a, DetectOrb(a), DetectOrb(b), k, seq.poses[worst + 1].inverse() * seq.poses[worst], kRatio);
  std::printf("fast sweep: largest step %.4f m, %.2f deg; pair %zu (%.2f deg): %d matches, median %.3f px\n",
              step_m, turn_rad * 180 / kPi, worst, worst_rad * 180 / kPi, r.matches, r.median_px);
  EXPECT_GE(r.matches, kMinMatches);
  EXPECT_LT(r.median_px, kMaxMedianError_px);
}

TEST(RoomSimTextureTest, TexturelessStretchGivesFewKeypoints) {
  constexpr int kPlainPoses[] = {440, 480, 520};  // looking at the plain corner
  constexpr size_t kMaxPlainKeypoints = 50;
  constexpr size_t kMinTexturedKeypoints = 800;
  const RgbdSequence plain = MakeTexturelessRoomLoop();
  const RgbdSequence textured = MakeSlowRoomLoop();
  for (const int i : kPlainPoses) {
    const Eigen::Isometry3d& T_map_camera = plain.poses[static_cast<size_t>(i)];
    const RgbdFrame p = RenderRgbdFrame(plain.room, T_map_camera, plain.camera, 3, plain.colour);
    const size_t plain_keypoints = DetectOrb(p).keypoints.size();
    std::printf("textureless loop pose %d: %zu ORB keypoints\n", i, plain_keypoints);
    EXPECT_LE(plain_keypoints, kMaxPlainKeypoints) << "pose " << i;
    if (i != kPlainPoses[1]) continue;
    // The same view textured: what is plain is the surface, not the view.
    const RgbdFrame t = RenderRgbdFrame(textured.room, T_map_camera, textured.camera, 3, textured.colour);
    const size_t textured_keypoints = DetectOrb(t).keypoints.size();
    std::printf("slow loop pose %d (textured): %zu ORB keypoints\n", i, textured_keypoints);
    EXPECT_GE(textured_keypoints, kMinTexturedKeypoints);
    EXPECT_EQ(p.depth_m, t.depth_m);  // texture does not touch geometry
  }
}

TEST(RoomSimTextureTest, RobotBsFirstFrameMatchesRobotAsView) {
  // B starts at angle pi, where A's pose 300 looks the same way from 0.3 m further out and lower.
  constexpr double kRatio = 0.8;
  constexpr int kMinMatches = 100;
  constexpr double kMaxMedianError_px = 2.5;
  const TwoRobotSequence seq = MakeTwoRobotRoomSequence();
  ASSERT_EQ(seq.poses_a.size(), 600u);
  ASSERT_EQ(seq.poses_b.size(), 300u);
  const Eigen::Isometry3d& T_map_b = seq.poses_b.front();
  const Eigen::Isometry3d& T_map_a = seq.poses_a[300];
  const RgbdFrame b = RenderRgbdFrame(seq.room, T_map_b, seq.camera, 11, seq.colour);
  const RgbdFrame a = RenderRgbdFrame(seq.room, T_map_a, seq.camera, 12, seq.colour);
  const Reprojection r = Reproject(b, DetectOrb(b), DetectOrb(a), CameraIntrinsics(seq.camera),
                                   T_map_a.inverse() * T_map_b, kRatio);
  std::printf("robot B pose 0 -> robot A pose 300 (%.2f m apart): %d matches, median %.3f px\n",
              (T_map_a.translation() - T_map_b.translation()).norm(), r.matches, r.median_px);
  EXPECT_GE(r.matches, kMinMatches);
  EXPECT_LT(r.median_px, kMaxMedianError_px);
}

TEST(RoomSimTextureTest, CorridorFramesHaveKeypoints) {
  constexpr size_t kMinKeypoints = 800;
  const RgbdSequence seq = MakeCorridorLoop();
  for (const int i : {0, 200}) {
    const RgbdFrame frame =
        RenderRgbdFrame(seq.room, seq.poses[static_cast<size_t>(i)], seq.camera, 5, seq.colour);
    const size_t keypoints = DetectOrb(frame).keypoints.size();
    std::printf("corridor pose %d: %zu ORB keypoints\n", i, keypoints);
    EXPECT_GE(keypoints, kMinKeypoints) << "pose " << i;
  }
}

// ---- Rendering contract ---------------------------------------------------------------------------

TEST(RoomSimTextureTest, DepthIsRenderDepthImages) {
  constexpr uint64_t kSeed = 42;
  const RgbdSequence seq = MakeSlowRoomLoop();
  const Eigen::Isometry3d& T_map_camera = seq.poses[77];
  const RgbdFrame frame = RenderRgbdFrame(seq.room, T_map_camera, seq.camera, kSeed, seq.colour);
  const std::vector<float> depth = RenderDepthImage(seq.room, T_map_camera, seq.camera, kSeed);
  ASSERT_EQ(frame.width_px, seq.camera.width_px);
  ASSERT_EQ(frame.height_px, seq.camera.height_px);
  EXPECT_EQ(frame.depth_m, depth);
  EXPECT_NE(RenderRgbdFrame(seq.room, T_map_camera, seq.camera, kSeed + 1, seq.colour).depth_m, depth);
}

TEST(RoomSimTextureTest, RenderingIsDeterministicPerSeed) {
  DepthCameraSpec camera;  // 64 x 48
  ColourOptions colour;
  colour.noise_sigma = 3.0;
  const RoomSpec room = LargeFurnishedRoom();
  const Eigen::Isometry3d T_map_camera = RoomTrajectory(room, 8, 0)[3];
  const RgbdFrame a = RenderRgbdFrame(room, T_map_camera, camera, 9, colour);
  EXPECT_EQ(a.rgb, RenderRgbdFrame(room, T_map_camera, camera, 9, colour).rgb);
  EXPECT_NE(a.rgb, RenderRgbdFrame(room, T_map_camera, camera, 10, colour).rgb);
  EXPECT_NE(a.rgb, RenderRgbdFrame(room, T_map_camera, camera, 9).rgb);  // noise off
}

TEST(RoomSimTextureTest, IntrinsicsAreThePinholeOfTheRays) {
  // Every noise-free depth pixel back-projected with K, z K^-1 (u, v, 1), must lie on a surface of
  // the room; K with cx half a pixel off (the other pixel-centre convention) must not.
  constexpr double kOnSurface_m = 1e-5;  // float depth rounding at up to 7 m
  constexpr double kOffByHalfPixel_m = 3e-4;
  DepthCameraSpec camera;
  camera.width_px = 160;
  camera.height_px = 120;
  camera.noise = false;
  camera.missing_fraction = 0.0;
  const PinholeIntrinsics k = CameraIntrinsics(camera);
  EXPECT_NEAR(k.fx, 80.0 / std::tan(29.0 * kPi / 180.0), 1e-9);
  EXPECT_NEAR(k.fy, 60.0 / std::tan(22.5 * kPi / 180.0), 1e-9);
  EXPECT_DOUBLE_EQ(k.cx, 79.5);
  EXPECT_DOUBLE_EQ(k.cy, 59.5);
  const Eigen::Matrix3d K = k.Matrix();
  EXPECT_EQ(K, (Eigen::Matrix3d() << k.fx, 0, k.cx, 0, k.fy, k.cy, 0, 0, 1).finished());

  const RoomSpec room = LargeFurnishedRoom();
  std::vector<core::Box3d> boxes = SolidBoxes(room);
  for (const core::Box3d& b : SurroundingBoxes(room)) boxes.push_back(b);
  auto off_surface_m = [&](const Eigen::Vector3d& p) {
    double best = std::numeric_limits<double>::infinity();
    for (const core::Box3d& b : boxes) {
      const Eigen::Vector3d outside = (b.min - p).cwiseMax(p - b.max).cwiseMax(0.0);
      const double inside = std::min((p - b.min).minCoeff(), (b.max - p).minCoeff());
      best = std::min(best, outside.norm() > 0.0 ? outside.norm() : inside);
    }
    return best;
  };
  const Eigen::Isometry3d T_map_camera = RoomTrajectory(room, 8, 0, 1.2, 0.35)[1];  // a corner, oblique
  const std::vector<float> depth = RenderDepthImage(room, T_map_camera, camera, 1);
  std::vector<double> right_m, wrong_m;
  for (int v = 0; v < camera.height_px; ++v) {
    for (int u = 0; u < camera.width_px; ++u) {
      const double z = depth[static_cast<size_t>(v) * camera.width_px + u];
      if (z <= 0.0) continue;
      const Eigen::Vector3d ray((u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0);
      const Eigen::Vector3d ray_wrong((u - (k.cx + 0.5)) / k.fx, (v - k.cy) / k.fy, 1.0);
      right_m.push_back(off_surface_m(T_map_camera * (z * ray)));
      wrong_m.push_back(off_surface_m(T_map_camera * (z * ray_wrong)));
    }
  }
  ASSERT_GT(right_m.size(), 10000u);
  const double right_max_m = *std::max_element(right_m.begin(), right_m.end());
  std::printf("back-projection off the surfaces: max %.2e m with K, median %.2e m with cx + 0.5\n",
              right_max_m, Median(wrong_m));
  EXPECT_LT(right_max_m, kOnSurface_m);
  EXPECT_GT(Median(wrong_m), kOffByHalfPixel_m);
}

// ---- Sequences ------------------------------------------------------------------------------------

TEST(RoomSimTextureTest, SequenceStepsAreAsDocumented) {
  constexpr double kDeg = kPi / 180.0;
  const RgbdSequence slow = MakeSlowRoomLoop();
  const auto [slow_m, slow_rad] = LargestSteps(slow.poses);
  EXPECT_EQ(slow.poses.size(), 600u);
  EXPECT_EQ(slow.lap_poses, 600);
  EXPECT_LE(slow_m, 0.03);
  EXPECT_LE(slow_rad, 2.0 * kDeg);
  const RgbdSequence fast = MakeFastRoomSweep();
  const auto [fast_m, fast_rad] = LargestSteps(fast.poses);
  EXPECT_EQ(fast.poses.size(), 180u);
  EXPECT_GE(fast_m, 0.08);
  EXPECT_LE(fast_m, 0.10);
  EXPECT_GE(fast_rad, 6.0 * kDeg);
  EXPECT_LE(fast_rad, 8.0 * kDeg);
  const TwoRobotSequence two = MakeTwoRobotRoomSequence();
  const auto [b_m, b_rad] = LargestSteps(two.poses_b);
  EXPECT_LE(b_m, 0.03);
  EXPECT_LE(b_rad, 2.0 * kDeg);
  const std::vector<core::Box3d> solids = SolidBoxes(two.room);
  double b_clearance = std::numeric_limits<double>::infinity();
  for (const Eigen::Isometry3d& T : two.poses_b)
    b_clearance = std::min(b_clearance, Clearance(solids, T.translation()));
  std::printf(
      "slow %.4f m %.2f deg; fast %.4f m %.2f deg; robot B %zu poses %.4f m %.2f deg, clearance %.2f m\n",
      slow_m, slow_rad / kDeg, fast_m, fast_rad / kDeg, two.poses_b.size(), b_m, b_rad / kDeg, b_clearance);
  EXPECT_GE(b_clearance, 0.3);  // robot B's camera stays clear of walls and furniture
}

TEST(RoomSimTextureTest, CorridorLoopReturnsToItsStart) {
  constexpr double kStep_m = 0.05;
  constexpr double kOverlap_m = 3.0;
  constexpr double kMinClearance_m = 0.4;
  const RgbdSequence seq = MakeCorridorLoop(kStep_m, kOverlap_m);
  ASSERT_GT(seq.lap_poses, 0);
  ASSERT_GT(seq.poses.size(), static_cast<size_t>(seq.lap_poses));
  const auto [step_m, turn_rad] = LargestSteps(seq.poses);
  double lap_m = 0.0;
  for (int i = 1; i <= seq.lap_poses; ++i) {
    lap_m += (seq.poses[static_cast<size_t>(i)].translation() -
              seq.poses[static_cast<size_t>(i - 1)].translation())
                 .norm();
  }
  const std::vector<core::Box3d> solids = SolidBoxes(seq.room);
  double clearance_m = std::numeric_limits<double>::infinity();
  for (const Eigen::Isometry3d& T : seq.poses)
    clearance_m = std::min(clearance_m, Clearance(solids, T.translation()));
  const double last_to_first_m = (seq.poses.back().translation() - seq.poses.front().translation()).norm();
  std::printf(
      "corridor: %zu poses, lap %d poses %.2f m, step %.4f m, %.2f deg, clearance %.2f m, last-first %.2f "
      "m\n",
      seq.poses.size(), seq.lap_poses, lap_m, step_m, turn_rad * 180 / kPi, clearance_m, last_to_first_m);
  EXPECT_TRUE(seq.poses[static_cast<size_t>(seq.lap_poses)].isApprox(seq.poses.front(), 1e-12));
  EXPECT_NEAR(last_to_first_m, kOverlap_m, kStep_m);  // past its start by the overlap, on a straight
  EXPECT_GT(lap_m, 45.0);                             // a long loop: drift shows before it closes
  EXPECT_LE(step_m, kStep_m + 1e-3);
  EXPECT_LE(turn_rad, 2.0 * kPi / 180.0);
  EXPECT_GE(clearance_m, kMinClearance_m);  // inside the corridor, never through a wall or the block
}

}  // namespace
}  // namespace mapfuse::testing
