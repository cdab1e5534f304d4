#include "mapfuse/core/sensor.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include "mapfuse/core/error.h"
#include "mapfuse/core/occupancy_map.h"
#include "testing/data_dir.h"
#include "testing/expect_error.h"

namespace mapfuse::core {
namespace {

constexpr float kTumDepthScale = 5000.0f;  // raw units per metre (TUM, Open3D)
constexpr const char* kTumDepth = "open3d-tum-frame/TUM_depth.png";
// open3d-tum-frame/SOURCE.md: 248250 valid pixels, min 7320, median 12075.
constexpr size_t kTumValidPixels = 248250;
constexpr double kTumMinZ = 7320.0 / 5000.0;
constexpr double kTumMedianZ = 12075.0 / 5000.0;
constexpr float kPi = 3.14159265f;

using testing::ExpectReason;

cv::Mat ReadDepth(const std::filesystem::path& path) {
  cv::Mat depth = cv::imread(path.string(), cv::IMREAD_UNCHANGED);
  EXPECT_EQ(depth.type(), CV_16UC1);
  EXPECT_TRUE(depth.isContinuous());
  return depth;
}

const uint16_t* Pixels(const cv::Mat& depth) { return depth.ptr<uint16_t>(0); }

size_t CountDepth(const cv::Mat& depth, int stride, float min_z) {
  size_t n = 0;
  for (int v = 0; v < depth.rows; v += stride) {
    for (int u = 0; u < depth.cols; u += stride) {
      const uint16_t d = depth.at<uint16_t>(v, u);
      n += d != 0 && static_cast<float>(d) / kTumDepthScale >= min_z;
    }
  }
  return n;
}

TEST(BackProjectTest, RealTumFrameGivesOnePointPerValidPixel) {
  const cv::Mat depth = ReadDepth(MAPFUSE_REQUIRE_DATA(kTumDepth));
  const CameraIntrinsics K;  // TUM ROS default, 640 x 480
  ASSERT_EQ(depth.cols, static_cast<int>(K.width));
  ASSERT_EQ(depth.rows, static_cast<int>(K.height));
  const Points3f points_camera = BackProject(Pixels(depth), K.width, K.height, K, kTumDepthScale, {});
  EXPECT_EQ(points_camera.size(), kTumValidPixels);
  EXPECT_EQ(static_cast<size_t>(cv::countNonZero(depth)), kTumValidPixels);

  std::vector<float> z;
  z.reserve(points_camera.size());
  for (const auto& p : points_camera) z.push_back(p.z());
  EXPECT_NEAR(*std::min_element(z.begin(), z.end()), kTumMinZ, 1e-6);
  std::nth_element(z.begin(), z.begin() + z.size() / 2, z.end());
  EXPECT_NEAR(z[z.size() / 2], kTumMedianZ, 1e-6);
}

TEST(BackProjectTest, RealTumPixelLandsWhereTheFormulaSays) {
  const cv::Mat depth = ReadDepth(MAPFUSE_REQUIRE_DATA(kTumDepth));
  constexpr int kU = 100, kV = 50;
  ASSERT_EQ(depth.at<uint16_t>(kV, kU), 10515);
  // z = 10515 / 5000 = 2.103; x = (100 - 319.5) * 2.103 / 525; y = (50 - 239.5) * 2.103 / 525.
  const Eigen::Vector3f expected(-0.87925428571f, -0.75908285714f, 2.103f);
  // Points come in row-major pixel order: the pixel's index is the number of valid pixels before it.
  const size_t index = static_cast<size_t>(cv::countNonZero(depth.rowRange(0, kV))) +
                       static_cast<size_t>(cv::countNonZero(depth.row(kV).colRange(0, kU)));
  const CameraIntrinsics K;
  const Points3f points_camera = BackProject(Pixels(depth), K.width, K.height, K, kTumDepthScale, {});
  ASSERT_LT(index, points_camera.size());
  EXPECT_NEAR((points_camera[index] - expected).norm(), 0.0f, 1e-5f);
}

TEST(BackProjectTest, StrideSamplesEveryNthPixelOfEveryNthRow) {
  const cv::Mat depth = ReadDepth(MAPFUSE_REQUIRE_DATA(kTumDepth));
  const CameraIntrinsics K;
  DepthOptions options;
  options.stride = 4;
  const Points3f points_camera = BackProject(Pixels(depth), K.width, K.height, K, kTumDepthScale, options);
  EXPECT_EQ(points_camera.size(), CountDepth(depth, 4, 0.0f));
  EXPECT_LT(points_camera.size(), kTumValidPixels / 10);
}

TEST(BackProjectTest, MinRangeDropsNearPixelsAndMaxRangeKeepsFarOnes) {
  const cv::Mat depth = ReadDepth(MAPFUSE_REQUIRE_DATA(kTumDepth));
  const CameraIntrinsics K;
  DepthOptions options;
  options.min_range_m = 2.0;
  options.max_range_m = 3.0;
  const Points3f points_camera = BackProject(Pixels(depth), K.width, K.height, K, kTumDepthScale, options);
  EXPECT_EQ(points_camera.size(), CountDepth(depth, 1, 2.0f));
  EXPECT_LT(points_camera.size(), kTumValidPixels);
  size_t beyond_max = 0;
  for (const auto& p : points_camera) {
    EXPECT_GE(p.z(), 2.0f);
    beyond_max += p.z() > 3.0f;
  }
  EXPECT_GT(beyond_max, 0u);  // kept: the fusion cuts their rays at max_range_m
}

TEST(BackProjectTest, SyntheticPixelsFollowTheOpticalFrame) {
  CameraIntrinsics K;
  K.fx = 500;
  K.fy = 400;
  K.cx = 2;
  K.cy = 1;
  K.width = 4;
  K.height = 3;
  // Row-major 4 x 3; raw units of 1 mm.
  const uint16_t depth[12] = {0, 0, 0, 0,     //
                              0, 0, 0, 1000,  //
                              0, 0, 0, 0};
  const Points3f points_camera = BackProject(depth, 4, 3, K, 1000.0f, {});
  ASSERT_EQ(points_camera.size(), 1u);
  // u = 3, v = 1, z = 1 m: right of the centre (+x), on the centre row (y = 0).
  EXPECT_FLOAT_EQ(points_camera[0].x(), (3.0f - 2.0f) / 500.0f);
  EXPECT_FLOAT_EQ(points_camera[0].y(), 0.0f);
  EXPECT_FLOAT_EQ(points_camera[0].z(), 1.0f);
}

TEST(LaserToPointsTest, BeamsGoCounterClockwiseFromX) {
  LaserScan scan;
  scan.angle_min = -kPi / 2;
  scan.angle_increment = kPi / 2;
  scan.range_min = 0.1f;
  scan.range_max = 10.0f;
  scan.ranges = {1.0f, 2.0f, 3.0f};
  const ScanPoints scan_points = LaserToPoints(scan, 0.0);
  ASSERT_EQ(scan_points.points_sensor.size(), 3u);
  EXPECT_NEAR((scan_points.points_sensor[0] - Eigen::Vector3f(0, -1, 0)).norm(), 0.0f, 1e-6f);
  EXPECT_NEAR((scan_points.points_sensor[1] - Eigen::Vector3f(2, 0, 0)).norm(), 0.0f, 1e-6f);
  EXPECT_NEAR((scan_points.points_sensor[2] - Eigen::Vector3f(0, 3, 0)).norm(), 0.0f, 1e-6f);
  EXPECT_DOUBLE_EQ(scan_points.max_range_m, 10.0);
}

TEST(LaserToPointsTest, MaxRangeBeamsBecomePointsBeyondTheCut) {
  LaserScan scan;
  scan.angle_increment = 0.5f;
  scan.range_max = 5.0f;
  scan.ranges = {5.0f, 7.0f, 2.0f};
  ScanPoints scan_points = LaserToPoints(scan, 0.0);
  ASSERT_EQ(scan_points.points_sensor.size(), 3u);
  EXPECT_DOUBLE_EQ(scan_points.max_range_m, 5.0);
  EXPECT_NEAR(scan_points.points_sensor[0].norm(), 6.0f, 1e-5f);
  EXPECT_NEAR(scan_points.points_sensor[1].norm(), 6.0f, 1e-5f);
  EXPECT_NEAR(scan_points.points_sensor[2].norm(), 2.0f, 1e-5f);

  // A shorter sensor limit wins over the scan's range_max.
  scan_points = LaserToPoints(scan, 4.0);
  EXPECT_DOUBLE_EQ(scan_points.max_range_m, 4.0);
  EXPECT_NEAR(scan_points.points_sensor[0].norm(), 5.0f, 1e-5f);
  EXPECT_NEAR(scan_points.points_sensor[1].norm(), 5.0f, 1e-5f);
  EXPECT_NEAR(scan_points.points_sensor[2].norm(), 2.0f, 1e-5f);
}

TEST(LaserToPointsTest, WithoutLimitsRangesAreKeptAsTheyAre) {
  LaserScan scan;
  scan.angle_increment = 0.1f;
  scan.range_max = std::numeric_limits<float>::infinity();
  scan.ranges = {50.0f, 1000.0f};
  const ScanPoints scan_points = LaserToPoints(scan, 0.0);
  EXPECT_DOUBLE_EQ(scan_points.max_range_m, -1.0);
  ASSERT_EQ(scan_points.points_sensor.size(), 2u);
  EXPECT_NEAR(scan_points.points_sensor[1].norm(), 1000.0f, 1e-3f);
}

TEST(LaserToPointsTest, NoReturnsAreDropped) {
  LaserScan scan;
  scan.angle_increment = 0.01f;
  scan.range_min = 0.5f;
  scan.range_max = 30.0f;
  scan.ranges = {std::numeric_limits<float>::quiet_NaN(), std::numeric_limits<float>::infinity(),
                 -std::numeric_limits<float>::infinity(), 0.2f, 1.0f};
  const ScanPoints scan_points = LaserToPoints(scan, 0.0);
  ASSERT_EQ(scan_points.points_sensor.size(), 1u);
  // The kept beam is the fifth one: its angle is 4 increments.
  EXPECT_NEAR(std::atan2(scan_points.points_sensor[0].y(), scan_points.points_sensor[0].x()), 0.04f, 1e-6f);
}

TEST(LaserToPointsTest, MaxRangeBeamClearsTheRayWithoutAnEndPoint) {
  LaserScan scan;
  scan.angle_increment = 0.1f;
  scan.range_max = 2.0f;
  scan.ranges = {2.0f};
  const ScanPoints scan_points = LaserToPoints(scan, 0.0);
  OccupancyMap::Options options;
  options.resolution_m = 0.1;
  OccupancyMap map(options);
  map.InsertPointCloud(scan_points.points_sensor, Eigen::Vector3f::Zero(), scan_points.max_range_m);
  EXPECT_EQ(map.QueryPoint({1.75, 0.0, 0.0}).state, VoxelState::kFree);
  EXPECT_EQ(map.QueryPoint({2.95, 0.0, 0.0}).state, VoxelState::kUnknown);
  EXPECT_EQ(map.QueryPoint({3.05, 0.0, 0.0}).state, VoxelState::kUnknown);
}

TEST(TransformTest, MapsPointsIntoTheTargetFrame) {
  const Pose3 T_map_sensor = PoseFromArray({1.0, 2.0, 3.0, 0.0, 0.0, std::sqrt(0.5), std::sqrt(0.5)});
  const Points3f points_sensor = {{1, 0, 0}, {0, 1, 0}, {0, 0, 1}};
  const Points3f points_map = Transform(points_sensor, T_map_sensor);
  ASSERT_EQ(points_map.size(), 3u);
  EXPECT_NEAR((points_map[0] - Eigen::Vector3f(1, 3, 3)).norm(), 0.0f, 1e-6f);
  EXPECT_NEAR((points_map[1] - Eigen::Vector3f(0, 2, 3)).norm(), 0.0f, 1e-6f);
  EXPECT_NEAR((points_map[2] - Eigen::Vector3f(1, 2, 4)).norm(), 0.0f, 1e-6f);
  EXPECT_TRUE(Transform({}, T_map_sensor).empty());
}

// ---- malformed input ----

TEST(BackProjectTest, RejectsWrongSizesAndBadScales) {
  const CameraIntrinsics K;
  const std::vector<uint16_t> depth(static_cast<size_t>(K.width) * K.height, 1000);
  ExpectReason([&] { (void)BackProject(depth.data(), 320, 240, K, 1000.0f, {}); }, "wrong_image_size");
  ExpectReason([&] { (void)BackProject(depth.data(), K.height, K.width, K, 1000.0f, {}); },
               "wrong_image_size");
  for (float scale :
       {0.0f, -1.0f, std::numeric_limits<float>::quiet_NaN(), std::numeric_limits<float>::infinity()}) {
    ExpectReason([&] { (void)BackProject(depth.data(), K.width, K.height, K, scale, {}); }, "invalid_frame");
  }
  DepthOptions options;
  options.stride = 0;
  ExpectReason([&] { (void)BackProject(depth.data(), K.width, K.height, K, 1000.0f, options); },
               "invalid_sensor");
  options = {};
  options.min_range_m = 2.0;
  options.max_range_m = 1.0;
  ExpectReason([&] { (void)BackProject(depth.data(), K.width, K.height, K, 1000.0f, options); },
               "invalid_sensor");
  options = {};
  options.min_range_m = std::numeric_limits<double>::quiet_NaN();
  ExpectReason([&] { (void)BackProject(depth.data(), K.width, K.height, K, 1000.0f, options); },
               "invalid_sensor");
}

TEST(CameraIntrinsicsTest, RejectsBadIntrinsics) {
  const auto with = [](auto change) {
    CameraIntrinsics K;
    change(K);
    return K;
  };
  EXPECT_NO_THROW(Validate(CameraIntrinsics{}));
  ExpectReason([&] { Validate(with([](CameraIntrinsics& k) { k.fx = 0; })); }, "invalid_intrinsics");
  ExpectReason([&] { Validate(with([](CameraIntrinsics& k) { k.fy = -5; })); }, "invalid_intrinsics");
  ExpectReason([&] { Validate(with([](CameraIntrinsics& k) { k.cx = std::nan(""); })); },
               "invalid_intrinsics");
  ExpectReason([&] { Validate(with([](CameraIntrinsics& k) { k.width = 0; })); }, "invalid_intrinsics");
  ExpectReason([&] { Validate(with([](CameraIntrinsics& k) { k.height = 4097; })); }, "invalid_intrinsics");
}

TEST(LaserToPointsTest, RejectsBadScans) {
  const auto with = [](auto change) {
    LaserScan scan;
    scan.angle_increment = 0.01f;
    scan.range_max = 10.0f;
    scan.ranges = {1.0f};
    change(scan);
    return scan;
  };
  const float nan = std::numeric_limits<float>::quiet_NaN();
  EXPECT_NO_THROW((void)LaserToPoints(with([](LaserScan&) {}), 0.0));
  ExpectReason([&] { (void)LaserToPoints(with([&](LaserScan& s) { s.angle_min = nan; }), 0.0); },
               "invalid_frame");
  ExpectReason([&] { (void)LaserToPoints(with([](LaserScan& s) { s.angle_increment = 0; }), 0.0); },
               "invalid_frame");
  ExpectReason([&] { (void)LaserToPoints(with([](LaserScan& s) { s.range_min = -1; }), 0.0); },
               "invalid_frame");
  ExpectReason([&] { (void)LaserToPoints(with([](LaserScan& s) { s.range_max = 0; }), 0.0); },
               "invalid_frame");
  ExpectReason([&] { (void)LaserToPoints(with([&](LaserScan& s) { s.range_max = nan; }), 0.0); },
               "invalid_frame");
  ExpectReason([&] { (void)LaserToPoints(with([](LaserScan& s) { s.ranges.assign(100001, 1.0f); }), 0.0); },
               "invalid_frame");
  ExpectReason([&] { (void)LaserToPoints(with([](LaserScan&) {}), -1.0); }, "invalid_sensor");
}

}  // namespace
}  // namespace mapfuse::core
