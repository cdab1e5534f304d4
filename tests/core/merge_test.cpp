#include "mapfuse/core/merge.h"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <sstream>

#include "mapfuse/core/error.h"
#include "mapfuse/core/map_metrics.h"
#include "mapfuse/core/mesh.h"
#include "mapfuse/core/mesh_volume.h"
#include "mapfuse/core/occupancy_map.h"
#include "testing/room_sim.h"

namespace mapfuse::core {
namespace {

OccupancyMap::Options Res(double resolution_m) {
  OccupancyMap::Options o;
  o.resolution_m = resolution_m;
  return o;
}

std::string Bytes(const OccupancyMap& map) {
  std::ostringstream out;
  map.WriteFull(out);
  return out.str();
}

float LogOddsAt(const OccupancyMap& map, const Eigen::Vector3d& p) {
  const PointResult r = map.QueryPoint(p);
  return std::log(r.probability / (1.0f - r.probability));
}

// ---- recorded scans ----

Points3f Wall(float x, int half = 5, double res = 0.1) {
  Points3f wall;
  for (int y = -half; y <= half; ++y) {
    for (int z = -half; z <= half; ++z) {
      wall.emplace_back(x, static_cast<float>(res * y + 0.013), static_cast<float>(res * z + 0.027));
    }
  }
  return wall;
}

TEST(RecordedScanTest, ReplayGivesTheSameTreeAsTheOriginalScans) {
  OccupancyMap original(Res(0.1));
  std::vector<RecordedScan> records;
  const Eigen::Vector3f origins[] = {{0.05f, 0.05f, 0.05f}, {0.31f, -0.2f, 0.11f}, {-0.4f, 0.3f, 0.0f}};
  for (int i = 0; i < 3; ++i) {
    Points3f scan = Wall(1.0f + 0.37f * i);
    scan.push_back(scan.front() + Eigen::Vector3f(0.001f, 0.001f, 0.0f));  // a duplicate voxel
    original.InsertPointCloud(scan, origins[i], i == 2 ? 1.2 : -1.0, &records.emplace_back());
  }
  EXPECT_LE(records[0].endpoints.size(), 121u);  // unique voxels, not points
  OccupancyMap replayed(Res(0.1));
  for (const RecordedScan& r : records) {
    const RecordedScan decoded = DecodeRecordedScan(EncodeRecordedScan(r));
    EXPECT_EQ(decoded.endpoints, r.endpoints);
    EXPECT_EQ(decoded.origin_map, r.origin_map);
    EXPECT_EQ(decoded.max_range_m, r.max_range_m);
    replayed.Replay(decoded);
  }
  EXPECT_EQ(Bytes(replayed), Bytes(original));
  // Record() without inserting gives the same record.
  EXPECT_EQ(original.Record(Wall(1.0f), origins[0]).endpoints, records[0].endpoints);
}

TEST(RecordedScanTest, CorruptRecordsAreRejected) {
  OccupancyMap map(Res(0.1));
  RecordedScan r;
  map.InsertPointCloud(Wall(1.0f), Eigen::Vector3f::Zero(), -1.0, &r);
  const std::string good = EncodeRecordedScan(r);
  for (size_t cut : {size_t{0}, size_t{3}, size_t{10}, good.size() - 1}) {
    EXPECT_THROW((void)DecodeRecordedScan(good.substr(0, cut)), Error) << cut;
  }
  std::string bad_magic = good;
  bad_magic[0] = 'X';
  EXPECT_THROW((void)DecodeRecordedScan(bad_magic), Error);
  EXPECT_THROW((void)DecodeRecordedScan(good + "x"), Error);
  // Deltas that wrap around 2^64 back into range would hand unsorted codes to the fusion.
  RecordedScan two;
  two.endpoints = {5, 9};
  std::string wrapped = EncodeRecordedScan(two);
  wrapped.resize(wrapped.size() - 1);  // drop the second delta (4, one byte)
  for (int i = 0; i < 9; ++i) wrapped.push_back(static_cast<char>(0xFF));
  wrapped.push_back(static_cast<char>(0x01));  // 2^64 - 1: 5 + (2^64 - 1) wraps to 4
  EXPECT_THROW((void)DecodeRecordedScan(wrapped), Error);
}

TEST(RecordedScanTest, RaysTooLongForTheirBudgetAreRefusedWithoutHarm) {
  // 5000 rays (two casting threads) from 1.5 km away at 5 cm: the sparse fallback would store
  // ~2 G steps. Refused before casting; the map is unchanged and still usable.
  OccupancyMap map(Res(0.05));
  Points3f points;
  for (int i = 0; i < 5000; ++i) points.emplace_back(0.05f * (i % 100), 0.05f * (i / 100), 0.0f);
  try {
    map.InsertPointCloud(points, Eigen::Vector3f(1500.0f, 1500.0f, 1500.0f));
    FAIL() << "expected too_large";
  } catch (const Error& e) {
    EXPECT_EQ(e.code(), ErrorCode::kPayloadTooLarge);
    EXPECT_EQ(e.reason(), "too_large");
  }
  EXPECT_EQ(map.NumLeaves(), 0u);
  EXPECT_FALSE(map.InsertPointCloud(points, Eigen::Vector3f(1.0f, 1.0f, 1.0f)).empty());
}

// ---- the update primitives ----

TEST(MergePrimitivesTest, OneCloudUpdatesEveryVoxelOnceOccupiedWinning) {
  // Two scans hit the same wall; a third passes through the wall's voxels.
  OccupancyMap map(Res(0.1));
  std::vector<RecordedScan> scans;
  scans.push_back(map.Record(Wall(1.0f), Eigen::Vector3f(0.05f, 0.05f, 0.05f)));
  scans.push_back(map.Record(Wall(1.0f), Eigen::Vector3f(0.15f, 0.05f, 0.05f)));
  scans.push_back(map.Record(Wall(2.0f), Eigen::Vector3f(0.05f, 0.05f, 0.05f)));
  map.InsertAsOneCloud(scans);
  const float hit = LogOdds(0.7), miss = LogOdds(0.4);
  EXPECT_NEAR(LogOddsAt(map, {1.0, 0.013, 0.027}), hit, 1e-4);  // hit twice, crossed once: one hit
  EXPECT_NEAR(LogOddsAt(map, {2.0, 0.013, 0.027}), hit, 1e-4);
  EXPECT_NEAR(LogOddsAt(map, {0.55, 0.013, 0.027}), miss, 1e-4);  // crossed by three rays: one miss
  // Scan by scan, the same voxels get every update.
  OccupancyMap incremental(Res(0.1));
  for (const RecordedScan& s : scans) incremental.Replay(s);
  EXPECT_NEAR(LogOddsAt(incremental, {1.0, 0.013, 0.027}), 2 * hit + miss, 1e-4);
  EXPECT_NEAR(LogOddsAt(incremental, {0.55, 0.013, 0.027}), 3 * miss, 1e-4);
}

TEST(MergePrimitivesTest, UpdateVoxelsSetsAPriorOnAnEmptyMap) {
  OccupancyMap map(Res(0.1));
  map.UpdateVoxels({{1.05f, 0.05f, 0.05f}, {1.06f, 0.04f, 0.05f}}, 1.5f, {{1.05f, 0.05f, 0.05f}, {2.05f, 0.05f, 0.05f}},
                   -0.7f);
  EXPECT_NEAR(LogOddsAt(map, {1.05, 0.05, 0.05}), 1.5f, 1e-4);  // occupied wins, once
  EXPECT_NEAR(LogOddsAt(map, {2.05, 0.05, 0.05}), -0.7f, 1e-4);
  EXPECT_EQ(map.QueryPoint({3.05, 0.05, 0.05}).state, VoxelState::kUnknown);
  EXPECT_THROW(map.UpdateVoxels({{NAN, 0, 0}}, 1.0f, {}, 0.0f), Error);
}

TEST(MergePrimitivesTest, AFewFreeObservationsReopenAPriorButNotAMeasuredSurface) {
  // A door voxel the IG wrongly closes: prior 0.7 (0.847); each ray through it adds -0.405.
  const OccupancyMap::Options options = Res(0.1);
  InitialGuessPoints ig;
  ig.surface_map = {{1.05f, 0.05f, 0.05f}};
  std::vector<RecordedScan> scans;
  OccupancyMap scratch(options);
  for (int i = 0; i < 3; ++i) scans.push_back(scratch.Record({{2.05f, 0.05f, 0.05f}}, Eigen::Vector3f(0.05f, 0.05f, 0.05f)));
  MergeOptions prior;
  prior.strategy = MergeStrategy::kPrior;
  prior.enclosed = EnclosedPrior::kNone;
  std::vector<RecordedScan> two(scans.begin(), scans.begin() + 2);
  EXPECT_EQ(BuildMerged(options, ig, two, prior).QueryPoint({1.05, 0.05, 0.05}).state, VoxelState::kOccupied);
  EXPECT_EQ(BuildMerged(options, ig, scans, prior).QueryPoint({1.05, 0.05, 0.05}).state, VoxelState::kFree);
  // The iterative paper strategy sees all three scans as one cloud: one miss, the door stays shut,
  // however many times SL is inserted after IG (each SL insertion is one miss, each IG one hit).
  MergeOptions iterative;
  iterative.strategy = MergeStrategy::kIterative;
  iterative.sequence = {MergeStep::kInitialGuess, MergeStep::kSlam};
  EXPECT_EQ(BuildMerged(options, ig, scans, iterative).QueryPoint({1.05, 0.05, 0.05}).state, VoxelState::kOccupied);
  iterative.sequence = {MergeStep::kInitialGuess, MergeStep::kSlam, MergeStep::kSlam, MergeStep::kSlam};
  EXPECT_EQ(BuildMerged(options, ig, scans, iterative).QueryPoint({1.05, 0.05, 0.05}).state, VoxelState::kFree);
}

TEST(MergePrimitivesTest, InvalidOptionsAreRejected) {
  const OccupancyMap::Options options = Res(0.1);
  MergeOptions o;
  o.strategy = MergeStrategy::kIterative;
  EXPECT_THROW((void)BuildMerged(options, {}, {}, o), Error);  // empty sequence
  o.sequence = {MergeStep::kSlam};
  o.ig_probability = 0.5;
  EXPECT_THROW((void)BuildMerged(options, {}, {}, o), Error);
  o = {};
  o.prior_probability = 0.99;  // above clamp_max 0.971
  EXPECT_THROW((void)BuildMerged(options, {}, {}, o), Error);
  o = {};
  o.enclosed = EnclosedPrior::kFree;
  o.enclosed_probability = 0.7;
  EXPECT_THROW((void)BuildMerged(options, {}, {}, o), Error);
}

// ---- the simulated room: the evidence of docs/merging.md at test scale ----

constexpr double kRes = 0.1;
constexpr double kOffsetM = 0.03;

/// Voxel centres inside the IG's shell boxes (what the enclosed volume of RoomMesh is).
Points3f ShellVoxels(const testing::RoomSpec& room, double res) {
  std::vector<Box3d> shell = testing::SolidBoxes(room);
  shell.resize(shell.size() - room.furniture.size());
  const Eigen::Vector3d offset = kOffsetM * Eigen::Vector3d(0.8, 0.6, 0.0);
  Points3f out;
  OccupancyMap scratch(Res(res));
  for (Box3d b : shell) {
    b.min += offset;
    b.max += offset;
    for (double x = (std::ceil(b.min.x() / res - 0.5) + 0.5) * res; x <= b.max.x(); x += res) {
      for (double y = (std::ceil(b.min.y() / res - 0.5) + 0.5) * res; y <= b.max.y(); y += res) {
        for (double z = (std::ceil(b.min.z() / res - 0.5) + 0.5) * res; z <= b.max.z(); z += res) {
          out.emplace_back(x, y, z);
        }
      }
    }
  }
  return out;
}

struct Row {
  const char* name;
  MapQuality volume;    ///< against the whole volume of walls and furniture
  MapQuality shell;     ///< completeness of the walls, floor and ceiling (what an IG models)
  MapQuality knowable;  ///< against the shell's volume and the furniture's surfaces
};

class MergeRoomTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    const testing::RoomSpec room;
    OccupancyMap scratch(Res(kRes));
    testing::DepthCameraSpec camera;
    camera.width_px = 128;
    camera.height_px = 96;
    const int loop = 48;
    const auto frames = testing::RenderDepth(room, testing::RoomTrajectory(room, loop, loop / 2), camera);
    measurements_ = new std::vector<RecordedScan>;
    for (const auto& f : frames) measurements_->push_back(scratch.Record(f.points_map, f.origin_map));
    ig_ = new InitialGuessPoints;
    ig_->surface_map = SampleSurface(testing::RoomMesh(room, kOffsetM), kRes / 2);
    // What the server computes (core::VoxelsInside), checked against the boxes the mesh is made of.
    ig_->enclosed_map = VoxelsInside(testing::RoomMesh(room, kOffsetM), kRes, 100'000'000).centres;
    volume_ = new OccupancyMap(testing::GroundTruth(room, {.resolution_m = kRes}));
    knowable_ = new OccupancyMap(testing::GroundTruth(room, {.resolution_m = kRes, .furniture_interior_unknown = true}));
    testing::RoomSpec bare = room;
    bare.furniture.clear();
    shell_ = new OccupancyMap(testing::GroundTruth(bare, {.resolution_m = kRes}));
  }
  static void TearDownTestSuite() {
    delete measurements_;
    delete ig_;
    delete volume_;
    delete knowable_;
    delete shell_;
  }

