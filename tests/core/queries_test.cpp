// Segment and ray walks without fixed buffers, and the grid projection's exact cell budget.
#include <gtest/gtest.h>
#include <octomap/OcTree.h>

#include <random>
#include <string>

#include "mapfuse/core/error.h"
#include "mapfuse/core/occupancy_map.h"

namespace mapfuse::core {
namespace {

constexpr double kResolution = 0.05;

OccupancyMap::Options Options(double resolution = kResolution) {
  OccupancyMap::Options o;
  o.resolution_m = resolution;
  return o;
}

// Scattered scans around the origin: occupied, free and unknown voxels along most segments.
OccupancyMap ClutteredMap(unsigned seed) {
  OccupancyMap map(Options());
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(-4.0f, 4.0f);
  for (int scan = 0; scan < 6; ++scan) {
    Points3f points;
    for (int i = 0; i < 400; ++i) points.emplace_back(u(rng), u(rng), u(rng) * 0.5f);
    map.InsertPointCloud(points, Eigen::Vector3f(u(rng) * 0.3f, u(rng) * 0.3f, 0.0f));
  }
  return map;
}

// QuerySegment as it was, on stock computeRayKeys (valid only below the KeyRay's 100 000 keys).
SegmentResult StockSegment(const octomap::OcTree& tree, const Eigen::Vector3d& from,
                           const Eigen::Vector3d& to) {
  SegmentResult r;
  octomap::KeyRay ray;
  EXPECT_TRUE(tree.computeRayKeys(octomap::point3d(from.x(), from.y(), from.z()),
                                  octomap::point3d(to.x(), to.y(), to.z()), ray));
  std::vector<octomap::OcTreeKey> keys(ray.begin(), ray.end());
  keys.push_back(tree.coordToKey(to.x(), to.y(), to.z()));
  bool in_run = false;
  for (const auto& key : keys) {
    const octomap::OcTreeNode* node = tree.search(key);
    if (node != nullptr && tree.isNodeOccupied(node)) {
      ++r.occupied;
      if (!in_run) ++r.occupied_runs;
      in_run = true;
      continue;
    }
    if (node == nullptr) {
      ++r.unknown;
    } else {
      ++r.free;
    }
    in_run = false;
  }
  return r;
}

TEST(SegmentQueryTest, SegmentAcrossTheWholeMapDoesNotOverflowTheKeyRay) {
  // Issue 9: {"from":[-1600,-1600,-1600],"to":[1600,1600,1600]} was a heap overflow of OctoMap's
  // 100 000-key KeyRay (SIGSEGV).
  const OccupancyMap map = ClutteredMap(1);
  const SegmentResult r = map.QuerySegment(Eigen::Vector3d::Constant(-1600), Eigen::Vector3d::Constant(1600));
  EXPECT_GT(r.occupied + r.free + r.unknown, 100'000u);
  EXPECT_LE(r.occupied + r.free + r.unknown, 3u * 65536u);
  EXPECT_GT(r.unknown, 0u);
}

TEST(SegmentQueryTest, VisitsTheKeysOfStockComputeRayKeys) {
  const OccupancyMap map = ClutteredMap(2);
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> u(-5.0, 5.0);
  for (int i = 0; i < 2000; ++i) {
    const Eigen::Vector3d from(u(rng), u(rng), u(rng) * 0.5);
    const Eigen::Vector3d to(u(rng), u(rng), u(rng) * 0.5);
    const SegmentResult ours = map.QuerySegment(from, to);
    const SegmentResult stock = StockSegment(map.tree(), from, to);
    ASSERT_EQ(ours.occupied, stock.occupied) << "segment " << i;
    ASSERT_EQ(ours.free, stock.free) << "segment " << i;
    ASSERT_EQ(ours.unknown, stock.unknown) << "segment " << i;
    ASSERT_EQ(ours.occupied_runs, stock.occupied_runs) << "segment " << i;
  }
}

TEST(RayQueryTest, CastRayMatchesStockCastRay) {
  const OccupancyMap map = ClutteredMap(4);
  std::mt19937 rng(5);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  for (int i = 0; i < 2000; ++i) {
    RayQuery q;
    q.origin_map = Eigen::Vector3d(u(rng), u(rng), u(rng) * 0.2);
    q.direction_map = Eigen::Vector3d(u(rng), u(rng), u(rng) * 0.3);
    if (q.direction_map.norm() < 1e-3) continue;
    q.max_range_m = i % 2 ? 3.0 : 50.0;
    const bool ignore_unknown = i % 3 != 0;
    const RayResult ours = map.CastRay(q, ignore_unknown);
    octomap::point3d end;
    const bool hit =
        map.tree().castRay(octomap::point3d(q.origin_map.x(), q.origin_map.y(), q.origin_map.z()),
                           octomap::point3d(q.direction_map.x(), q.direction_map.y(), q.direction_map.z()),
                           end, ignore_unknown, q.max_range_m);
    ASSERT_EQ(ours.hit, hit) << "ray " << i;
    ASSERT_EQ(ours.point_map, Eigen::Vector3d(end.x(), end.y(), end.z())) << "ray " << i;
  }
}

TEST(RayQueryTest, RayToTheEdgeOfTheVolumeStopsThere) {
  const OccupancyMap map = ClutteredMap(6);
  RayQuery q;
  q.origin_map = Eigen::Vector3d(1600, 0, 0);
  q.direction_map = Eigen::Vector3d::UnitX();
  q.max_range_m = 1e5;
  const RayResult r = map.CastRay(q, /*ignore_unknown=*/true);
  EXPECT_FALSE(r.hit);
  EXPECT_NEAR(r.point_map.x(), kResolution * 32767.5, kResolution);
}

TEST(GridProjectionTest, FarApartPointsAreRefusedBeforeAllocating) {
  // Issue 9: grid?format=json of a 4-point map took 3.7 GB per request.
  OccupancyMap map(Options());
  const Points3f points = {{-1500.0f, -1500.0f, 0.0f},
                           {1500.0f, 1500.0f, 0.0f},
                           {-1500.0f, 1500.0f, 0.0f},
                           {1500.0f, -1500.0f, 0.0f}};
  map.UpdateVoxels(points, 2.0f, {}, 0.0f);
  try {
    (void)map.ProjectToGrid(-1e9, 1e9, 4'000'000);
    FAIL() << "accepted";
  } catch (const Error& e) {
    EXPECT_EQ(e.reason(), "grid_too_large");
    EXPECT_EQ(e.code(), ErrorCode::kPayloadTooLarge);
    EXPECT_NE(std::string(e.what()).find("4000000"), std::string::npos) << e.what();
  }
}

TEST(GridProjectionTest, CellBudgetIsExact) {
  OccupancyMap map(Options());
  // Voxels spanning 10 x 4 cells.
  map.UpdateVoxels({{0.01f, 0.01f, 0.0f}, {0.46f, 0.16f, 0.0f}}, 2.0f, {}, 0.0f);
  const Grid2d grid = map.ProjectToGrid(-1, 1, 40);
  EXPECT_EQ(grid.width, 10u);
  EXPECT_EQ(grid.height, 4u);
  EXPECT_EQ(grid.cells.size(), 40u);
  EXPECT_EQ(grid.cells.front(), 100);
  EXPECT_EQ(grid.cells.back(), 100);
  EXPECT_EQ(grid.cells[1], -1);
  EXPECT_THROW((void)map.ProjectToGrid(-1, 1, 39), Error);
}

TEST(GridProjectionTest, LargePrunedLeafFillsItsCells) {
  OccupancyMap map(Options(1.0));
  Points3f cube;
  for (int x = 0; x < 8; ++x)
    for (int y = 0; y < 8; ++y)
      for (int z = 0; z < 8; ++z) cube.emplace_back(x + 0.5f, y + 0.5f, z + 0.5f);
  map.UpdateVoxels(cube, 2.0f, {}, 0.0f);
  const Grid2d grid = map.ProjectToGrid(-100, 100);
  EXPECT_EQ(grid.width, 8u);
  EXPECT_EQ(grid.height, 8u);
  for (int8_t c : grid.cells) EXPECT_EQ(c, 100);
}

TEST(KeyRangeTest, FarCoordinatesAreOutOfBoundsNotUndefinedBehaviour) {
  // Fuzz finding (recorded_scan, UBSan): a replayed origin of 1e12 m reached OctoMap's
  // coordToKeyChecked, which converts to int before it checks the range.
  OccupancyMap map = ClutteredMap(7);
  RecordedScan far;
  far.origin_map = Eigen::Vector3f(1e12f, 0.0f, 0.0f);
  far.endpoints = {MortonEncode(32768, 32768, 32768)};
  try {
    map.Replay(far);
    FAIL() << "replayed";
  } catch (const Error& e) {
    EXPECT_EQ(e.reason(), "out_of_bounds");
  }
  EXPECT_THROW(map.InsertPointCloud({{1e30f, 0.0f, 0.0f}}, Eigen::Vector3f::Zero()), Error);
  EXPECT_EQ(map.QueryPoint(Eigen::Vector3d(-1e300, 0, 0)).state, VoxelState::kUnknown);
  const float xyz[6] = {1e30f, 0.0f, 0.0f, 0.0f, -1e38f, 0.0f};
  PointResult out[2];
  map.QueryPoints(xyz, 2, out);
  EXPECT_EQ(out[0].state, VoxelState::kUnknown);
  EXPECT_EQ(out[1].state, VoxelState::kUnknown);
  EXPECT_THROW((void)map.QuerySegment(Eigen::Vector3d::Zero(), Eigen::Vector3d(1e12, 0, 0)), Error);
  RayQuery q;
  q.origin_map = Eigen::Vector3d(1e12, 0, 0);
  EXPECT_FALSE(map.CastRay(q, true).hit);
}

}  // namespace
}  // namespace mapfuse::core
