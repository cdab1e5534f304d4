#include "mapfuse/core/occupancy_map.h"

#include <gtest/gtest.h>
#include <octomap/OcTree.h>

#include <fstream>
#include <random>
#include <sstream>

#include "mapfuse/core/error.h"
#include "testing/data_dir.h"
#include "tree_compare.h"

namespace mapfuse::core {
namespace {

OccupancyMap::Options Options(double resolution = 0.1) {
  OccupancyMap::Options o;
  o.resolution_m = resolution;
  return o;
}

// A wall at x = 2 seen from the origin.
Points3f Wall() {
  Points3f points;
  for (float y = -1.0f; y <= 1.0f; y += 0.05f)
    for (float z = -0.5f; z <= 0.5f; z += 0.05f) points.emplace_back(2.0f, y, z);
  return points;
}

std::string BinaryOf(const OccupancyMap& map) {
  std::ostringstream out;
  map.WriteBinary(out);
  return out.str();
}

// WriteBinary writes from the tree as it is (no copy: issue 11) what stock's writeBinary writes after
// turning a copy into its max-likelihood pruned form: byte for byte, on maps whose leaves collapse
// into bigger ones (a uniform box), the empty map, a real file, and maps of random scans at several
// resolutions.
TEST(OccupancyMapTest, WriteBinaryIsStockWriteBinaryWithoutTheCopy) {
  auto stock = [](const OccupancyMap& map) {
    octomap::OcTree copy(map.tree());
    std::ostringstream out;
    copy.writeBinary(out);
    return out.str();
  };
  std::vector<OccupancyMap> maps;
  maps.emplace_back(Options(0.1));  // empty
  {
    OccupancyMap map(Options(0.1));  // mixed: free log-odds differ, so ML pruning merges them
    map.InsertPointCloud(Wall(), Eigen::Vector3f::Zero());
    map.InsertPointCloud(Wall(), Eigen::Vector3f(0.3f, 0.2f, 0.0f));
    maps.push_back(std::move(map));
  }
  for (const double r : {0.05, 0.2, 1.0}) {
    std::mt19937 random(static_cast<uint32_t>(r * 1000));
    std::uniform_real_distribution<float> u(-4.0f, 4.0f);
    OccupancyMap map(Options(r));
    for (int s = 0; s < 6; ++s) {
      Points3f points;
      for (int i = 0; i < 3000; ++i) points.emplace_back(u(random), u(random), 0.5f * u(random));
      map.InsertPointCloud(points, Eigen::Vector3f(0.3f * static_cast<float>(s), 0.1f, 0.0f));
    }
    maps.push_back(std::move(map));
  }
  {
    // A 1.6 m cube of voxels set to two different free values: all free after ML, so every level
    // collapses, up to nodes of 16 voxels a side.
    OccupancyMap map(Options(0.1));
    Points3f a, b;
    for (int x = 0; x < 16; ++x)
      for (int y = 0; y < 16; ++y)
        for (int z = 0; z < 16; ++z) ((x + y + z) % 2 ? a : b).emplace_back(0.1f * x + 0.05f, 0.1f * y + 0.05f, 0.1f * z + 0.05f);
    (void)map.UpdateVoxels({}, 0.0f, a, -1.0f);
    (void)map.UpdateVoxels({}, 0.0f, b, -1.5f);
    maps.push_back(std::move(map));
  }
  for (const OccupancyMap& map : maps) EXPECT_EQ(BinaryOf(map), stock(map)) << map.NumLeaves() << " leaves";
  if (const auto sample = testing::FindData("octomap-samples/geb079.bt")) {
    std::ifstream in(*sample, std::ios::binary);
    const std::string file((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    OccupancyMap map(Options(0.08));
    map.Apply(map.ChangesToReplaceWith(file, OctomapFormat::kBinary));
    EXPECT_EQ(BinaryOf(map), stock(map));
    EXPECT_EQ(BinaryOf(map), file);  // a pruned max-likelihood file writes back as it was read
  }
}

TEST(OccupancyMapTest, SnapshotRebuildsTheSameTree) {
  OccupancyMap map(Options());
  map.InsertPointCloud(Wall(), Eigen::Vector3f::Zero());
  map.InsertPointCloud(Wall(), Eigen::Vector3f(0.3f, 0.2f, 0.0f));
  OccupancyMap rebuilt(Options());
  rebuilt.Apply(map.Snapshot());
  EXPECT_EQ(testing::TreeDifference(rebuilt.tree(), map.tree()), "");
  EXPECT_EQ(BinaryOf(rebuilt), BinaryOf(map));
}

TEST(OccupancyMapTest, DiffToTurnsOneMapIntoAnother) {
  OccupancyMap a(Options()), b(Options());
  a.InsertPointCloud(Wall(), Eigen::Vector3f::Zero());
  b.InsertPointCloud(Wall(), Eigen::Vector3f(0.5f, -0.3f, 0.1f));
  b.InsertPointCloud({{-1.0f, 0.0f, 0.0f}}, Eigen::Vector3f::Zero());
  const ChangeSet d = a.DiffTo(b);
  a.Apply(d);
  EXPECT_EQ(testing::TreeDifference(a.tree(), b.tree()), "");
  EXPECT_TRUE(a.DiffTo(b).empty());
  a.Apply(Inverse(d));
  OccupancyMap a2(Options());
  a2.InsertPointCloud(Wall(), Eigen::Vector3f::Zero());
  EXPECT_EQ(testing::TreeDifference(a.tree(), a2.tree()), "");
}

TEST(OccupancyMapTest, QueriesAgreeWithOctomapSearch) {
  OccupancyMap map(Options());
  map.InsertPointCloud(Wall(), Eigen::Vector3f::Zero());
  const auto& tree = map.tree();
  std::mt19937 rng(5);
  std::uniform_real_distribution<float> u(-3.0f, 3.0f);
  std::vector<float> xyz;
  for (int i = 0; i < 3000; ++i) xyz.insert(xyz.end(), {u(rng), u(rng), u(rng) / 3});
  std::vector<PointResult> results(1000 * 3);
  map.QueryPoints(xyz.data(), 3000, results.data());
  for (int i = 0; i < 3000; ++i) {
    const auto* node = tree.search(xyz[3 * i], xyz[3 * i + 1], xyz[3 * i + 2]);
    if (node == nullptr) {
      EXPECT_EQ(results[i].state, VoxelState::kUnknown);
    } else {
      EXPECT_EQ(results[i].state, tree.isNodeOccupied(node) ? VoxelState::kOccupied : VoxelState::kFree);
      EXPECT_FLOAT_EQ(results[i].probability, static_cast<float>(node->getOccupancy()));
    }
  }
}

TEST(OccupancyMapTest, RayHitsTheWall) {
  OccupancyMap map(Options());
  map.InsertPointCloud(Wall(), Eigen::Vector3f::Zero());
  const RayResult r = map.CastRay({Eigen::Vector3d::Zero(), Eigen::Vector3d::UnitX(), 10.0}, true);
  EXPECT_TRUE(r.hit);
  EXPECT_NEAR(r.point_map.x(), 2.05, 1e-6);  // centre of the voxel [2.0, 2.1)
  EXPECT_EQ(r.stopped_by, VoxelState::kOccupied);
  const RayResult miss = map.CastRay({Eigen::Vector3d::Zero(), -Eigen::Vector3d::UnitX(), 1.0}, true);
  EXPECT_FALSE(miss.hit);
}

TEST(OccupancyMapTest, SegmentCountsTheWallCrossing) {
  OccupancyMap map(Options());
  map.InsertPointCloud(Wall(), Eigen::Vector3f::Zero());
  const SegmentResult s = map.QuerySegment(Eigen::Vector3d(0.05, 0.05, 0.05), Eigen::Vector3d(3.05, 0.05, 0.05));
  EXPECT_EQ(s.occupied, 1u);
  EXPECT_EQ(s.occupied_runs, 1u);
  EXPECT_NEAR(s.occupied_length_m, 0.1, 1e-9);
  EXPECT_EQ(s.free, 20u);     // x in [0, 2.0): 20 voxels seen free
  EXPECT_EQ(s.unknown, 10u);  // behind the wall
  EXPECT_NEAR(s.length_m, 3.0, 1e-12);
}

TEST(OccupancyMapTest, GridProjectsWallAsOccupiedCells) {
  OccupancyMap map(Options());
  map.InsertPointCloud(Wall(), Eigen::Vector3f::Zero());
  const Grid2d g = map.ProjectToGrid(-0.2, 0.2);
  ASSERT_GT(g.width, 0u);
  const int col = static_cast<int>(std::floor((2.05 - g.origin_m.x()) / g.resolution_m));
  const int row = static_cast<int>(std::floor((0.05 - g.origin_m.y()) / g.resolution_m));
  EXPECT_EQ(g.cells[row * g.width + col], 100);
  EXPECT_EQ(g.cells[row * g.width + col - 5], 0);
}

TEST(OccupancyMapTest, ImportsRealBtExactly) {
  const auto path = MAPFUSE_REQUIRE_DATA("octomap-samples/geb079.bt");
  OccupancyMap map(Options(0.08));
  std::ifstream in(path, std::ios::binary);
  map.Apply(map.ChangesToReplaceWith(in, /*binary_bt=*/true));
  octomap::OcTree stock(0.08);
  ASSERT_TRUE(stock.readBinary(path.string()));
  EXPECT_EQ(map.NumNodes(), 532566u);  // SOURCE.md: size 532566
  std::ostringstream ours, theirs;
  map.tree().writeBinaryConst(ours);
  stock.writeBinaryConst(theirs);
  EXPECT_EQ(ours.str(), theirs.str());
}

// ---- malformed input ----

TEST(OccupancyMapTest, RejectsUnreadableOrMismatchedOctomaps) {
  OccupancyMap map(Options(0.05));
  std::istringstream junk("not an octree");
  try {
    (void)map.ChangesToReplaceWith(junk, true);
    FAIL();
  } catch (const Error& e) {
    EXPECT_EQ(e.reason(), "invalid_octomap");
  }
  OccupancyMap other(Options(0.1));
  other.InsertPointCloud(Wall(), Eigen::Vector3f::Zero());
  std::stringstream bt;
  other.WriteBinary(bt);
  try {
    (void)map.ChangesToReplaceWith(bt, true);
    FAIL();
  } catch (const Error& e) {
    EXPECT_EQ(e.reason(), "resolution_mismatch");
  }
}

TEST(OccupancyMapTest, RejectsInvalidOptions) {
  OccupancyMap::Options o;
  o.resolution_m = 0.0;
  EXPECT_THROW(OccupancyMap{o}, Error);
  o = {};
  o.sensor_model.prob_hit = 0.3;
  EXPECT_THROW(OccupancyMap{o}, Error);
  o = {};
  o.sensor_model.clamp_min = 0.6;
  EXPECT_THROW(OccupancyMap{o}, Error);
}

}  // namespace
}  // namespace mapfuse::core
