// Hostile input for the RGB-D tracker (issue 13, "Bad input"): frames it must refuse to place rather
// than fuse at a guessed pose.
#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>
#include <random>
#include <vector>

#include "mapfuse/vslam/rgbd_slam.h"
#include "testing/room_sim.h"

namespace mapfuse::vslam {
namespace {

struct Image {
  std::vector<uint8_t> gray;
  std::vector<float> depth;
  RgbdImage View(int64_t stamp_ns) const { return {stamp_ns, gray.data(), depth.data()}; }
};

Image Rendered(const testing::RgbdSequence& seq, size_t pose) {
  const testing::RgbdFrame f = testing::RenderRgbdFrame(seq.room, seq.poses[pose], seq.camera, 100 + pose, seq.colour);
  cv::Mat rgb(f.height_px, f.width_px, CV_8UC3, const_cast<uint8_t*>(f.rgb.data())), gray;
  cv::cvtColor(rgb, gray, cv::COLOR_RGB2GRAY);
  return {std::vector<uint8_t>(gray.data, gray.data + gray.total()), f.depth_m};
}

PinholeCamera CameraOf(const testing::RgbdSequence& seq) {
  const testing::PinholeIntrinsics k = testing::CameraIntrinsics(seq.camera);
  return {k.fx, k.fy, k.cx, k.cy, seq.camera.width_px, seq.camera.height_px};
}

// Fresh random noise in every frame (grey and depth): ORB finds its full quota of keypoints, and the
// tracker must not find a consistent pose among their random matches.
TEST(RgbdSlamInputTest, NoiseFramesAreLostNotPlaced) {
  const testing::RgbdSequence seq = testing::MakeSlowRoomLoop();
  RgbdSlam slam({}, CameraOf(seq), seq.poses[0]);
  ASSERT_EQ(slam.Track(0, Rendered(seq, 0).View(0)).state, TrackingState::kInitialised);
  std::mt19937_64 rng(7);
  std::uniform_int_distribution<int> byte(0, 255);
  std::uniform_real_distribution<float> depth(0.5f, 6.0f);
  const size_t pixels = static_cast<size_t>(seq.camera.width_px) * seq.camera.height_px;
  int placed = 0, features = 0;
  for (int i = 1; i <= 10; ++i) {
    Image noise{std::vector<uint8_t>(pixels), std::vector<float>(pixels)};
    for (size_t p = 0; p < pixels; ++p) {
      noise.gray[p] = static_cast<uint8_t>(byte(rng));
      noise.depth[p] = depth(rng);
    }
    const TrackResult r = slam.Track(i, noise.View(i * 33'333'333));
    features = std::max(features, r.features);
    placed += r.state != TrackingState::kLost;
  }
  EXPECT_EQ(features, 1000);  // the ORB cap: a million keypoints' worth of noise costs no more
  EXPECT_EQ(placed, 0);
  EXPECT_EQ(slam.FramePoses().size(), 1u);
  // The real scene again: found.
  const TrackResult back = slam.Track(11, Rendered(seq, 1).View(11 * 33'333'333));
  EXPECT_NE(back.state, TrackingState::kLost);
  EXPECT_LT((back.T_world_camera.translation() - seq.poses[1].translation()).norm(), 0.02);
}

// Depth that is NaN, infinite, negative or zero is no depth; the grey image still has texture.
TEST(RgbdSlamInputTest, NonFiniteDepthIsNoDepth) {
  const testing::RgbdSequence seq = testing::MakeSlowRoomLoop();
  Image frame = Rendered(seq, 0);
  const float bad[] = {std::numeric_limits<float>::quiet_NaN(), std::numeric_limits<float>::infinity(), -1.0f, 0.0f};
  for (size_t p = 0; p < frame.depth.size(); ++p) frame.depth[p] = bad[p % 4];
  RgbdSlam slam({}, CameraOf(seq), seq.poses[0]);
  const TrackResult r = slam.Track(0, frame.View(0));
  EXPECT_EQ(r.state, TrackingState::kLost);  // nothing to start a map from
  EXPECT_GT(r.features, 500);
  EXPECT_EQ(slam.keyframes(), 0u);
}

}  // namespace
}  // namespace mapfuse::vslam
