// The voxel renderer of `mapfuse render`: framing, colour by height, the shape seen from above and
// from the front, perspective, the legend, and bad input.
#include "render.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <string>
#include <vector>

#include "mapfuse/tools/text.h"

namespace mapfuse::tools {
namespace {

constexpr int kSide = 400;
constexpr double kVoxelM = 0.1;

RenderOptions Square(RenderView view) {
  RenderOptions o;
  o.width_px = kSide;
  o.height_px = kSide;
  o.view = view;
  o.legend = false;
  return o;
}

bool IsWhite(const cv::Vec3b& p) { return p[0] == 255 && p[1] == 255 && p[2] == 255; }

/// Count of non-white pixels.
int Painted(const cv::Mat& image) {
  int n = 0;
  for (int y = 0; y < image.rows; ++y)
    for (int x = 0; x < image.cols; ++x) n += IsWhite(image.at<cv::Vec3b>(y, x)) ? 0 : 1;
  return n;
}

/// The mean colour of the painted pixels in a window around (x, y).
cv::Vec3d MeanPainted(const cv::Mat& image, int x, int y, int half = 4) {
  cv::Vec3d sum(0, 0, 0);
  int n = 0;
  for (int yy = y - half; yy <= y + half; ++yy)
    for (int xx = x - half; xx <= x + half; ++xx) {
      const cv::Vec3b p = image.at<cv::Vec3b>(yy, xx);
      if (IsWhite(p)) continue;
      sum += cv::Vec3d(p[0], p[1], p[2]);
      ++n;
    }
  return n ? sum / n : sum;
}

// ---- colours ----

TEST(RenderTest, RainbowRunsFromBlueToRed) {
  EXPECT_EQ(RainbowBgr(0.0), (std::array<uint8_t, 3>{255, 0, 0}));     // blue
  EXPECT_EQ(RainbowBgr(0.5), (std::array<uint8_t, 3>{0, 255, 0}));     // green
  EXPECT_EQ(RainbowBgr(1.0), (std::array<uint8_t, 3>{0, 0, 255}));     // red
  EXPECT_EQ(RainbowBgr(0.25), (std::array<uint8_t, 3>{255, 255, 0}));  // cyan
  EXPECT_EQ(RainbowBgr(0.75), (std::array<uint8_t, 3>{0, 255, 255}));  // yellow
  EXPECT_EQ(RainbowBgr(-3.0), RainbowBgr(0.0));
  EXPECT_EQ(RainbowBgr(7.0), RainbowBgr(1.0));
}

// ---- framing and shape ----

TEST(RenderTest, SingleVoxelIsDrawnAtTheCentre) {
  for (const RenderView view : {RenderView::kIso, RenderView::kTop, RenderView::kFront}) {
    const cv::Mat image = RenderVoxels({{{5.0, -3.0, 1.0}, kVoxelM}}, Square(view));
    ASSERT_EQ(image.type(), CV_8UC3);
    ASSERT_EQ(image.cols, kSide);
    ASSERT_EQ(image.rows, kSide);
    EXPECT_FALSE(IsWhite(image.at<cv::Vec3b>(kSide / 2, kSide / 2)));
    EXPECT_TRUE(IsWhite(image.at<cv::Vec3b>(2, 2)));  // framed with a margin
    EXPECT_TRUE(IsWhite(image.at<cv::Vec3b>(kSide - 3, kSide - 3)));
    EXPECT_GT(Painted(image), kSide * kSide / 3);  // the bounding box fills the frame
  }
}

TEST(RenderTest, LowVoxelIsBlueAndHighVoxelRed) {
  // Side by side along x, seen from the front: the left one low, the right one high.
  const std::vector<RenderVoxel> voxels = {{{0.0, 0.0, 0.0}, 1.0}, {{2.0, 0.0, 2.0}, 1.0}};
  const cv::Mat image = RenderVoxels(voxels, Square(RenderView::kFront));
  // Scene 3 x 3 m framed in 90 % of 400 px: 120 px per metre, centred on (1, 1).
  const cv::Vec3d low = MeanPainted(image, kSide / 2 - 120, kSide / 2 + 120);
  const cv::Vec3d high = MeanPainted(image, kSide / 2 + 120, kSide / 2 - 120);
  EXPECT_GT(low[0], 100.0);  // BGR
  EXPECT_LT(low[2], 20.0);
  EXPECT_GT(high[2], 100.0);
  EXPECT_LT(high[0], 20.0);
  EXPECT_TRUE(IsWhite(image.at<cv::Vec3b>(kSide / 2 - 120, kSide / 2 - 120)));  // above the low one: empty
}

TEST(RenderTest, TopViewOfAnLShape) {
  // Cells (0,0) (1,0) (2,0) (0,1) (0,2) of a 3 x 3 grid of 1 m voxels: an L.
  const std::vector<std::pair<int, int>> filled = {{0, 0}, {1, 0}, {2, 0}, {0, 1}, {0, 2}};
  std::vector<RenderVoxel> voxels;
  for (const auto& [i, j] : filled) voxels.push_back({{i + 0.5, j + 0.5, 0.5}, 1.0});
  const cv::Mat image = RenderVoxels(voxels, Square(RenderView::kTop));
  // 3 m in 90 % of 400 px: 120 px per cell, +x right, +y up, centred on (1.5, 1.5).
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) {
      const cv::Vec3b p = image.at<cv::Vec3b>(kSide / 2 - 120 * (j - 1), kSide / 2 + 120 * (i - 1));
      const bool expected = std::find(filled.begin(), filled.end(), std::make_pair(i, j)) != filled.end();
      EXPECT_EQ(!IsWhite(p), expected) << "cell " << i << "," << j;
    }
  }
  // From above only top faces show: one colour, one shade, with darker outlines between cells.
  const cv::Vec3b centre = image.at<cv::Vec3b>(kSide / 2 + 120, kSide / 2 - 120);
  EXPECT_EQ(image.at<cv::Vec3b>(kSide / 2 + 120, kSide / 2 + 120), centre);
}

