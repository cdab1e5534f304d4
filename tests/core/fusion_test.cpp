#include <gtest/gtest.h>
#include <octomap/OcTree.h>

#include <cstdio>
#include <memory>
#include <random>

#include "mapfuse/core/error.h"
#include "mapfuse/core/occupancy_map.h"
#include "testing/data_dir.h"
#include "tree_compare.h"

namespace mapfuse::core {
namespace {

constexpr double kResolution = 0.05;

OccupancyMap::Options MapOptions(double resolution = kResolution) {
  OccupancyMap::Options o;
  o.resolution_m = resolution;
  return o;
}

octomap::OcTree StockTree(const OccupancyMap::Options& o) {
  octomap::OcTree t(o.resolution_m);
  t.setProbHit(o.sensor_model.prob_hit);
  t.setProbMiss(o.sensor_model.prob_miss);
  t.setClampingThresMin(o.sensor_model.clamp_min);
  t.setClampingThresMax(o.sensor_model.clamp_max);
  t.setOccupancyThres(o.sensor_model.occupancy_threshold);
  return t;
}

// A room-like scan: points on the walls of a box around the origin, plus noise and clutter.
Points3f BoxScan(std::mt19937& rng, const Eigen::Vector3f& origin, int n) {
  std::uniform_real_distribution<float> u(-1.0f, 1.0f);
  std::normal_distribution<float> noise(0.0f, 0.02f);
  Points3f points;
  for (int i = 0; i < n; ++i) {
    Eigen::Vector3f d(u(rng), u(rng), 0.5f * u(rng));
    d.normalize();
    // Distance to the walls of a 6 x 5 x 3 m box.
    const Eigen::Vector3f half(3.0f, 2.5f, 1.5f);
    float t = 1e9f;
    for (int a = 0; a < 3; ++a)
      if (std::abs(d[a]) > 1e-6f) t = std::min(t, (half[a] - std::copysign(origin[a], d[a])) / std::abs(d[a]));
    if (i % 7 == 0) t *= 0.6f;  // clutter
    points.push_back(origin + d * (t + noise(rng)));
  }
  return points;
}

octomap::Pointcloud ToOctomap(const Points3f& points) {
  octomap::Pointcloud cloud;
  for (const auto& p : points) cloud.push_back(p.x(), p.y(), p.z());
  return cloud;
}

void ExpectFusionMatchesStock(const std::vector<std::pair<Points3f, Eigen::Vector3f>>& scans, double max_range,
                              double resolution = kResolution) {
  OccupancyMap map(MapOptions(resolution));
  octomap::OcTree stock = StockTree(MapOptions(resolution));
  ChangeSet composed;
  for (size_t i = 0; i < scans.size(); ++i) {
    const auto& [points, origin] = scans[i];
    OccupancyMap before = map.Clone();
    const ChangeSet changes = map.InsertPointCloud(points, origin, max_range);
    stock.insertPointCloud(ToOctomap(points), octomap::point3d(origin.x(), origin.y(), origin.z()), max_range,
                           /*lazy_eval=*/false, /*discretize=*/true);
    ASSERT_EQ(testing::TreeDifference(map.tree(), stock), "") << "after scan " << i;
    // The change set replays the insertion exactly, and undoes it.
    before.Apply(changes);
    ASSERT_EQ(testing::TreeDifference(before.tree(), stock), "") << "replaying scan " << i;
    before.Apply(Inverse(changes));
    OccupancyMap reference = map.Clone();
    reference.Apply(Inverse(changes));
    ASSERT_EQ(testing::TreeDifference(before.tree(), reference.tree()), "") << "undoing scan " << i;
    // Successive change sets chain (each one's before is the previous one's after), so their
    // composition is exactly the difference between the first and the last map.
    ASSERT_NO_THROW(composed = Compose(composed, changes)) << "scan " << i;
  }
  EXPECT_EQ(composed, OccupancyMap(MapOptions(resolution)).DiffTo(map));
}

TEST(FusionTest, MatchesStockDiscretizedInsertionOverManyScans) {
  std::mt19937 rng(7);
  std::vector<std::pair<Points3f, Eigen::Vector3f>> scans;
  for (int i = 0; i < 12; ++i) {
    const Eigen::Vector3f origin(0.3f * (i % 4) - 0.5f, 0.2f * (i % 3), 0.1f * (i % 2));
    scans.emplace_back(BoxScan(rng, origin, 4000), origin);
  }
  ExpectFusionMatchesStock(scans, -1.0);
}

TEST(FusionTest, MatchesStockWithMaxRange) {
  std::mt19937 rng(11);
  std::vector<std::pair<Points3f, Eigen::Vector3f>> scans;
  for (int i = 0; i < 6; ++i) {
    const Eigen::Vector3f origin(0.1f * i, -0.1f * i, 0.0f);
    scans.emplace_back(BoxScan(rng, origin, 3000), origin);
  }
  ExpectFusionMatchesStock(scans, 2.0);
}

TEST(FusionTest, RepeatedScansSaturateAndPruneLikeStock) {
  // The same scan 30 times drives voxels to the clamping bounds, where OctoMap's early abort and
  // pruning kick in: the paths our batch update must reproduce.
  std::mt19937 rng(3);
  const Eigen::Vector3f origin(0, 0, 0);
  const Points3f scan = BoxScan(rng, origin, 2000);
  std::vector<std::pair<Points3f, Eigen::Vector3f>> scans(30, {scan, origin});
  ExpectFusionMatchesStock(scans, -1.0, 0.2);
}

TEST(FusionTest, MatchesStockOnRealScan) {
  const auto path = MAPFUSE_REQUIRE_DATA("octomap-samples/scan.dat.bz2");
  std::FILE* pipe = ::popen(("bzcat '" + path.string() + "'").c_str(), "r");
  ASSERT_NE(pipe, nullptr);
  Points3f points;
  float x, y, z;
  while (std::fscanf(pipe, "%f %f %f", &x, &y, &z) == 3) points.emplace_back(x, y, z);
  ::pclose(pipe);
  ASSERT_EQ(points.size(), 88206u);  // SOURCE.md: 88206 lines
  ExpectFusionMatchesStock({{points, Eigen::Vector3f::Zero()}, {points, Eigen::Vector3f(0.05f, 0, 0)}}, -1.0, 0.1);
}

TEST(FusionTest, EmptyScanChangesNothing) {
  OccupancyMap map(MapOptions());
  EXPECT_TRUE(map.InsertPointCloud({}, Eigen::Vector3f::Zero()).empty());
  EXPECT_EQ(map.NumNodes(), 0u);
}

// ---- malformed input ----

TEST(FusionTest, RejectsNonFinitePointsAndChangesNothing) {
  OccupancyMap map(MapOptions());
  map.InsertPointCloud({{1, 0, 0}}, Eigen::Vector3f::Zero());
  const size_t nodes = map.NumNodes();
  Points3f bad = {{1, 1, 0}, {std::nanf(""), 0, 0}};
  try {
    map.InsertPointCloud(bad, Eigen::Vector3f::Zero());
    FAIL() << "expected an error";
  } catch (const Error& e) {
    EXPECT_EQ(e.reason(), "invalid_points");
  }
  EXPECT_EQ(map.NumNodes(), nodes);
}

TEST(FusionTest, RejectsPointsOutsideTheRepresentableVolume) {
  OccupancyMap map(MapOptions());
  try {
    map.InsertPointCloud({{1e5f, 0, 0}}, Eigen::Vector3f::Zero());
    FAIL() << "expected an error";
  } catch (const Error& e) {
    EXPECT_EQ(e.reason(), "out_of_bounds");
  }
  EXPECT_EQ(map.NumNodes(), 0u);
}

}  // namespace
}  // namespace mapfuse::core