  static Row Evaluate(const char* name, const OccupancyMap& map) {
    const testing::RoomSpec room;
    Row row{name, CompareMaps(map, *volume_, testing::Openings(room), testing::Interior(room)),
            CompareMaps(map, *shell_, {}, testing::Interior(room)),
            CompareMaps(map, *knowable_, {}, testing::Interior(room))};
    std::printf("%-10s completeness: all %.3f shell %.3f knowable %.3f | precision %.3f | openings %.3f | "
                "unknown inside %.3f\n",
                name, row.volume.completeness, row.shell.completeness, row.knowable.completeness,
                row.volume.precision, row.volume.openings_preserved, row.volume.unknown_inside);
    return row;
  }

  static Row Merge(const char* name, MergeOptions options) {
    const testing::RoomSpec room;
    options.ig_origin_map = (room.origin_m + room.size_m / 2).cast<float>();
    return Evaluate(name, BuildMerged(Res(kRes), *ig_, *measurements_, options));
  }

  static Row Iterative(const char* name, std::vector<MergeStep> steps) {
    MergeOptions o;
    o.strategy = MergeStrategy::kIterative;
    o.sequence = std::move(steps);
    return Merge(name, o);
  }

  static std::vector<RecordedScan>* measurements_;
  static InitialGuessPoints* ig_;
  static OccupancyMap* volume_;
  static OccupancyMap* knowable_;
  static OccupancyMap* shell_;
};
std::vector<RecordedScan>* MergeRoomTest::measurements_ = nullptr;
InitialGuessPoints* MergeRoomTest::ig_ = nullptr;
OccupancyMap* MergeRoomTest::volume_ = nullptr;
OccupancyMap* MergeRoomTest::knowable_ = nullptr;
OccupancyMap* MergeRoomTest::shell_ = nullptr;