TEST(RenderTest, FrontViewShowsTheHeight) {
  // A 1 x 1 x 3 column: from the front it is three times as tall as wide.
  std::vector<RenderVoxel> voxels;
  for (int k = 0; k < 3; ++k) voxels.push_back({{0.05, 0.05, 0.05 + kVoxelM * k}, kVoxelM});
  const cv::Mat image = RenderVoxels(voxels, Square(RenderView::kFront));
  int x_lo = kSide, x_hi = -1, y_lo = kSide, y_hi = -1;
  for (int y = 0; y < image.rows; ++y)
    for (int x = 0; x < image.cols; ++x) {
      if (IsWhite(image.at<cv::Vec3b>(y, x))) continue;
      x_lo = std::min(x_lo, x), x_hi = std::max(x_hi, x), y_lo = std::min(y_lo, y), y_hi = std::max(y_hi, y);
    }
  const cv::Rect box(x_lo, y_lo, x_hi - x_lo + 1, y_hi - y_lo + 1);
  EXPECT_NEAR(static_cast<double>(box.height) / box.width, 3.0, 0.1);
  EXPECT_NEAR(box.height, 0.9 * kSide, 3);
}

TEST(RenderTest, PerspectiveAndCustomAnglesRender) {
  std::vector<RenderVoxel> voxels;
  for (int i = 0; i < 10; ++i)
    for (int j = 0; j < 10; ++j)
      voxels.push_back({{0.05 + 0.1 * i, 0.05 + 0.1 * j, 0.05 * (i + j)}, kVoxelM});
  RenderOptions o = Square(RenderView::kIso);
  o.perspective = true;
  o.azimuth_deg = 30.0;
  o.elevation_deg = 60.0;
  const cv::Mat image = RenderVoxels(voxels, o);
  EXPECT_GT(Painted(image), kSide * kSide / 10);  // a tilted staircase: part of its bounding box
  EXPECT_FALSE(IsWhite(image.at<cv::Vec3b>(kSide / 2, kSide / 2)));
}

