// Relative records of streamed frames (docs/refusion.md): thinning, quantisation, the exact codec,
// and that replaying a record at a pose is the same update as fusing its points at that pose.
#include "mapfuse/core/relative_scan.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <tuple>
#include <cstring>
#include <random>

#include "mapfuse/core/error.h"
#include "mapfuse/core/occupancy_map.h"

namespace mapfuse::core {
namespace {

Pose3 KinectMount() {
  return PoseFromArray({0.1, 0.0, 0.3, -0.5, 0.5, -0.5, 0.5});  // optical frame on a robot base
}

Points3f Cloud(int n, uint32_t seed) {
  std::mt19937 random(seed);
  std::uniform_real_distribution<float> u(-3.0f, 3.0f);
  Points3f points;
  for (int i = 0; i < n; ++i) points.emplace_back(u(random), u(random), 0.5f + std::abs(u(random)));
  return points;
}

TEST(RelativeScanTest, ThinsToOnePointPerCellKeepingTheFirstAndQuantises) {
  const Points3f points = {{1.0004f, 0.0f, 2.0f}, {1.0101f, 0.0f, 2.0f}, {1.2f, 0.0f, 2.0f}, {1.0004f, 0.0f, 2.0f}};
  const RelativeScan scan = MakeRelativeScan(points, Pose3::Identity(), 8.0, {0.05, 0.001});
  ASSERT_EQ(scan.points.size(), 2u);  // 1.0004 and 1.0101 share a 5 cm cell; the first is kept
  EXPECT_EQ(scan.points[0], (std::array<int32_t, 3>{1000, 0, 2000}));
  EXPECT_EQ(scan.points[1], (std::array<int32_t, 3>{1200, 0, 2000}));
  const RelativeScan all = MakeRelativeScan(points, Pose3::Identity(), 8.0, {0.0, 0.001});
  EXPECT_EQ(all.points.size(), 3u);  // only the exact duplicate (after quantisation) goes
}

// The O(n) thinning (a bitmap over the cells' box) keeps exactly what the definition says: the first
// point in sensor order of each cell, cells in z, y, x order. Checked against the definition done
// by sorting, on dense and sparse clouds and on the fallback path (a box too large for the bitmap).
TEST(RelativeScanTest, ThinningEqualsTheSortedDefinition) {
  auto reference = [](const Points3f& points, double cell, double quantum) {
    struct E {
      std::array<int64_t, 3> key;
      std::array<int32_t, 3> q;
      size_t i;
    };
    std::vector<E> es;
    for (size_t i = 0; i < points.size(); ++i) {
      E e{{}, {}, i};
      for (int a = 0; a < 3; ++a) {
        e.q[a] = static_cast<int32_t>(std::round(points[i][a] / static_cast<double>(static_cast<float>(quantum))));
        e.key[a] = static_cast<int64_t>(std::floor(points[i][a] * (1.0 / cell)));
      }
      es.push_back(e);
    }
    std::sort(es.begin(), es.end(), [](const E& a, const E& b) {
      return std::tie(a.key[2], a.key[1], a.key[0], a.i) < std::tie(b.key[2], b.key[1], b.key[0], b.i);
    });
    std::vector<std::array<int32_t, 3>> out;
    for (size_t k = 0; k < es.size(); ++k)
      if (k == 0 || es[k].key != es[k - 1].key) out.push_back(es[k].q);
    return out;
  };
  for (const double cell : {0.025, 0.01, 0.1}) {
    Points3f points = Cloud(20000, 7);
    const Points3f again = Cloud(5000, 7);  // repeats: the first of each must win
    points.insert(points.end(), again.begin(), again.end());
    RelativeScanOptions options;
    options.cell_m = cell;
    EXPECT_EQ(MakeRelativeScan(points, KinectMount(), 8.0, options).points, reference(points, cell, 0.001)) << cell;
  }
  // Two points 4 km apart at 1 mm cells: the box has 4e6 cells along x, beyond the bitmap's bound.
  Points3f far = Cloud(1000, 3);
  far.emplace_back(4000.0f, 1.0f, 1.0f);
  far.emplace_back(-1.0f, 2000.0f, 3.0f);
  RelativeScanOptions fine;
  fine.cell_m = 0.001;
  EXPECT_EQ(MakeRelativeScan(far, KinectMount(), 8.0, fine).points, reference(far, 0.001, 0.001));
}

TEST(RelativeScanTest, CodecIsExactBitForBit) {
  const RelativeScan scan = MakeRelativeScan(Cloud(5000, 3), KinectMount(), 6.5, {0.025, 0.001});
  const std::string bytes = EncodeRelativeScan(scan);
  ASSERT_TRUE(IsRelativeScan(bytes));
  const RelativeScan again = DecodeRelativeScan(bytes);
  EXPECT_EQ(again.points, scan.points);
  EXPECT_TRUE(again.T_base_sensor.matrix() == scan.T_base_sensor.matrix());  // not a rounded quaternion
  EXPECT_EQ(again.max_range_m, scan.max_range_m);
  EXPECT_EQ(again.quantum_m, scan.quantum_m);
  const Pose3 at = PoseFromArray({3.2, -1.1, 0.0, 0.0, 0.0, 0.3826834, 0.9238795});
  EXPECT_EQ(PointsInMap(again, at), PointsInMap(scan, at));
}

TEST(RelativeScanTest, CorruptRecordsAreRefused) {
  const std::string good = EncodeRelativeScan(MakeRelativeScan(Cloud(50, 4), KinectMount(), -1.0, {0.0, 0.001}));
  for (size_t cut = 0; cut < good.size(); cut += 7) {
    EXPECT_THROW((void)DecodeRelativeScan(good.substr(0, cut)), Error) << cut;
  }
  std::string not_rotation = good;
  double two = 2.0;
  std::memcpy(not_rotation.data() + 4, &two, 8);  // R(0,0) = 2
  EXPECT_THROW((void)DecodeRelativeScan(not_rotation), Error);
  EXPECT_THROW((void)DecodeRelativeScan(good + "x"), Error);
  EXPECT_THROW((void)MakeRelativeScan({{NAN, 0, 0}}, Pose3::Identity(), -1.0, {}), Error);
  EXPECT_THROW((void)MakeRelativeScan({{1e7f, 0, 0}}, Pose3::Identity(), -1.0, {}), Error);
}

TEST(RelativeScanTest, ReplayAtAPoseIsFusionOfItsPointsAtThatPose) {
  OccupancyMap::Options options;
  options.resolution_m = 0.05;
  OccupancyMap fused(options), replayed(options);
  const RelativeScan scan = MakeRelativeScan(Cloud(3000, 5), KinectMount(), 5.0, {0.025, 0.001});
  const Pose3 T_map_base = PoseFromArray({1.0, 2.0, 0.0, 0.0, 0.0, 0.2588190, 0.9659258});
  (void)fused.InsertPointCloud(PointsInMap(scan, T_map_base), OriginInMap(scan, T_map_base), 5.0);
  RecordedScan record;
  record.relative = std::make_shared<const RelativeScan>(DecodeRelativeScan(EncodeRelativeScan(scan)));
  record.node = RecordedScan::Node{"s", 1, 0, T_map_base};
  (void)replayed.Replay(record);
  EXPECT_TRUE(fused.DiffTo(replayed).empty());
  EXPECT_GT(fused.NumLeaves(), 1000u);
}

}  // namespace
}  // namespace mapfuse::core