namespace mapfuse::core {
namespace {

// The two-stage replay of merges (ReplayInOrder) is the sequential Replay of each scan, exactly, for
// map-frame and relative records alike; a check that throws stops it and the exception comes out.
TEST(FusionTest, ReplayInOrderIsSequentialReplay) {
  std::mt19937 rng(5);
  OccupancyMap recorder(MapOptions());
  std::vector<RecordedScan> scans;
  for (int i = 0; i < 12; ++i) {
    const Eigen::Vector3f origin(0.2f * static_cast<float>(i % 4), 0.1f * static_cast<float>(i % 3), 0.0f);
    if (i % 2 == 0) {
      scans.push_back(recorder.Record(BoxScan(rng, origin, 3000), origin, i % 3 == 0 ? 2.5 : -1.0));
    } else {
      RecordedScan r;
      Pose3 T = Pose3::Identity();
      T.translation() = origin.cast<double>();
      r.node = RecordedScan::Node{"s", static_cast<uint64_t>(i), i, T};
      Points3f local;
      for (const auto& p : BoxScan(rng, origin, 3000)) local.push_back(p - origin);
      r.relative = std::make_shared<const RelativeScan>(MakeRelativeScan(local, Pose3::Identity(), -1.0, {}));
      scans.push_back(std::move(r));
    }
  }
  OccupancyMap sequential(MapOptions()), pipelined(MapOptions());
  for (const RecordedScan& s : scans) (void)sequential.Replay(s);
  ReplayInOrder(pipelined, scans);
  EXPECT_EQ(testing::TreeDifference(pipelined.tree(), sequential.tree()), "");
  EXPECT_GT(pipelined.NumLeaves(), 1000u);

  int calls = 0;
  OccupancyMap stopped(MapOptions());
  EXPECT_THROW(ReplayInOrder(stopped, scans,
                             [&] {
                               if (++calls > 10) throw Error(ErrorCode::kUnavailable, "cancelled", "stop");
                             }),
               Error);
}

}  // namespace
}  // namespace mapfuse::core