TEST(RenderTest, FixedZRangeClampsColours) {
  RenderOptions o = Square(RenderView::kTop);
  o.z_min_m = 10.0;
  o.z_max_m = 20.0;
  const cv::Mat below = RenderVoxels({{{0, 0, 0}, 1.0}}, o);  // below the range: blue
  EXPECT_EQ(below.at<cv::Vec3b>(kSide / 2, kSide / 2), cv::Vec3b(255, 0, 0));
  o.z_min_m = -20.0;
  o.z_max_m = -10.0;
  const cv::Mat above = RenderVoxels({{{0, 0, 0}, 1.0}}, o);  // above: red
  EXPECT_EQ(above.at<cv::Vec3b>(kSide / 2, kSide / 2), cv::Vec3b(0, 0, 255));
}

TEST(RenderTest, LegendBarSitsRightOfTheScene) {
  RenderOptions o = Square(RenderView::kTop);
  o.width_px = 600;
  o.legend = true;
  const cv::Mat image = RenderVoxels({{{0, 0, 0}, 1.0}, {{0, 0, 3}, 1.0}}, o);
  // The bar's colours run from red at the top to blue at the bottom, in the right third.
  bool saw_red = false, saw_blue = false;
  for (int x = 400; x < 600; ++x) {
    const cv::Vec3b top = image.at<cv::Vec3b>(kSide / 10 + 2, x);
    const cv::Vec3b bottom = image.at<cv::Vec3b>(kSide - kSide / 10 - 2, x);
    saw_red |= top[2] > 200 && top[0] < 50;
    saw_blue |= bottom[0] > 200 && bottom[2] < 50;
  }
  EXPECT_TRUE(saw_red);
  EXPECT_TRUE(saw_blue);
}

TEST(RenderTest, PngRoundTrips) {
  const cv::Mat image = RenderVoxels({{{0, 0, 0}, 1.0}}, Square(RenderView::kIso));
  const std::string png = EncodePng(image);
  ASSERT_GT(png.size(), 8u);
  EXPECT_EQ(png.substr(1, 3), "PNG");
  const cv::Mat decoded = cv::imdecode(std::vector<uint8_t>(png.begin(), png.end()), cv::IMREAD_COLOR);
  ASSERT_FALSE(decoded.empty());
  EXPECT_EQ(cv::norm(decoded, image, cv::NORM_INF), 0.0);
}

// ---- bad input ----

TEST(RenderTest, EmptyInputIsAnError) { EXPECT_THROW((void)RenderVoxels({}, RenderOptions{}), InputError); }

TEST(RenderTest, BadVoxelsAndOptionsAreErrors) {
  const std::vector<RenderVoxel> one = {{{0, 0, 0}, 1.0}};
  EXPECT_THROW((void)RenderVoxels({{{0, 0, 0}, 0.0}}, RenderOptions{}), InputError);
  EXPECT_THROW((void)RenderVoxels({{{0, 0, std::nan("")}, 1.0}}, RenderOptions{}), InputError);
  const auto expect_bad = [&](auto mutate) {
    RenderOptions o;
    mutate(o);
    EXPECT_THROW((void)RenderVoxels(one, o), InputError);
  };
  expect_bad([](RenderOptions& o) { o.width_px = 8; });
  expect_bad([](RenderOptions& o) { o.height_px = 100000; });
  expect_bad([](RenderOptions& o) { o.elevation_deg = 91.0; });
  expect_bad([](RenderOptions& o) { o.azimuth_deg = std::nan(""); });
  expect_bad([](RenderOptions& o) {
    o.z_min_m = 2.0;
    o.z_max_m = 1.0;
  });
}

}  // namespace
}  // namespace mapfuse::tools