using enum MergeStep;

TEST_F(MergeRoomTest, TheMeshEnclosesExactlyTheShellBoxes) {
  const testing::RoomSpec room;
  OccupancyMap scratch(Res(kRes));
  EXPECT_EQ(scratch.VoxelCodes(ig_->enclosed_map), scratch.VoxelCodes(ShellVoxels(room, kRes)));
  EXPECT_GT(ig_->enclosed_map.size(), 10000u);
}

TEST_F(MergeRoomTest, PriorCompletesTheShellAndKeepsTheOpenings) {
  OccupancyMap streamed(Res(kRes));
  for (const RecordedScan& s : *measurements_) streamed.Replay(s);
  const Row slam = Evaluate("slam", streamed);
  std::vector<Row> iterative = {
      Iterative("sl", {kSlam}),
      Iterative("ig+sl", {kInitialGuess, kSlam}),
      Iterative("ig+sl+sl", {kInitialGuess, kSlam, kSlam}),
      Iterative("sl+ig", {kSlam, kInitialGuess}),
      Iterative("ig+sl+sl+sl", {kInitialGuess, kSlam, kSlam, kSlam}),
  };
  MergeOptions online;
  online.strategy = MergeStrategy::kOnline;
  const Row on = Merge("online", online);
  MergeOptions prior;
  prior.strategy = MergeStrategy::kPrior;
  const Row pr = Merge("prior", prior);

  // SLAM alone misses most of the shell (a camera sees surfaces, not wall volume nor the ceiling
  // corners) but keeps the openings.
  EXPECT_LT(slam.shell.completeness, 0.3);
  EXPECT_GT(slam.volume.openings_preserved, 0.95);
  // The target: complete shell and open door and window at once, with precision no worse than the
  // iterative merges.
  EXPECT_GE(pr.shell.completeness, 0.99);
  EXPECT_GE(pr.volume.openings_preserved, 0.95);
  EXPECT_GT(pr.volume.completeness, 0.9);
  for (const Row& row : iterative) {
    EXPECT_LT(row.shell.completeness, 0.9) << row.name;  // an IG cloud covers surfaces, not volume
    EXPECT_LE(row.volume.precision, pr.volume.precision + 0.01) << row.name;
  }
  EXPECT_LT(on.shell.completeness, 0.9);
  // The free prior from the model's centre leaves nothing of the room unknown, like the IG rays of
  // the iterative merges, and keeps the openings as well as they do.
  EXPECT_LT(pr.volume.unknown_inside, 0.01);
  EXPECT_GE(pr.volume.openings_preserved, iterative[1].volume.openings_preserved - 0.005);
  // The IG fills what SLAM missed of the shell's surface.
  EXPECT_GT(iterative[1].shell.completeness, 2 * slam.shell.completeness);
}

