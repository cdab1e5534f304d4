#include "mapfuse/core/filters.h"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <map>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <random>
#include <tuple>

#include "mapfuse/core/error.h"
#include "mapfuse/core/occupancy_map.h"
#include "mapfuse/core/sensor.h"
#include "testing/data_dir.h"
#include "testing/expect_error.h"
#include "testing/room_sim.h"

namespace mapfuse::core {
namespace {

constexpr uint32_t kSeed = 42;
constexpr float kTumDepthScale = 5000.0f;
constexpr const char* kTumDepth = "open3d-tum-frame/TUM_depth.png";

using testing::ExpectReason;

// A square grid in the z = 0 plane, `side` points a side, with Gaussian noise on z.
Points3f NoisyPlane(std::mt19937& rng, int side, float spacing_m, float noise_m) {
  std::normal_distribution<float> noise(0.0f, noise_m);
  Points3f points;
  for (int i = 0; i < side; ++i) {
    for (int j = 0; j < side; ++j) points.emplace_back(i * spacing_m, j * spacing_m, noise(rng));
  }
  return points;
}

double MeanAbsZ(const Points3f& points) {
  double sum = 0.0;
  for (const auto& p : points) sum += std::abs(p.z());
  return sum / static_cast<double>(points.size());
}

// Cells as pcl::VoxelGrid computes them, floor(coordinate * (1 / leaf)) in float; as (z, y, x) so
// that the map's order is PCL's output order.
using CellKey = std::tuple<float, float, float>;
CellKey CellOf(const Eigen::Vector3f& p, float leaf_m) {
  const float inverse = 1.0f / leaf_m;
  return {std::floor(p.z() * inverse), std::floor(p.y() * inverse), std::floor(p.x() * inverse)};
}

// The centroid of every occupied cell, computed the slow obvious way, in PCL's order.
std::map<CellKey, Eigen::Vector3d> Centroids(const Points3f& points, float leaf_m) {
  std::map<CellKey, std::pair<Eigen::Vector3d, int>> sums;
  for (const auto& p : points) {
    auto& [sum, n] = sums.try_emplace(CellOf(p, leaf_m), Eigen::Vector3d::Zero(), 0).first->second;
    sum += p.cast<double>();
    ++n;
  }
  std::map<CellKey, Eigen::Vector3d> centroids;
  for (const auto& [cell, sum_n] : sums) centroids[cell] = sum_n.first / sum_n.second;
  return centroids;
}

// One output point per occupied cell: its centroid, cells ordered by z, y, x. (Looking a centroid's
// cell up from its coordinates would not do: float rounding puts some cells' points, and so their
// centroid, a hair across the geometric border.)
void ExpectOneCentroidPerCell(const Points3f& input, const Points3f& output, float leaf_m,
                              double tolerance_m) {
  const std::map<CellKey, Eigen::Vector3d> expected = Centroids(input, leaf_m);
  ASSERT_EQ(output.size(), expected.size());
  size_t i = 0;
  for (const auto& [cell, centroid] : expected) {
    EXPECT_LT((output[i].cast<double>() - centroid).norm(), tolerance_m) << "cell " << i;
    ++i;
  }
}

Points3f TumCloud() {
  const cv::Mat depth =
      cv::imread(::mapfuse::testing::FindData(kTumDepth).value().string(), cv::IMREAD_UNCHANGED);
  const CameraIntrinsics K;
  return BackProject(depth.ptr<uint16_t>(0), K.width, K.height, K, kTumDepthScale, {});
}

// A 640 x 480 frame of the furnished room (issue 11's thesis-chain input): Kinect noise, ranges to 7 m.
Points3f RoomFrame() {
  const auto room = ::mapfuse::testing::LargeFurnishedRoom();
  ::mapfuse::testing::DepthCameraSpec camera;
  camera.width_px = 640;
  camera.height_px = 480;
  const auto poses = ::mapfuse::testing::RoomTrajectory(room, 0, 8, 1.2, 20.0 * 3.14159265358979 / 180.0);
  return ::mapfuse::testing::RenderDepth(room, {poses[1]}, camera).front().points_map;
}

// Every `stride`-th point: PCL's k-d tree paths on a whole raw frame are slow for a unit test.
Points3f EveryNth(const Points3f& points, size_t stride) {
  Points3f out;
  for (size_t i = 0; i < points.size(); i += stride) out.push_back(points[i]);
  return out;
}

// Sets the fusion threads for a scope (the filters split their points over them).
class ScopedFusionThreads {
 public:
  explicit ScopedFusionThreads(size_t threads) { SetFusionThreads(threads); }
  ~ScopedFusionThreads() { SetFusionThreads(0); }
  ScopedFusionThreads(const ScopedFusionThreads&) = delete;
  ScopedFusionThreads& operator=(const ScopedFusionThreads&) = delete;
};

void ExpectBitIdentical(const Points3f& expected, const Points3f& actual) {
  ASSERT_EQ(actual.size(), expected.size());
  size_t differing = 0;
  for (size_t i = 0; i < actual.size(); ++i) differing += actual[i] != expected[i];
  EXPECT_EQ(differing, 0u);
}

// The thesis chain of issue 11: voxel grid 3 cm, SOR k = 8, MLS r = 6 cm.
constexpr double kThesisLeafM = 0.03;
constexpr int kThesisMeanK = 8;
constexpr double kThesisMlsRadiusM = 0.06;

TEST(PassThroughTest, KeepsPointsInTheInclusiveBox) {
  const Points3f points = {{0, 0, 0}, {1, 1, 1}, {1.01f, 0, 0}, {-1, -1, -1}, {0.5f, -0.5f, 2}};
  const Points3f inside = PassThrough(points, Eigen::Vector3f(-1, -1, -1), Eigen::Vector3f(1, 1, 1));
  ASSERT_EQ(inside.size(), 3u);
  EXPECT_EQ(inside[0], points[0]);
  EXPECT_EQ(inside[1], points[1]);
  EXPECT_EQ(inside[2], points[3]);
}

TEST(StatisticalOutlierTest, RemovesPlantedOutliersFromANoisyPlane) {
  std::mt19937 rng(kSeed);
  Points3f points = NoisyPlane(rng, 40, 0.02f, 0.002f);
  const size_t plane_size = points.size();
  std::uniform_real_distribution<float> xy(0.0f, 0.8f), z(0.3f, 0.6f);
  constexpr int kOutliers = 20;
  for (int i = 0; i < kOutliers; ++i) points.emplace_back(xy(rng), xy(rng), z(rng));

  FilterOptions options;
  options.statistical_outlier = FilterOptions::StatisticalOutlier{};  // mean_k 20, stddev_mul 1
  const Points3f filtered = ApplyCloudFilters(points, options);
  size_t outliers_left = 0;
  for (const auto& p : filtered) outliers_left += p.z() > 0.1f;
  EXPECT_EQ(outliers_left, 0u);
  EXPECT_GT(filtered.size(), plane_size * 85 / 100);
}

TEST(StatisticalOutlierTest, CloudsSmallerThanMeanKAreFiltered) {
  // PCL alone reads past its neighbour arrays here; k is clamped to size - 1.
  Points3f points = {{0, 0, 0},         {0.01f, 0, 0},       {0, 0.01f, 0},
                     {0.01f, 0.01f, 0}, {0.005f, 0.005f, 0}, {5, 5, 5}};
  FilterOptions options;
  options.statistical_outlier = FilterOptions::StatisticalOutlier{};
  const Points3f filtered = ApplyCloudFilters(points, options);
  EXPECT_EQ(filtered.size(), 5u);
  for (const auto& p : filtered) EXPECT_LT(p.norm(), 1.0f);
  // Under 3 points there is nothing to compare: kept as they are.
  EXPECT_EQ(ApplyCloudFilters({{0, 0, 0}, {9, 9, 9}}, options).size(), 2u);
}

TEST(VoxelGridTest, LeavesOnePointPerOccupiedLeaf) {
  // Points on a sphere: many leaves of the bounding box stay empty.
  std::mt19937 rng(kSeed);
  std::normal_distribution<float> gauss(0.0f, 1.0f);
  Points3f points;
  for (int i = 0; i < 50000; ++i)
    points.push_back(Eigen::Vector3f(gauss(rng), gauss(rng), gauss(rng)).normalized());
  FilterOptions options;
  options.voxel_grid = FilterOptions::VoxelGrid{.leaf_size_m = 0.1};
  const Points3f filtered = ApplyCloudFilters(points, options);
  EXPECT_LT(filtered.size(), points.size() / 10);
  ExpectOneCentroidPerCell(points, filtered, 0.1f, 1e-5);
}

TEST(VoxelGridTest, RealTumFrameLeavesOnePointPerOccupiedLeaf) {
  (void)MAPFUSE_REQUIRE_DATA(kTumDepth);
  const Points3f points_camera = TumCloud();
  FilterOptions options;
  options.voxel_grid = FilterOptions::VoxelGrid{.leaf_size_m = 0.05};
  const Points3f filtered = ApplyCloudFilters(points_camera, options);
  EXPECT_LT(filtered.size(), points_camera.size() / 5);
  ExpectOneCentroidPerCell(points_camera, filtered, 0.05f, 1e-5);
}

TEST(VoxelGridTest, VoxelCentroidsMatchesPclCellForCell) {
  (void)MAPFUSE_REQUIRE_DATA(kTumDepth);
  const Points3f points_camera = TumCloud();
  constexpr double kLeafM = 0.02;
  FilterOptions options;
  options.voxel_grid = FilterOptions::VoxelGrid{.leaf_size_m = kLeafM};
  const Points3f from_pcl = ApplyCloudFilters(points_camera, options);
  const Points3f ours = VoxelCentroids(points_camera, kLeafM);
  ASSERT_EQ(ours.size(), from_pcl.size());
  for (size_t i = 0; i < ours.size(); ++i) ASSERT_LT((ours[i] - from_pcl[i]).norm(), 1e-5f) << i;
}

TEST(VoxelGridTest, LargeExtentFallsBackToOwnGrid) {
  // 3 km x 3 km x 100 m at 1 cm leaves: ~9e13 cells, far past PCL's int32 index (PCL would warn and
  // return the input unfiltered).
  std::mt19937 rng(kSeed);
  std::uniform_int_distribution<int> cell_xy(0, 299999), cell_z(0, 9999);
  std::uniform_real_distribution<float> inside(0.3f, 0.7f);  // away from cell borders
  constexpr float kLeafM = 0.01f;
  constexpr int kClusters = 1000, kPerCluster = 10;
  Points3f points;
  for (int c = 0; c < kClusters; ++c) {
    const Eigen::Vector3f corner(cell_xy(rng) * kLeafM, cell_xy(rng) * kLeafM, cell_z(rng) * kLeafM);
    for (int i = 0; i < kPerCluster; ++i) {
      points.push_back(corner + kLeafM * Eigen::Vector3f(inside(rng), inside(rng), inside(rng)));
    }
  }
  FilterOptions options;
  options.voxel_grid = FilterOptions::VoxelGrid{.leaf_size_m = kLeafM};
  const Points3f filtered = ApplyCloudFilters(points, options);
  EXPECT_LE(filtered.size(), static_cast<size_t>(kClusters));
  EXPECT_GT(filtered.size(), static_cast<size_t>(kClusters) * 99 / 100);  // a few random cells coincide
  ExpectOneCentroidPerCell(points, filtered, kLeafM, 1e-3);
}

TEST(VoxelGridTest, FarFromTheOriginFallsBackToOwnGrid) {
  // Small extent, but floor(x / leaf) ~ 5e9 overflows PCL's int cast of the cell coordinates.
  constexpr float kLeafM = 0.001f;
  constexpr float kX = 5.0e6f;  // float spacing here is 0.5 m: each distinct x is its own cell
  const Points3f points = {{kX, 0, 0}, {kX, 0, 0}, {kX + 0.5f, 0, 0}, {kX + 1.0f, 0, 0}, {kX + 1.0f, 0, 0}};
  FilterOptions options;
  options.voxel_grid = FilterOptions::VoxelGrid{.leaf_size_m = kLeafM};
  const Points3f filtered = ApplyCloudFilters(points, options);
  ASSERT_EQ(filtered.size(), 3u);
  EXPECT_EQ(filtered[0].x(), kX);
  EXPECT_EQ(filtered[1].x(), kX + 0.5f);
  EXPECT_EQ(filtered[2].x(), kX + 1.0f);
}

TEST(MlsTest, SmoothsNoiseOffAPlane) {
  std::mt19937 rng(kSeed);
  const Points3f points = NoisyPlane(rng, 50, 0.01f, 0.005f);
  FilterOptions options;
  options.mls = FilterOptions::Mls{.search_radius_m = 0.05};
  const Points3f smoothed = ApplyCloudFilters(points, options);
  EXPECT_EQ(smoothed.size(), points.size());
  EXPECT_LT(MeanAbsZ(smoothed), 0.5 * MeanAbsZ(points));
}

TEST(MlsTest, UpsamplesOnTheLocalPlane) {
  std::mt19937 rng(kSeed);
  const Points3f points = NoisyPlane(rng, 30, 0.02f, 0.002f);
  FilterOptions options;
  options.mls =
      FilterOptions::Mls{.search_radius_m = 0.06, .upsampling_radius_m = 0.02, .upsampling_step_m = 0.01};
  const Points3f upsampled = ApplyCloudFilters(points, options);
  EXPECT_GT(upsampled.size(), 4 * points.size());
  EXPECT_LT(MeanAbsZ(upsampled), MeanAbsZ(points));
}

TEST(MlsTest, DropsPointsWithFewerThanThreeNeighbours) {
  std::mt19937 rng(kSeed);
  Points3f points = NoisyPlane(rng, 20, 0.01f, 0.001f);
  points.emplace_back(5.0f, 5.0f, 5.0f);
  FilterOptions options;
  options.mls = FilterOptions::Mls{.search_radius_m = 0.05};
  const Points3f smoothed = ApplyCloudFilters(points, options);
  EXPECT_EQ(smoothed.size(), points.size() - 1);
  for (const auto& p : smoothed) EXPECT_LT(p.norm(), 1.0f);
}

TEST(FiltersTest, RunsAllFiltersInOrder) {
  std::mt19937 rng(kSeed);
  Points3f points = NoisyPlane(rng, 60, 0.005f, 0.002f);
  for (auto& p : points) p.z() += 0.01f;  // mid-leaf, so the plane fills one layer of leaves
  points.emplace_back(0.1f, 0.1f, 0.5f);  // an outlier
  FilterOptions options;
  options.pass_through = FilterOptions::PassThrough{};  // not applied by ApplyCloudFilters
  options.pass_through->max = Eigen::Vector3f::Constant(-100.0f);
  options.pass_through->min = Eigen::Vector3f::Constant(-200.0f);
  options.statistical_outlier = FilterOptions::StatisticalOutlier{};
  options.voxel_grid = FilterOptions::VoxelGrid{.leaf_size_m = 0.02};
  options.mls = FilterOptions::Mls{.search_radius_m = 0.06};
  const Points3f filtered = ApplyCloudFilters(points, options);
  EXPECT_GT(filtered.size(), 100u);
  EXPECT_LE(filtered.size(), 15u * 15u);  // 0.3 m square, 2 cm leaves
  for (const auto& p : filtered) EXPECT_LT(std::abs(p.z() - 0.01f), 0.01f);
}

TEST(FiltersTest, EmptyInputGivesEmptyOutput) {
  FilterOptions options;
  options.statistical_outlier = FilterOptions::StatisticalOutlier{};
  options.voxel_grid = FilterOptions::VoxelGrid{};
  options.mls = FilterOptions::Mls{};
  EXPECT_TRUE(ApplyCloudFilters({}, options).empty());
  EXPECT_TRUE(ApplyCloudFilters({}, FilterOptions{}).empty());
  EXPECT_TRUE(VoxelCentroids({}, 0.1).empty());
}

TEST(FiltersTest, NonFinitePointsAreDropped) {
  const float nan = std::numeric_limits<float>::quiet_NaN();
  const Points3f points = {{nan, 0, 0}, {0, std::numeric_limits<float>::infinity(), 0}, {1, 2, 3}};
  EXPECT_EQ(ApplyCloudFilters(points, FilterOptions{}).size(), 1u);
  FilterOptions options;
  options.voxel_grid = FilterOptions::VoxelGrid{};
  const Points3f filtered = ApplyCloudFilters(points, options);
  ASSERT_EQ(filtered.size(), 1u);
  EXPECT_EQ(filtered[0], Eigen::Vector3f(1, 2, 3));
  EXPECT_TRUE(ApplyCloudFilters({{nan, nan, nan}}, options).empty());
}

// ---- against PCL's own classes (ApplyCloudFiltersWithPcl) on real and simulated frames ----

TEST(VoxelGridTest, MatchesPclBitForBitOnTheRoomFrame) {
  const Points3f frame = RoomFrame();
  for (const double leaf_m : {0.01, kThesisLeafM, 0.05}) {
    FilterOptions options;
    options.voxel_grid = FilterOptions::VoxelGrid{leaf_m};
    SCOPED_TRACE(leaf_m);
    ExpectBitIdentical(ApplyCloudFiltersWithPcl(frame, options), ApplyCloudFilters(frame, options));
  }
}

TEST(VoxelGridTest, MatchesPclBitForBitOnARealTumFrame) {
  (void)MAPFUSE_REQUIRE_DATA(kTumDepth);
  const Points3f points_camera = TumCloud();
  for (const double leaf_m : {0.005, 0.02, 0.05}) {
    FilterOptions options;
    options.voxel_grid = FilterOptions::VoxelGrid{leaf_m};
    SCOPED_TRACE(leaf_m);
    ExpectBitIdentical(ApplyCloudFiltersWithPcl(points_camera, options),
                       ApplyCloudFilters(points_camera, options));
  }
}

TEST(StatisticalOutlierTest, KeepsExactlyPclsPointsAfterTheVoxelGrid) {
  const Points3f frame = RoomFrame();
  for (const int mean_k : {1, kThesisMeanK, 30}) {
    for (const double stddev_mul : {0.5, 1.0, 2.0}) {
      FilterOptions options;
      options.voxel_grid = FilterOptions::VoxelGrid{kThesisLeafM};
      options.statistical_outlier = FilterOptions::StatisticalOutlier{mean_k, stddev_mul};
      SCOPED_TRACE(::testing::Message() << "mean_k " << mean_k << " stddev_mul " << stddev_mul);
      const Points3f ours = ApplyCloudFilters(frame, options);
      ExpectBitIdentical(ApplyCloudFiltersWithPcl(frame, options), ours);
      FilterOptions voxel_only;
      voxel_only.voxel_grid = options.voxel_grid;
      EXPECT_LT(ours.size(), ApplyCloudFilters(frame, voxel_only).size());  // it did remove some
    }
  }
}

TEST(StatisticalOutlierTest, KeepsExactlyPclsPointsOnARawTumFrame) {
  // No voxel grid first: the grid's cell is estimated from the cloud; the kept set must not care.
  (void)MAPFUSE_REQUIRE_DATA(kTumDepth);
  const Points3f points_camera = EveryNth(TumCloud(), 5);
  for (const int mean_k : {kThesisMeanK, 50}) {
    FilterOptions options;
    options.statistical_outlier = FilterOptions::StatisticalOutlier{mean_k, 1.0};
    SCOPED_TRACE(mean_k);
    ExpectBitIdentical(ApplyCloudFiltersWithPcl(points_camera, options),
                       ApplyCloudFilters(points_camera, options));
  }
}

TEST(StatisticalOutlierTest, SparseIsolatedPointsMatchPcl) {
  // Clusters far apart for the leaf: most k-th neighbours lie beyond the first block of cells, so the
  // search grows its rings (and reaches across empty cells).
  std::mt19937 rng(kSeed);
  std::uniform_real_distribution<float> box(-2.0f, 2.0f), jitter(-0.05f, 0.05f);
  Points3f points;
  for (int c = 0; c < 200; ++c) {
    const Eigen::Vector3f centre(box(rng), box(rng), box(rng));
    for (int i = 0; i < 1 + c % 7; ++i)
      points.push_back(centre + Eigen::Vector3f(jitter(rng), jitter(rng), jitter(rng)));
  }
  FilterOptions options;
  options.voxel_grid = FilterOptions::VoxelGrid{0.01};
  options.statistical_outlier = FilterOptions::StatisticalOutlier{6, 1.0};
  ExpectBitIdentical(ApplyCloudFiltersWithPcl(points, options), ApplyCloudFilters(points, options));
}

TEST(StatisticalOutlierTest, CloudsTooSpreadForTheGridMatchPcl) {
  // 1 mm leaves over 200 km: more cells than the grid takes (PCL's k-d tree runs instead).
  const Points3f points = {{0, 0, 0},    {0.01f, 0, 0},   {0, 0.01f, 0}, {0.01f, 0.01f, 0},
                           {2e5f, 0, 0}, {0.5f, 0.5f, 0}, {0.02f, 0, 0}, {0, 0.02f, 0}};
  FilterOptions options;
  options.voxel_grid = FilterOptions::VoxelGrid{0.001};
  options.statistical_outlier = FilterOptions::StatisticalOutlier{3, 1.0};
  ExpectBitIdentical(ApplyCloudFiltersWithPcl(points, options), ApplyCloudFilters(points, options));
}

// PCL's MLS on one thread (its output then in input order) against ours, point for point.
void ExpectMlsMatchesPcl(const Points3f& input, const FilterOptions& options, double tolerance_m) {
  Points3f expected;
  {
    ScopedFusionThreads one(1);
    expected = ApplyCloudFiltersWithPcl(input, options);
  }
  const Points3f ours = ApplyCloudFilters(input, options);
  ASSERT_EQ(ours.size(), expected.size());
  double worst = 0.0;
  for (size_t i = 0; i < ours.size(); ++i) worst = std::max(worst, double((ours[i] - expected[i]).norm()));
  EXPECT_LT(worst, tolerance_m);
}

TEST(MlsTest, MatchesPclWithinRoundingOnTheThesisChain) {
  const Points3f frame = RoomFrame();
  FilterOptions voxel_sor;
  voxel_sor.voxel_grid = FilterOptions::VoxelGrid{kThesisLeafM};
  voxel_sor.statistical_outlier = FilterOptions::StatisticalOutlier{kThesisMeanK, 1.0};
  const Points3f input = ApplyCloudFilters(frame, voxel_sor);  // = PCL's (tests above)
  for (const double radius_m : {0.04, kThesisMlsRadiusM, 0.1}) {
    FilterOptions options;
    options.mls = FilterOptions::Mls{radius_m, 0.0, 0.0};
    SCOPED_TRACE(radius_m);
    ExpectMlsMatchesPcl(input, options, 1e-6);
  }
}

TEST(MlsTest, MatchesPclWithinRoundingOnARawTumFrame) {
  (void)MAPFUSE_REQUIRE_DATA(kTumDepth);
  FilterOptions options;
  options.mls = FilterOptions::Mls{0.03, 0.0, 0.0};
  ExpectMlsMatchesPcl(EveryNth(TumCloud(), 20), options, 1e-6);
}

TEST(MlsTest, UpsamplingMatchesPclWithinRounding) {
  std::mt19937 rng(kSeed);
  Points3f points = NoisyPlane(rng, 30, 0.02f, 0.002f);
  for (auto& p : points) p.z() += 0.1f * p.x() * p.x();  // curved, so the polynomial matters
  FilterOptions options;
  options.mls =
      FilterOptions::Mls{.search_radius_m = 0.06, .upsampling_radius_m = 0.02, .upsampling_step_m = 0.01};
  ExpectMlsMatchesPcl(points, options, 1e-6);
}

TEST(FiltersTest, SorThenMlsInOneWalkMatchesPcl) {
  // After a voxel grid of about half the MLS radius or more, SOR and MLS share one walk of the cells.
  const Points3f frame = RoomFrame();
  const std::pair<int, double> cases[] = {
      {kThesisMeanK, 0.04}, {30, kThesisMlsRadiusM}, {kThesisMeanK, 0.09}};
  for (const auto& [mean_k, radius_m] : cases) {
    FilterOptions chain;
    chain.voxel_grid = FilterOptions::VoxelGrid{kThesisLeafM};
    chain.statistical_outlier = FilterOptions::StatisticalOutlier{mean_k, 1.0};
    chain.mls = FilterOptions::Mls{radius_m, 0.0, 0.0};
    SCOPED_TRACE(::testing::Message() << "mean_k " << mean_k << " radius " << radius_m);
    ExpectMlsMatchesPcl(frame, chain, 1e-6);
  }
}

TEST(FiltersTest, ThesisChainMatchesPclAndNotTheThreadCount) {
  const Points3f frame = RoomFrame();
  FilterOptions chain;
  chain.voxel_grid = FilterOptions::VoxelGrid{kThesisLeafM};
  chain.statistical_outlier = FilterOptions::StatisticalOutlier{kThesisMeanK, 1.0};
  chain.mls = FilterOptions::Mls{kThesisMlsRadiusM, 0.0, 0.0};
  ExpectMlsMatchesPcl(frame, chain, 1e-6);
  Points3f one, three;
  {
    ScopedFusionThreads t(1);
    one = ApplyCloudFilters(frame, chain);
  }
  {
    ScopedFusionThreads t(3);
    three = ApplyCloudFilters(frame, chain);
  }
  ExpectBitIdentical(one, three);
}

// ---- malformed input ----

TEST(FilterOptionsTest, RejectsOutOfRangeFields) {
  const double nan = std::numeric_limits<double>::quiet_NaN();
  const auto expect_invalid = [](auto change, const char* field) {
    FilterOptions options;
    options.pass_through = FilterOptions::PassThrough{};
    options.statistical_outlier = FilterOptions::StatisticalOutlier{};
    options.voxel_grid = FilterOptions::VoxelGrid{};
    options.mls = FilterOptions::Mls{};
    EXPECT_NO_THROW(Validate(options));
    change(options);
    try {
      Validate(options);
      ADD_FAILURE() << "accepted a bad " << field;
    } catch (const Error& e) {
      EXPECT_EQ(e.reason(), "invalid_filters");
      EXPECT_NE(std::string(e.what()).find(field), std::string::npos) << e.what();
    }
    // ApplyCloudFilters validates too.
    EXPECT_THROW((void)ApplyCloudFilters({{0, 0, 0}}, options), Error);
  };
  expect_invalid(
      [](FilterOptions& o) {
        o.pass_through->min.x() = 2.0f;
        o.pass_through->max.x() = 1.0f;
      },
      "pass_through.min");
  expect_invalid([](FilterOptions& o) { o.pass_through->max.z() = std::nanf(""); }, "pass_through.min");
  expect_invalid([](FilterOptions& o) { o.statistical_outlier->mean_k = 0; }, "statistical_outlier.mean_k");
  expect_invalid([](FilterOptions& o) { o.statistical_outlier->mean_k = 1001; },
                 "statistical_outlier.mean_k");
  expect_invalid([](FilterOptions& o) { o.statistical_outlier->stddev_mul = 0.0; },
                 "statistical_outlier.stddev_mul");
  expect_invalid([&](FilterOptions& o) { o.statistical_outlier->stddev_mul = nan; },
                 "statistical_outlier.stddev_mul");
  expect_invalid([](FilterOptions& o) { o.voxel_grid->leaf_size_m = 0.0005; }, "voxel_grid.leaf_size_m");
  expect_invalid([](FilterOptions& o) { o.voxel_grid->leaf_size_m = 11.0; }, "voxel_grid.leaf_size_m");
  expect_invalid([&](FilterOptions& o) { o.voxel_grid->leaf_size_m = nan; }, "voxel_grid.leaf_size_m");
  expect_invalid([](FilterOptions& o) { o.mls->search_radius_m = 0.0; }, "mls.search_radius_m");
  expect_invalid([](FilterOptions& o) { o.mls->search_radius_m = 5.5; }, "mls.search_radius_m");
  expect_invalid([](FilterOptions& o) { o.mls->upsampling_radius_m = -0.1; }, "mls.upsampling_radius_m");
  expect_invalid([](FilterOptions& o) { o.mls->upsampling_radius_m = 0.03; }, "mls.upsampling_step_m");
  expect_invalid([](FilterOptions& o) { o.mls->upsampling_step_m = 0.02; }, "mls.upsampling_step_m");
  expect_invalid(
      [](FilterOptions& o) {
        o.mls->upsampling_radius_m = 0.03;
        o.mls->upsampling_step_m = 0.05;
      },
      "mls.upsampling_step_m");
  expect_invalid(
      [](FilterOptions& o) {
        o.mls->upsampling_radius_m = 0.3;
        o.mls->upsampling_step_m = 0.001;
      },
      "mls.upsampling_step_m");
}

TEST(FilterOptionsTest, AcceptsTheProtocolExample) {
  FilterOptions options;
  options.pass_through = FilterOptions::PassThrough{{-10, -10, -1}, {10, 10, 3}, true};
  options.statistical_outlier = FilterOptions::StatisticalOutlier{20, 1.0};
  options.voxel_grid = FilterOptions::VoxelGrid{0.05};
  options.mls = FilterOptions::Mls{0.08, 0.03, 0.02};
  EXPECT_NO_THROW(Validate(options));
}

}  // namespace
}  // namespace mapfuse::core
