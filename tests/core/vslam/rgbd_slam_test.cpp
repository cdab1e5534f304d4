#include "mapfuse/vslam/rgbd_slam.h"

#include <gtest/gtest.h>

#include <cmath>
#include <functional>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <string>
#include <vector>

#include "mapfuse/core/error.h"
#include "mapfuse/vslam/evaluation.h"
#include "testing/data_dir.h"
#include "testing/expect_error.h"
#include "testing/room_sim.h"
#include <opencv2/imgproc.hpp>

namespace mapfuse::vslam {
namespace {

// TUM freiburg2 intrinsics (the ch7 pair's K in slambook2; SOURCE.md of tum-rgbd-trajectories).
constexpr PinholeCamera kFreiburg2{520.9, 521.0, 325.1, 249.7, 640, 480};
constexpr double kTumDepthScale = 5000.0;

struct LoadedFrame {
  cv::Mat gray;
  std::vector<float> depth_m;
  RgbdImage View(int64_t stamp_ns) const { return {stamp_ns, gray.data, depth_m.data()}; }
};

LoadedFrame Load(const std::filesystem::path& color, const std::filesystem::path& depth) {
  LoadedFrame f;
  f.gray = cv::imread(color.string(), cv::IMREAD_GRAYSCALE);
  const cv::Mat d = cv::imread(depth.string(), cv::IMREAD_UNCHANGED);
  EXPECT_EQ(d.type(), CV_16UC1);
  f.depth_m.resize(d.total());
  for (int v = 0; v < d.rows; ++v) {
    for (int u = 0; u < d.cols; ++u) f.depth_m[static_cast<size_t>(v) * d.cols + u] = d.at<uint16_t>(v, u) / kTumDepthScale;
  }
  return f;
}

TEST(RgbdSlamTest, TheSameRealFrameTwiceGivesTheSamePose) {
  const LoadedFrame frame = Load(MAPFUSE_REQUIRE_DATA("open3d-tum-frame/TUM_color.png"),
                                 MAPFUSE_REQUIRE_DATA("open3d-tum-frame/TUM_depth.png"));
  RgbdSlam slam({}, PinholeCamera{525, 525, 319.5, 239.5, 640, 480});
  const TrackResult first = slam.Track(1, frame.View(0));
  EXPECT_EQ(first.state, TrackingState::kInitialised);
  EXPECT_GT(first.features, 500);
  const TrackResult second = slam.Track(2, frame.View(33'000'000));
  ASSERT_EQ(second.state, TrackingState::kTracked);
  EXPECT_GT(second.inliers, 200);
  EXPECT_LT(second.T_world_camera.translation().norm(), 1e-3);
  EXPECT_LT(Eigen::AngleAxisd(second.T_world_camera.linear()).angle(), 1e-3);
  EXPECT_FALSE(second.keyframe);
}

// Two real TUM fr2/desk frames (slambook2's ch7 pair, no ground truth): the pose found from the grey
// images must also bring frame 2's depth onto frame 1's, and tracking them the other way round must
// give the inverse motion.
TEST(RgbdSlamTest, RealFramePairMotionAgreesWithDepthAndIsSymmetric) {
  const LoadedFrame one = Load(MAPFUSE_REQUIRE_DATA("slambook2-rgbd/ch7_pair/1.png"),
                               MAPFUSE_REQUIRE_DATA("slambook2-rgbd/ch7_pair/1_depth.png"));
  const LoadedFrame two = Load(MAPFUSE_REQUIRE_DATA("slambook2-rgbd/ch7_pair/2.png"),
                               MAPFUSE_REQUIRE_DATA("slambook2-rgbd/ch7_pair/2_depth.png"));
  RgbdSlamOptions options;
  options.max_frame_motion_m = 2.0;  // the pair is not consecutive frames
  RgbdSlam forward(options, kFreiburg2);
  ASSERT_EQ(forward.Track(1, one.View(0)).state, TrackingState::kInitialised);
  const TrackResult f = forward.Track(2, two.View(1));
  ASSERT_NE(f.state, TrackingState::kLost);
  EXPECT_GT(f.inliers, 100);
  RgbdSlam backward(options, kFreiburg2);
  ASSERT_EQ(backward.Track(1, two.View(0)).state, TrackingState::kInitialised);
  const TrackResult b = backward.Track(2, one.View(1));
  ASSERT_NE(b.state, TrackingState::kLost);
  const Eigen::Isometry3d loop = f.T_world_camera * b.T_world_camera;
  EXPECT_LT(loop.translation().norm(), 0.01) << f.T_world_camera.translation().transpose();
  EXPECT_LT(Eigen::AngleAxisd(loop.linear()).angle(), 0.01);
  // The pair moves by some centimetres: a pose that is not the identity.
  EXPECT_GT(f.T_world_camera.translation().norm(), 0.02);

  // Depth agreement: frame 2's back-projected pixels, moved by the pose, land where frame 1's depth
  // says (median over a grid of pixels with depth in both, after re-projection into frame 1).
  std::vector<double> gaps;
  const PinholeCamera& k = kFreiburg2;
  for (int v = 20; v < k.height - 20; v += 8) {
    for (int u = 20; u < k.width - 20; u += 8) {
      const double z2 = two.depth_m[static_cast<size_t>(v) * k.width + u];
      if (!(z2 > 0.3 && z2 < 4.0)) continue;
      const Eigen::Vector3d p1 = f.T_world_camera * Eigen::Vector3d((u - k.cx) * z2 / k.fx, (v - k.cy) * z2 / k.fy, z2);
      const int u1 = static_cast<int>(std::lround(k.fx * p1.x() / p1.z() + k.cx));
      const int v1 = static_cast<int>(std::lround(k.fy * p1.y() / p1.z() + k.cy));
      if (u1 < 0 || v1 < 0 || u1 >= k.width || v1 >= k.height) continue;
      const double z1 = one.depth_m[static_cast<size_t>(v1) * k.width + u1];
      if (z1 > 0.3) gaps.push_back(std::abs(z1 - p1.z()));
    }
  }
  ASSERT_GT(gaps.size(), 1000u);
  std::nth_element(gaps.begin(), gaps.begin() + gaps.size() / 2, gaps.end());
  EXPECT_LT(gaps[gaps.size() / 2], 0.02);
  // Without the motion (identity) the same depths disagree by more: the check can fail.
  std::vector<double> still;
  for (int v = 20; v < k.height - 20; v += 8) {
    for (int u = 20; u < k.width - 20; u += 8) {
      const double z2 = two.depth_m[static_cast<size_t>(v) * k.width + u];
      const double z1 = one.depth_m[static_cast<size_t>(v) * k.width + u];
      if (z2 > 0.3 && z2 < 4.0 && z1 > 0.3) still.push_back(std::abs(z1 - z2));
    }
  }
  std::nth_element(still.begin(), still.begin() + still.size() / 2, still.end());
  EXPECT_GT(still[still.size() / 2], 2 * gaps[gaps.size() / 2]);
}

TEST(RgbdSlamTest, BlankAndDepthlessFramesAreLostNotGuessed) {
  const std::vector<uint8_t> gray(640 * 480, 128);
  const std::vector<float> depth(640 * 480, 2.0f);
  const std::vector<float> no_depth(640 * 480, 0.0f);
  RgbdSlam slam({}, PinholeCamera{});
  EXPECT_EQ(slam.Track(1, {0, gray.data(), depth.data()}).state, TrackingState::kLost);  // no texture
  EXPECT_EQ(slam.keyframes(), 0u);
  EXPECT_TRUE(slam.FramePoses().empty());

  const LoadedFrame frame = Load(MAPFUSE_REQUIRE_DATA("open3d-tum-frame/TUM_color.png"),
                                 MAPFUSE_REQUIRE_DATA("open3d-tum-frame/TUM_depth.png"));
  EXPECT_EQ(slam.Track(2, {1, frame.gray.data, no_depth.data()}).state, TrackingState::kLost);  // no depth
  ASSERT_EQ(slam.Track(3, frame.View(2)).state, TrackingState::kInitialised);
  // A blank frame after a good one: lost, and the next good frame is found again.
  EXPECT_EQ(slam.Track(4, {3, gray.data(), depth.data()}).state, TrackingState::kLost);
  const TrackResult again = slam.Track(5, frame.View(4));
  EXPECT_EQ(again.state, TrackingState::kRelocalised);
  EXPECT_LT(again.T_world_camera.translation().norm(), 1e-3);
  const std::vector<FramePose> poses = slam.FramePoses();
  ASSERT_EQ(poses.size(), 2u);  // frames 3 and 5; the lost ones have no pose
  EXPECT_EQ(poses[0].frame_id, 3u);
  EXPECT_EQ(poses[1].frame_id, 5u);

  testing::ExpectReason([&] { (void)slam.Track(6, {5, nullptr, depth.data()}); }, "invalid_rgbd_frame");
}

TEST(RgbdSlamTest, RejectsBadOptionsAndCameras) {
  RgbdSlamOptions few;
  few.orb.features = 10;
  testing::ExpectReason([&] { RgbdSlam s(few, PinholeCamera{}); }, "invalid_rgbd_slam_options");
  PinholeCamera nan_camera;
  nan_camera.fx = std::nan("");
  testing::ExpectReason([&] { RgbdSlam s({}, nan_camera); }, "invalid_rgbd_slam_options");
  PinholeCamera huge;
  huge.width = 100000;
  testing::ExpectReason([&] { RgbdSlam s({}, huge); }, "invalid_rgbd_slam_options");
  RgbdSlamOptions depth;
  depth.max_depth_m = 0.1;
  testing::ExpectReason([&] { RgbdSlam s(depth, PinholeCamera{}); }, "invalid_rgbd_slam_options");
}

// ---- simulated textured rooms (tests/testing/room_sim.h) --------------------------------------------

struct SequenceRun {
  std::vector<StampedPose> truth, estimate;
  int lost = 0;
  size_t keyframes = 0, loops = 0;
  AteResult ate;
};

// Renders every `stride`-th pose of `seq` at 30 Hz stamps, tracks it from the first true pose, and
// scores the final trajectory (after every loop correction) against the true poses.
SequenceRun RunSequence(const testing::RgbdSequence& seq, const RgbdSlamOptions& options, size_t stride,
                        size_t max_frames) {
  const testing::PinholeIntrinsics k = testing::CameraIntrinsics(seq.camera);
  const PinholeCamera camera{k.fx, k.fy, k.cx, k.cy, seq.camera.width_px, seq.camera.height_px};
  RgbdSlam slam(options, camera, seq.poses.front());
  SequenceRun run;
  for (size_t n = 0; n < max_frames; ++n) {
    const size_t i = (n * stride) % seq.poses.size();  // on around the loop past its end
    const testing::RgbdFrame frame = testing::RenderRgbdFrame(seq.room, seq.poses[i], seq.camera, 100 + i, seq.colour);
    cv::Mat rgb(frame.height_px, frame.width_px, CV_8UC3, const_cast<uint8_t*>(frame.rgb.data()));
    cv::Mat gray;
    cv::cvtColor(rgb, gray, cv::COLOR_RGB2GRAY);
    const int64_t stamp = static_cast<int64_t>(n) * 33'333'333;
    const TrackResult r = slam.Track(n, {stamp, gray.data, frame.depth_m.data()});
    if (r.state == TrackingState::kLost) ++run.lost;
    run.truth.push_back({stamp, seq.poses[i]});
  }
  for (const FramePose& p : slam.FramePoses()) run.estimate.push_back({p.stamp_ns, p.T_world_camera});
  run.keyframes = slam.keyframes();
  run.loops = slam.loops_closed();
  AteOptions none;
  none.alignment = Alignment::kNone;  // both start at the true first pose: no alignment hides drift
  run.ate = ComputeAte(run.truth, run.estimate, none);
  return run;
}

// The slow loop of the 7 m room at 640 x 480 (room_sim: 600 poses 2.6 cm apart; every third one here,
// 7.9 cm at 30 Hz), once around and on over the start, where loops close. Issue 13's target is an
// ATE RMSE of at most 1.5 cm; this gives 0.60 cm (0.42 at stride 2), 1.0 cm without loop closure.
TEST(RgbdSlamSimTest, SlowRoomLoopTracksWithinCentimetres) {
  const testing::RgbdSequence seq = testing::MakeSlowRoomLoop();
  const SequenceRun run = RunSequence(seq, {}, 3, 220);
  std::printf("slow loop: %zu frames, %d lost, %zu keyframes, %zu loops, ATE rmse %.4f m max %.4f m\n",
              run.truth.size(), run.lost, run.keyframes, run.loops, run.ate.translation_m.rmse,
              run.ate.translation_m.max);
  EXPECT_EQ(run.lost, 0);
  EXPECT_EQ(run.estimate.size(), run.truth.size());
  EXPECT_LT(run.ate.translation_m.rmse, 0.01);
  EXPECT_GE(run.loops, 1u);
}

}  // namespace
}  // namespace mapfuse::vslam