TEST_F(MergeRoomTest, InsertionOrderOnlyMattersAtTheClampingBounds) {
  // Log-odds updates commute; one-cloud insertions update a voxel once per step, far from the
  // clamping bounds after a few steps: "ig, sl" and "sl, ig" give the same map, while a third SL
  // insertion outweighs the IG's hit (0.847 < 3 x 0.405) and reopens what SL sees through.
  MergeOptions o;
  o.strategy = MergeStrategy::kIterative;
  o.ig_origin_map = Eigen::Vector3f(2.5f, 2.0f, 1.3f);
  o.sequence = {kInitialGuess, kSlam};
  const std::string ig_sl = Bytes(BuildMerged(Res(kRes), *ig_, *measurements_, o));
  o.sequence = {kSlam, kInitialGuess};
  EXPECT_EQ(Bytes(BuildMerged(Res(kRes), *ig_, *measurements_, o)), ig_sl);
  o.sequence = {kInitialGuess, kSlam, kSlam, kSlam};
  EXPECT_NE(Bytes(BuildMerged(Res(kRes), *ig_, *measurements_, o)), ig_sl);
  // Saturating the IG (probability at the clamping bound) makes the order matter.
  o.ig_probability = 0.97;
  o.sequence = {kInitialGuess, kInitialGuess, kInitialGuess, kSlam};
  const std::string saturated_first = Bytes(BuildMerged(Res(kRes), *ig_, *measurements_, o));
  o.sequence = {kSlam, kInitialGuess, kInitialGuess, kInitialGuess};
  EXPECT_NE(Bytes(BuildMerged(Res(kRes), *ig_, *measurements_, o)), saturated_first);
}

}  // namespace
}  // namespace mapfuse::core
