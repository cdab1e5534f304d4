// AlignCloud: a sampled room and the real office scan moved by a known small motion are put back,
// with ICP and GICP; too few points and bad options are refused.
#include "mapfuse/core/align.h"

#include <gtest/gtest.h>
#include <pcl/io/pcd_io.h>
#include <pcl/point_cloud.h>
#include <pcl/point_types.h>

#include <array>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <limits>
#include <numbers>
#include <string>
#include <vector>

#include "mapfuse/core/error.h"
#include "mapfuse/core/mesh.h"
#include "testing/data_dir.h"
#include "testing/expect_error.h"

namespace mapfuse::core {
namespace {

constexpr double kDegree = std::numbers::pi / 180.0;
constexpr double kTranslationTolM = 0.01;
constexpr double kRotationTolRad = 0.5 * kDegree;
constexpr double kMinInlierRatio = 0.95;
const Eigen::Vector3d kRoomSize(4.0, 3.0, 2.5);
constexpr double kTargetSpacingM = 0.1;
constexpr double kSourceSpacingM = 0.07;  // another sampling: no point has an exact twin

/// 5 cm and 3 degrees, about an axis that is not a coordinate axis.
Eigen::Isometry3d SmallMotion() {
  Eigen::Isometry3d t = Eigen::Isometry3d::Identity();
  t.linear() =
      Eigen::AngleAxisd(3.0 * kDegree, Eigen::Vector3d(0.2, -0.3, 1.0).normalized()).toRotationMatrix();
  t.translation() = Eigen::Vector3d(0.03, -0.03, 0.025).normalized() * 0.05;
  return t;
}

/// Walls, floor and ceiling of a room with a cupboard in a corner (so that the room is not symmetric).
TriangleMesh Room() {
  TriangleMesh mesh;
  auto add_box = [&](const Eigen::Vector3d& min, const Eigen::Vector3d& max) {
    const auto o = static_cast<uint32_t>(mesh.vertices.size());
    for (int i = 0; i < 8; ++i)
      mesh.vertices.emplace_back(i & 1 ? max.x() : min.x(), i & 2 ? max.y() : min.y(),
                                 i & 4 ? max.z() : min.z());
    for (const auto& t : std::vector<std::array<uint32_t, 3>>{{0, 1, 3},
                                                              {0, 3, 2},
                                                              {4, 5, 7},
                                                              {4, 7, 6},
                                                              {0, 1, 5},
                                                              {0, 5, 4},
                                                              {2, 3, 7},
                                                              {2, 7, 6},
                                                              {0, 2, 6},
                                                              {0, 6, 4},
                                                              {1, 3, 7},
                                                              {1, 7, 5}})
      mesh.triangles.push_back({o + t[0], o + t[1], o + t[2]});
  };
  add_box(Eigen::Vector3d::Zero(), kRoomSize);
  add_box({0.0, 0.0, 0.0}, {0.6, 1.2, 1.8});
  return mesh;
}

Points3f Moved(const Points3f& points, const Eigen::Isometry3d& t) {
  Points3f out;
  out.reserve(points.size());
  for (const Eigen::Vector3f& p : points) out.push_back((t * p.cast<double>()).cast<float>());
  return out;
}

/// Expects `correction` to undo `motion` (source = motion * target, so correction ≈ motion^-1).
void ExpectRecovered(const AlignResult& r, const Eigen::Isometry3d& motion) {
  const Eigen::Isometry3d residual = r.correction * motion;
  EXPECT_LT(residual.translation().norm(), kTranslationTolM) << residual.matrix();
  EXPECT_LT(Eigen::AngleAxisd(residual.linear()).angle(), kRotationTolRad) << residual.matrix();
  EXPECT_GT(r.inlier_ratio, kMinInlierRatio);
  EXPECT_TRUE(r.converged);
  EXPECT_GE(r.fitness_m2, 0.0);
  // The correction is a proper rotation, not PCL's float matrix.
  EXPECT_NEAR(r.correction.linear().determinant(), 1.0, 1e-9);
  EXPECT_TRUE((r.correction.linear() * r.correction.linear().transpose()).isIdentity(1e-9));
}

// ---- a sampled room ----

class AlignRoomTest : public ::testing::TestWithParam<AlignMethod> {};

TEST_P(AlignRoomTest, RecoversASmallRigidMotion) {
  const Points3f target = SampleSurface(Room(), kTargetSpacingM);
  const Points3f source = Moved(SampleSurface(Room(), kSourceSpacingM), SmallMotion());
  AlignOptions options;
  options.method = GetParam();
  const AlignResult r = AlignCloud(source, target, options);
  ExpectRecovered(r, SmallMotion());
  EXPECT_EQ(r.source_points, source.size());
  EXPECT_EQ(r.target_points, target.size());
  EXPECT_LT(r.fitness_m2, kTargetSpacingM * kTargetSpacingM);
}

TEST_P(AlignRoomTest, DownsamplesBothClouds) {
  constexpr double kLeafM = 0.1;
  const Points3f target = SampleSurface(Room(), kTargetSpacingM / 2);
  const Points3f source = Moved(SampleSurface(Room(), kSourceSpacingM / 2), SmallMotion());
  AlignOptions options;
  options.method = GetParam();
  options.downsample_m = kLeafM;
  const AlignResult r = AlignCloud(source, target, options);
  EXPECT_LT(r.source_points, source.size() / 4);
  EXPECT_LT(r.target_points, target.size() / 4);
  if (GetParam() == AlignMethod::kGicp) {
    ExpectRecovered(r, SmallMotion());
  } else {
    // Point-to-point ICP on 10 cm samples settles where the samples, not the walls, fit best (about
    // 3 cm and 1 degree off here): within half a leaf, better than the 5 cm, 3 degree start.
    const Eigen::Isometry3d residual = r.correction * SmallMotion();
    EXPECT_LT(residual.translation().norm(), kLeafM / 2);
    EXPECT_LT(Eigen::AngleAxisd(residual.linear()).angle(), 2.0 * kDegree);
    EXPECT_GT(r.inlier_ratio, kMinInlierRatio);
  }
}

TEST_P(AlignRoomTest, AlignedCloudsNeedNoCorrection) {
  const Points3f cloud = SampleSurface(Room(), kTargetSpacingM);
  AlignOptions options;
  options.method = GetParam();
  const AlignResult r = AlignCloud(cloud, cloud, options);
  ExpectRecovered(r, Eigen::Isometry3d::Identity());
  EXPECT_DOUBLE_EQ(r.inlier_ratio, 1.0);
  EXPECT_NEAR(r.fitness_m2, 0.0, 1e-8);
}

TEST_P(AlignRoomTest, FarCloudHasNoInliers) {
  // 10 m away with 25 cm correspondences: nothing to pair, nothing converges, nothing is an inlier.
  const Points3f target = SampleSurface(Room(), kTargetSpacingM);
  Eigen::Isometry3d far = Eigen::Isometry3d::Identity();
  far.translation() = Eigen::Vector3d(10.0, 0.0, 0.0);
  AlignOptions options;
  options.method = GetParam();
  const AlignResult r = AlignCloud(Moved(target, far), target, options);
  EXPECT_FALSE(r.converged);
  EXPECT_TRUE(r.correction.matrix().allFinite());
  EXPECT_EQ(r.inlier_ratio, 0.0);
  EXPECT_DOUBLE_EQ(r.fitness_m2, options.max_correspondence_m * options.max_correspondence_m);
}

INSTANTIATE_TEST_SUITE_P(Align, AlignRoomTest, ::testing::Values(AlignMethod::kIcp, AlignMethod::kGicp),
                         [](const auto& info) { return info.param == AlignMethod::kIcp ? "Icp" : "Gicp"; });

// ---- the real office scan ----

class AlignOfficeTest : public ::testing::TestWithParam<AlignMethod> {};

TEST_P(AlignOfficeTest, RecoversASmallRigidMotionOfTheRealScan) {
  const std::filesystem::path path = MAPFUSE_REQUIRE_DATA("pcl-office/office1.pcd");
  pcl::PointCloud<pcl::PointXYZ> cloud;
  ASSERT_EQ(pcl::io::loadPCDFile(path.string(), cloud), 0);
  Points3f target;
  for (const pcl::PointXYZ& p : cloud) target.emplace_back(p.x, p.y, p.z);  // NaNs included: dropped
  const Points3f source = Moved(target, SmallMotion());
  AlignOptions options;
  options.method = GetParam();
  options.downsample_m = 0.05;
  const auto start = std::chrono::steady_clock::now();
  const AlignResult r = AlignCloud(source, target, options);
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  ExpectRecovered(r, SmallMotion());
  RecordProperty("align_seconds", std::to_string(seconds));
  std::printf("office1 (%zu -> %zu source, %zu target points): %.3f s\n", target.size(), r.source_points,
              r.target_points, seconds);
}

INSTANTIATE_TEST_SUITE_P(Align, AlignOfficeTest, ::testing::Values(AlignMethod::kIcp, AlignMethod::kGicp),
                         [](const auto& info) { return info.param == AlignMethod::kIcp ? "Icp" : "Gicp"; });

// ---- malformed input ----

TEST(AlignTest, TooFewPointsFail) {
  const Points3f cloud = SampleSurface(Room(), kTargetSpacingM);
  const Points3f nine(cloud.begin(), cloud.begin() + 9);
  testing::ExpectReason([&] { (void)AlignCloud(nine, cloud, {}); }, "alignment_failed");
  testing::ExpectReason([&] { (void)AlignCloud(cloud, nine, {}); }, "alignment_failed");
  testing::ExpectReason([&] { (void)AlignCloud({}, {}, {}); }, "alignment_failed");
  // Non-finite points do not count, and neither do points merged by the downsampling.
  Points3f nan_cloud(100, Eigen::Vector3f::Constant(std::numeric_limits<float>::quiet_NaN()));
  nan_cloud.insert(nan_cloud.end(), nine.begin(), nine.end());
  testing::ExpectReason([&] { (void)AlignCloud(nan_cloud, cloud, {}); }, "alignment_failed");
  AlignOptions coarse;
  coarse.downsample_m = 10.0;
  testing::ExpectReason([&] { (void)AlignCloud(cloud, cloud, coarse); }, "alignment_failed");
}

TEST(AlignTest, BadOptionsAreInvalidParameter) {
  const Points3f cloud = SampleSurface(Room(), kTargetSpacingM);
  const auto expect_bad = [&](auto mutate) {
    AlignOptions o;
    mutate(o);
    testing::ExpectReason([&] { (void)AlignCloud(cloud, cloud, o); }, "invalid_parameter");
  };
  expect_bad([](AlignOptions& o) { o.max_correspondence_m = 0.0; });
  expect_bad([](AlignOptions& o) { o.max_correspondence_m = -1.0; });
  expect_bad([](AlignOptions& o) { o.max_correspondence_m = std::nan(""); });
  expect_bad([](AlignOptions& o) { o.max_correspondence_m = std::numeric_limits<double>::infinity(); });
  expect_bad([](AlignOptions& o) { o.max_iterations = 0; });
  expect_bad([](AlignOptions& o) { o.max_iterations = 1001; });
  expect_bad([](AlignOptions& o) { o.downsample_m = -0.1; });
  expect_bad([](AlignOptions& o) { o.downsample_m = 0.0001; });
  expect_bad([](AlignOptions& o) { o.downsample_m = 11.0; });
  expect_bad([](AlignOptions& o) { o.downsample_m = std::nan(""); });
  expect_bad([](AlignOptions& o) { o.method = static_cast<AlignMethod>(7); });
  // Bad options are reported before the clouds are looked at.
  AlignOptions o;
  o.max_iterations = 0;
  testing::ExpectReason([&] { (void)AlignCloud({}, {}, o); }, "invalid_parameter");
}

}  // namespace
}  // namespace mapfuse::core
