#include "mapfuse/core/map_metrics.h"

#include <gtest/gtest.h>

#include <cstdio>

#include "mapfuse/core/error.h"
#include "mapfuse/core/mesh.h"
#include "mapfuse/core/occupancy_map.h"
#include "testing/room_sim.h"

namespace mapfuse::core {
namespace {

constexpr double kResolution = 0.1;
constexpr float kOccupiedLogOdds = 2.0f;
constexpr float kFreeLogOdds = -2.0f;
constexpr int kKeyOffset = 32768;

struct Voxel {
  int x, y, z;
  float log_odds;
  uint8_t depth = kTreeDepth;  ///< < 16 for a pruned leaf; x, y, z then its lowest corner
};

/// A map holding exactly these leaves (voxel indices: centre = (i + 0.5) * resolution).
OccupancyMap::Options WithResolution(double resolution_m) {
  OccupancyMap::Options options;
  options.resolution_m = resolution_m;
  return options;
}

OccupancyMap MakeMap(const std::vector<Voxel>& voxels, double resolution = kResolution) {
  OccupancyMap map(WithResolution(resolution));
  ChangeSet changes;
  for (const Voxel& v : voxels) {
    const uint64_t morton =
        MortonEncode(static_cast<uint16_t>(v.x + kKeyOffset), static_cast<uint16_t>(v.y + kKeyOffset),
                     static_cast<uint16_t>(v.z + kKeyOffset));
    const int cleared_bits = 3 * (kTreeDepth - v.depth);
    changes.changes.push_back({{(morton >> cleared_bits) << cleared_bits, v.depth}, {}, {true, v.log_odds}});
  }
  Normalize(changes);
  map.Apply(changes);
  return map;
}

Box3d VoxelBox(int x0, int y0, int z0, int x1, int y1, int z1) {  // voxels [x0, x1] ... inclusive
  return {kResolution * Eigen::Vector3d(x0 + 0.25, y0 + 0.25, z0 + 0.25),
          kResolution * Eigen::Vector3d(x1 + 0.75, y1 + 0.75, z1 + 0.75)};
}

TEST(MapMetricsTest, IdenticalMapsScorePerfectly) {
  const std::vector<Voxel> voxels = {
      {0, 0, 0, kOccupiedLogOdds}, {1, 0, 0, kOccupiedLogOdds}, {2, 0, 0, kFreeLogOdds}};
  const MapQuality q =
      CompareMaps(MakeMap(voxels), MakeMap(voxels), {VoxelBox(2, 0, 0, 2, 0, 0)}, VoxelBox(0, 0, 0, 2, 0, 0));
  EXPECT_DOUBLE_EQ(q.completeness, 1.0);
  EXPECT_DOUBLE_EQ(q.precision, 1.0);
  EXPECT_DOUBLE_EQ(q.openings_preserved, 1.0);
  EXPECT_DOUBLE_EQ(q.unknown_inside, 0.0);
  EXPECT_EQ(q.reference_occupied, 2u);
  EXPECT_EQ(q.opening_free, 1u);
  EXPECT_EQ(q.interior, 3u);
}

TEST(MapMetricsTest, KnownAnswersOnAHandMadeRoom) {
  // Reference: a wall of 4 occupied voxels (x = 0, y = 0..3), a door voxel at y = 4 free, and a
  // free interior x = 1..2, y = 0..4.
  std::vector<Voxel> reference_voxels;
  for (int y = 0; y < 4; ++y) reference_voxels.push_back({0, y, 0, kOccupiedLogOdds});
  reference_voxels.push_back({0, 4, 0, kFreeLogOdds});
  for (int x = 1; x <= 2; ++x) {
    for (int y = 0; y <= 4; ++y) reference_voxels.push_back({x, y, 0, kFreeLogOdds});
  }
  // Map: 3 of the 4 wall voxels, the door closed (occupied), one spurious occupied voxel inside,
  // 6 interior voxels free, the other 3 unknown.
  std::vector<Voxel> map_voxels = {{0, 0, 0, kOccupiedLogOdds},
                                   {0, 1, 0, kOccupiedLogOdds},
                                   {0, 2, 0, kOccupiedLogOdds},
                                   {0, 4, 0, kOccupiedLogOdds},
                                   {1, 0, 0, kOccupiedLogOdds}};
  for (int y = 1; y <= 4; ++y) map_voxels.push_back({1, y, 0, kFreeLogOdds});
  for (int y = 0; y <= 1; ++y) map_voxels.push_back({2, y, 0, kFreeLogOdds});

  const Box3d door = VoxelBox(0, 4, 0, 0, 4, 0);
  const Box3d interior = VoxelBox(1, 0, 0, 2, 4, 0);
  const MapQuality q = CompareMaps(MakeMap(map_voxels), MakeMap(reference_voxels), {door}, interior);
  EXPECT_EQ(q.reference_occupied, 4u);
  EXPECT_EQ(q.reference_occupied_found, 3u);
  EXPECT_DOUBLE_EQ(q.completeness, 0.75);
  EXPECT_EQ(q.map_occupied, 5u);
  EXPECT_EQ(q.map_occupied_confirmed, 3u);
  EXPECT_DOUBLE_EQ(q.precision, 0.6);
  EXPECT_EQ(q.opening_free, 1u);
  EXPECT_EQ(q.opening_free_kept, 0u);
  EXPECT_DOUBLE_EQ(q.openings_preserved, 0.0);
  EXPECT_EQ(q.interior, 10u);
  EXPECT_EQ(q.interior_unknown, 3u);  // (2, 2..4)
  EXPECT_DOUBLE_EQ(q.unknown_inside, 0.3);
}

TEST(MapMetricsTest, PrunedLeavesCountAsAllTheirVoxels) {
  // One depth-15 leaf (2 x 2 x 2 voxels at 0..1) in the reference; the map has two of its voxels.
  const OccupancyMap reference = MakeMap({{0, 0, 0, kOccupiedLogOdds, kTreeDepth - 1}});
  const OccupancyMap map = MakeMap({{0, 0, 0, kOccupiedLogOdds}, {1, 1, 1, kOccupiedLogOdds}});
  const MapQuality q = CompareMaps(map, reference, {}, VoxelBox(0, 0, 0, 1, 1, 1));
  EXPECT_EQ(q.reference_occupied, 8u);
  EXPECT_DOUBLE_EQ(q.completeness, 0.25);
  EXPECT_DOUBLE_EQ(q.precision, 1.0);
  // And the other way round: the map's pruned leaf is 8 voxels, 2 of them confirmed.
  const MapQuality r = CompareMaps(reference, map, {}, VoxelBox(0, 0, 0, 1, 1, 1));
  EXPECT_EQ(r.map_occupied, 8u);
  EXPECT_DOUBLE_EQ(r.precision, 0.25);
  EXPECT_DOUBLE_EQ(r.completeness, 1.0);
}

TEST(MapMetricsTest, OpeningsOnlyCountVoxelsTheReferenceCallsFree) {
  // The opening box also covers an occupied reference voxel (the frame) and an unknown one.
  const OccupancyMap reference =
      MakeMap({{0, 0, 0, kOccupiedLogOdds}, {1, 0, 0, kFreeLogOdds}, {2, 0, 0, kFreeLogOdds}});
  const OccupancyMap map = MakeMap({{1, 0, 0, kFreeLogOdds}});
  const MapQuality q = CompareMaps(map, reference, {VoxelBox(0, 0, 0, 3, 0, 0)}, VoxelBox(0, 0, 0, 0, 0, 0));
  EXPECT_EQ(q.opening_free, 2u);
  EXPECT_EQ(q.opening_free_kept, 1u);
  EXPECT_DOUBLE_EQ(q.openings_preserved, 0.5);
}

TEST(MapMetricsTest, EmptyMapAgainstEmptyReference) {
  const MapQuality q = CompareMaps(MakeMap({}), MakeMap({}), {}, VoxelBox(0, 0, 0, 1, 1, 1));
  EXPECT_DOUBLE_EQ(q.completeness, 1.0);
  EXPECT_DOUBLE_EQ(q.precision, 1.0);
  EXPECT_DOUBLE_EQ(q.openings_preserved, 1.0);
  EXPECT_EQ(q.interior, 8u);
  EXPECT_DOUBLE_EQ(q.unknown_inside, 1.0);
}

TEST(MapMetricsTest, FusedScanAgainstItselfCountsEveryOccupiedVoxel) {
  // A wall fused normally (pruned free space included): the counts match the map's own leaves.
  OccupancyMap map(WithResolution(kResolution));
  Points3f wall;
  for (int y = -5; y <= 5; ++y) {
    for (int z = -5; z <= 5; ++z) wall.emplace_back(1.05f, 0.1f * y + 0.05f, 0.1f * z + 0.05f);
  }
  map.InsertPointCloud(wall, Eigen::Vector3f(0.05f, 0.05f, 0.05f));
  std::vector<LeafInfo> occupied;
  map.LeavesInBox(Box3d{Eigen::Vector3d::Constant(-10), Eigen::Vector3d::Constant(10)}, VoxelState::kOccupied,
                  100000, occupied);
  const MapQuality q = CompareMaps(map, map, {}, VoxelBox(0, 0, 0, 9, 0, 0));  // the ray along +x
  EXPECT_EQ(q.reference_occupied, occupied.size());
  EXPECT_EQ(q.reference_occupied, wall.size());
  EXPECT_DOUBLE_EQ(q.completeness, 1.0);
  EXPECT_DOUBLE_EQ(q.precision, 1.0);
  EXPECT_EQ(q.interior, 10u);
  EXPECT_DOUBLE_EQ(q.unknown_inside, 0.0);
}

// ---- the simulated room (tests/testing/room_sim) ----

constexpr double kRoomResolution = 0.1;
constexpr double kIgOffsetM = 0.03;

TEST(MapMetricsRoomTest, GroundTruthAgainstItselfIsPerfect) {
  const testing::RoomSpec room;
  const OccupancyMap truth = testing::GroundTruth(room, {.resolution_m = kRoomResolution});
  const MapQuality q = CompareMaps(truth, truth, testing::Openings(room), testing::Interior(room));
  EXPECT_DOUBLE_EQ(q.completeness, 1.0);
  EXPECT_DOUBLE_EQ(q.precision, 1.0);
  EXPECT_DOUBLE_EQ(q.openings_preserved, 1.0);
  EXPECT_DOUBLE_EQ(q.unknown_inside, 0.0);
  EXPECT_GT(q.opening_free, 0u);
  // The shell of a 5 x 4 x 2.6 m room, 0.2 m thick, minus openings, plus furniture: about 23 m^3.
  EXPECT_GT(q.reference_occupied, 20000u);
}

TEST(MapMetricsRoomTest, SimulatedSlamCloudIsPreciseButIncomplete) {
  const testing::RoomSpec room;
  const OccupancyMap truth = testing::GroundTruth(room, {.resolution_m = kRoomResolution});
  OccupancyMap map(WithResolution(kRoomResolution));
  const std::vector<testing::SimulatedFrame> frames =
      testing::RenderDepth(room, testing::RoomTrajectory(room, 24, 12), testing::DepthCameraSpec{});
  ASSERT_EQ(frames.size(), 36u);
  for (const testing::SimulatedFrame& f : frames) {
    EXPECT_FALSE(f.points_map.empty());
    map.InsertPointCloud(f.points_map, f.origin_map);
  }
  const MapQuality q = CompareMaps(map, truth, testing::Openings(room), testing::Interior(room));
  std::printf("slam alone: completeness %.3f precision %.3f openings %.3f unknown %.3f\n", q.completeness,
              q.precision, q.openings_preserved, q.unknown_inside);
  // A camera sees surfaces, not wall interiors: the shell's volume is mostly missing.
  EXPECT_LT(q.completeness, 0.5);
  EXPECT_GT(q.precision, 0.5);
  // Returns from the surroundings beyond the door and window carve them free.
  EXPECT_GT(q.openings_preserved, 0.9);
}

TEST(MapMetricsRoomTest, InitialGuessMeshIsOffsetAndCoversTheShell) {
  const testing::RoomSpec room;
  const TriangleMesh exact = testing::RoomMesh(room, 0.0);
  const TriangleMesh off = testing::RoomMesh(room, kIgOffsetM);
  EXPECT_NEAR(SurfaceArea(exact), SurfaceArea(off), 1e-6);
  EXPECT_TRUE(
      off.vertices[0].isApprox(exact.vertices[0] + kIgOffsetM * Eigen::Vector3d(0.8, 0.6, 0.0), 1e-9));
  // Fused from the room's centre, the IG sampled at resolution / 2 marks the shell's surface
  // voxels: all but the furniture's against the surface truth, and nothing outside the solid
  // volume (the mesh's faces between wall pieces lie inside the walls).
  OccupancyMap map(WithResolution(kRoomResolution));
  map.InsertPointCloud(SampleSurface(exact, kRoomResolution / 2),
                       (room.origin_m + room.size_m / 2).cast<float>());
  const OccupancyMap surfaces =
      testing::GroundTruth(room, {.resolution_m = kRoomResolution, .surfaces_only = true});
  const OccupancyMap volume = testing::GroundTruth(room, {.resolution_m = kRoomResolution});
  const MapQuality q = CompareMaps(map, surfaces, testing::Openings(room), testing::Interior(room));
  std::printf("ig alone vs surfaces: completeness %.3f precision %.3f openings %.3f unknown %.3f\n",
              q.completeness, q.precision, q.openings_preserved, q.unknown_inside);
  EXPECT_GT(q.completeness, 0.9);
  EXPECT_LT(q.completeness, 1.0);  // the furniture is not in the IG
  EXPECT_DOUBLE_EQ(CompareMaps(map, volume, {}, testing::Interior(room)).precision, 1.0);
}

TEST(MapMetricsRoomTest, NoiseFreeRenderingLandsOnSurfacesWithinTheValidRange) {
  const testing::RoomSpec room;
  testing::DepthCameraSpec camera;
  camera.noise = false;
  camera.missing_fraction = 0.0;
  std::vector<Box3d> solids = testing::SolidBoxes(room);
  for (const Box3d& b : testing::SurroundingBoxes(room)) solids.push_back(b);
  const auto frames = testing::RenderDepth(room, testing::RoomTrajectory(room, 4, 4), camera);
  size_t points = 0;
  for (const testing::SimulatedFrame& f : frames) {
    const Eigen::Vector3d forward = f.T_map_camera.linear().col(2);
    for (const Eigen::Vector3f& p : f.points_map) {
      const Eigen::Vector3d q = p.cast<double>();
      const double depth = (q - f.origin_map.cast<double>()).dot(forward);
      EXPECT_GE(depth, camera.min_depth_m - 1e-4);
      EXPECT_LE(depth, camera.max_depth_m + 1e-4);
      double distance = 1e9;  // to the nearest box surface
      for (const Box3d& b : solids) {
        const Eigen::Vector3d outside = (b.min - q).cwiseMax(q - b.max).cwiseMax(0.0);
        const double inside = std::min((q - b.min).minCoeff(), (b.max - q).minCoeff());
        distance = std::min(distance, outside.norm() > 0 ? outside.norm() : std::max(inside, 0.0));
      }
      EXPECT_LT(distance, 1e-5);
      ++points;
    }
  }
  // Every pixel returns: the room is closed by its surroundings.
  EXPECT_EQ(points, frames.size() * camera.width_px * camera.height_px);
}

TEST(MapMetricsRoomTest, RenderingIsDeterministicPerSeed) {
  const testing::RoomSpec room;
  const auto poses = testing::RoomTrajectory(room, 3, 2);
  testing::DepthCameraSpec camera;
  const auto a = testing::RenderDepth(room, poses, camera);
  const auto b = testing::RenderDepth(room, poses, camera);
  camera.seed = 2;
  const auto c = testing::RenderDepth(room, poses, camera);
  ASSERT_EQ(a.size(), 5u);
  EXPECT_EQ(a[0].points_map, b[0].points_map);
  EXPECT_NE(a[0].points_map, c[0].points_map);
  // About missing_fraction of the returns are dropped.
  const double kept = static_cast<double>(a[0].points_map.size()) / (camera.width_px * camera.height_px);
  EXPECT_NEAR(kept, 1.0 - camera.missing_fraction, 0.02);
}

TEST(MapMetricsMalformedTest, WorkOverTheLimitIsRefusedBeforeItStarts) {
  // One pruned leaf of depth 10 is 8^6 = 262 144 voxels to query.
  const OccupancyMap huge = MakeMap({{0, 0, 0, kOccupiedLogOdds, 10}});
  const OccupancyMap small = MakeMap({{0, 0, 0, kOccupiedLogOdds}});
  try {
    (void)CompareMaps(small, huge, {}, Box3d{}, 100000);
    FAIL() << "expected too_large";
  } catch (const Error& e) {
    EXPECT_EQ(e.reason(), "too_large");
  }
  EXPECT_EQ(CompareMaps(small, huge, {}, Box3d{}, 300000).reference_occupied, 262144u);
  // Boxes count too, and far-away boxes are harmless.
  EXPECT_THROW((void)CompareMaps(small, small, {VoxelBox(0, 0, 0, 99, 99, 99)}, Box3d{}, 100000), Error);
  const Box3d far{Eigen::Vector3d::Constant(1e300), Eigen::Vector3d::Constant(1e300)};
  EXPECT_EQ(CompareMaps(small, small, {far}, far, 100).opening_free, 0u);
}

TEST(MapMetricsMalformedTest, ResolutionMismatchIsRejected) {
  try {
    (void)CompareMaps(MakeMap({}, 0.1), MakeMap({}, 0.05), {}, Box3d{});
    FAIL();
  } catch (const Error& e) {
    EXPECT_EQ(e.reason(), "resolution_mismatch");
  }
}

}  // namespace
}  // namespace mapfuse::core
