#include "mapfuse/rbpf/rbpf.h"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <numbers>

#include "mapfuse/rbpf/evaluation.h"
#include "testing/carmen_log.h"
#include "testing/data_dir.h"
#include "testing/expect_error.h"
#include "testing/laser_sim.h"

namespace mapfuse::rbpf {
namespace {

constexpr uint64_t kSeed = 3;
constexpr int kTestParticles = 10;

// Out along y = 2.5, a turn on the spot, and back: 0.25 m steps in the simulated room.
std::vector<TrajectoryPose> RoomPath() {
  std::vector<TrajectoryPose> path;
  const auto add = [&](double x, double y, double t) {
    const int64_t i = static_cast<int64_t>(path.size());
    path.push_back({i, i * 100'000'000, {x, y, NormalizeAngle(t)}});
  };
  for (double x = 1.0; x <= 6.3; x += 0.25) add(x, 2.5, 0.0);
  for (int k = 1; k <= 4; ++k) add(6.25, 2.5, k * std::numbers::pi / 4);
  for (double x = 6.0; x >= 1.0; x -= 0.25) add(x, 2.5, std::numbers::pi);
  return path;
}

struct Replay {
  std::vector<TrajectoryPose> reference, odometry, estimate;
  std::vector<UpdateResult> results;
};

Replay RunRoom(const RbpfOptions& options, const OdometryNoise& noise) {
  Replay r;
  r.reference = RoomPath();
  r.odometry = MakeNoisyOdometry(r.reference, noise);
  const auto world = testing::TestRoom();
  Rbpf filter(options, r.reference.front().T_map_base);
  for (size_t i = 0; i < r.reference.size(); ++i) {
    const core::LaserScan scan = testing::SimulateScan(world, r.reference[i].T_map_base);
    r.results.push_back(filter.Process({r.odometry[i].stamp_ns, r.odometry[i].T_map_base},
                                       {r.reference[i].id, r.reference[i].stamp_ns, scan}));
  }
  r.estimate = filter.BestTrajectory();
  return r;
}

RbpfOptions TestOptions() {
  RbpfOptions o;
  o.particles = kTestParticles;
  o.linear_update_m = 0.0;  // every scan
  o.seed = kSeed;
  return o;
}

TEST(RbpfTest, SameSeedGivesTheSameTrajectory) {
  const OdometryNoise noise{0.05, 0.0349, 0.02, 0.02, 11};
  const Replay a = RunRoom(TestOptions(), noise);
  const Replay b = RunRoom(TestOptions(), noise);
  ASSERT_EQ(a.estimate.size(), b.estimate.size());
  for (size_t i = 0; i < a.estimate.size(); ++i) {
    EXPECT_EQ(a.estimate[i].T_map_base.x_m, b.estimate[i].T_map_base.x_m) << i;
    EXPECT_EQ(a.estimate[i].T_map_base.y_m, b.estimate[i].T_map_base.y_m) << i;
    EXPECT_EQ(a.estimate[i].T_map_base.theta_rad, b.estimate[i].T_map_base.theta_rad) << i;
    EXPECT_EQ(a.results[i].n_eff, b.results[i].n_eff) << i;
  }
  RbpfOptions other = TestOptions();
  other.seed = kSeed + 1;
  const Replay c = RunRoom(other, noise);
  bool differs = false;
  for (size_t i = 0; i < a.estimate.size(); ++i)
    differs |= a.estimate[i].T_map_base.x_m != c.estimate[i].T_map_base.x_m;
  EXPECT_TRUE(differs);
}

TEST(RbpfTest, BeatsNoisyOdometryInTheSimulatedRoom) {
  const Replay r = RunRoom(TestOptions(), OdometryNoise{0.05, 0.0349, 0.02, 0.02, 11, 1.0});
  ASSERT_EQ(r.estimate.size(), r.reference.size());
  for (size_t i = 0; i < r.estimate.size(); ++i) EXPECT_EQ(r.estimate[i].id, r.reference[i].id);
  const auto relations = MakeRelations(r.reference.size(), {true, 200, 30, 1});
  const RelationError odom = ComputeRelationError(r.reference, r.odometry, relations, Association::kById);
  const RelationError ours = ComputeRelationError(r.reference, r.estimate, relations, Association::kById);
  EXPECT_LT(ours.translation_m.mean, 0.5 * odom.translation_m.mean)
      << "ours " << ours.translation_m.mean << " odometry " << odom.translation_m.mean;
  for (const UpdateResult& u : r.results) {
    EXPECT_TRUE(u.updated);
    EXPECT_GE(u.n_eff, 1.0 - 1e-9);
    EXPECT_LE(u.n_eff, kTestParticles + 1e-9);
  }
}

// The session's view: the poses it was told, with each reported correction applied. It must never
// be further from the filter's best trajectory than the tolerance.
TEST(RbpfTest, ReportedCorrectionsKeepTheSessionWithinTolerance) {
  RbpfOptions o = TestOptions();
  o.particles = 20;
  const auto reference = RoomPath();
  const auto odometry = MakeNoisyOdometry(reference, OdometryNoise{0.1, 0.07, 0.05, 0.03, 4, 1.0});
  const auto world = testing::TestRoom();
  Rbpf filter(o, reference.front().T_map_base);
  std::vector<Pose2> session;
  size_t corrections = 0;
  for (size_t i = 0; i < reference.size(); ++i) {
    const UpdateResult r = filter.Process(
        {odometry[i].stamp_ns, odometry[i].T_map_base},
        {reference[i].id, reference[i].stamp_ns, testing::SimulateScan(world, reference[i].T_map_base)});
    EXPECT_EQ(r.scan_index, i);
    session.push_back(r.T_map_base);
    const std::vector<TrajectoryPose> best = filter.BestTrajectory();
    ASSERT_EQ(best.size(), session.size());
    if (r.trajectory_changed) {
      ++corrections;
      ASSERT_LT(r.first_changed_scan, i);
      for (size_t j = r.first_changed_scan; j < session.size(); ++j) session[j] = best[j].T_map_base;
    }
    for (size_t j = 0; j < session.size(); ++j) {
      EXPECT_LE(std::hypot(session[j].x_m - best[j].T_map_base.x_m, session[j].y_m - best[j].T_map_base.y_m),
                o.correction_tolerance_m + 1e-9)
          << "scan " << j << " after " << i;
      EXPECT_LE(std::abs(NormalizeAngle(session[j].theta_rad - best[j].T_map_base.theta_rad)),
                o.correction_tolerance_rad + 1e-9);
    }
  }
  EXPECT_EQ(filter.BestPose().x_m, filter.BestTrajectory().back().T_map_base.x_m);
  EXPECT_GT(corrections, 0u);  // the noise is high enough that lineages switch (13 with these seeds)
}

TEST(RbpfTest, UpdatesOnlyAfterMovingAndComposesOdometryBetween) {
  RbpfOptions o = TestOptions();
  o.linear_update_m = 1.0;
  o.angular_update_rad = 1.0;
  const auto world = testing::TestRoom();
  const Pose2 start{2.0, 2.5, 0.0};
  Rbpf filter(o, start);
  const Pose2 odom0{10.0, -4.0, 1.0};  // the odometry frame is not the map frame
  EXPECT_TRUE(filter.Process({0, odom0}, {0, 0, testing::SimulateScan(world, start)}).updated);
  const Pose2 step{0.3, 0.0, 0.05};
  const UpdateResult r =
      filter.Process({1, Compose(odom0, step)}, {1, 1, testing::SimulateScan(world, Compose(start, step))});
  EXPECT_FALSE(r.updated);
  EXPECT_TRUE(std::isnan(r.n_eff));
  const Pose2 expected = Compose(filter.BestTrajectory()[0].T_map_base, step);
  EXPECT_NEAR(r.T_map_base.x_m, expected.x_m, 1e-9);
  EXPECT_NEAR(r.T_map_base.y_m, expected.y_m, 1e-9);
  EXPECT_NEAR(r.T_map_base.theta_rad, expected.theta_rad, 1e-9);
  EXPECT_EQ(filter.ScanCount(), 2u);
  EXPECT_EQ(filter.UpdateCount(), 1u);
}

TEST(RbpfTest, ParticlesShareTheirGridsTiles) {
  RbpfOptions o = TestOptions();
  o.particles = 30;
  Rbpf filter(o, {2.0, 2.5, 0.0});
  const auto world = testing::TestRoom();
  (void)filter.Process({0, {2.0, 2.5, 0.0}}, {0, 0, testing::SimulateScan(world, {2.0, 2.5, 0.0})});
  // One grid's worth of tiles split over 30 particles, plus per-particle tables and records.
  const double one_grid = filter.BestGrid().TileCount() * sizeof(TiledGrid::Tile);
  EXPECT_LT(filter.MemoryPerParticleBytes(), 0.2 * one_grid);
  EXPECT_GT(filter.BestGrid().TileCount(), 0u);
}

// Malformed input: refused with a stable reason, the filter unchanged; or handled as documented.
TEST(RbpfTest, BadInputIsRefusedAndChangesNothing) {
  const auto world = testing::TestRoom();
  const Pose2 start{2.0, 2.5, 0.0};
  Rbpf filter(TestOptions(), start);
  const core::LaserScan good = testing::SimulateScan(world, start);
  (void)filter.Process({100, start}, {0, 100, good});

  core::LaserScan fewer = good;
  fewer.ranges.pop_back();
  testing::ExpectReason([&] { (void)filter.Process({200, start}, {1, 200, fewer}); }, "rbpf_beam_count");
  core::LaserScan bad_angles = good;
  bad_angles.angle_increment = 0.0f;
  testing::ExpectReason(
      [&] {
        (void)filter.Process({200, start}, {1, 200, bad_angles});
      },
      "rbpf_invalid_scan");
  core::LaserScan empty = good;
  empty.ranges.clear();
  testing::ExpectReason([&] { (void)filter.Process({200, start}, {1, 200, empty}); }, "rbpf_invalid_scan");
  testing::ExpectReason([&] { (void)filter.Process({50, start}, {1, 200, good}); }, "rbpf_out_of_order");
  testing::ExpectReason([&] { (void)filter.Process({200, start}, {1, 50, good}); }, "rbpf_out_of_order");
  testing::ExpectReason(
      [&] {
        (void)filter.Process({200, {2000.0, 2.5, 0.0}}, {1, 200, good});
      },
      "rbpf_odometry_jump");
  const double nan = std::numeric_limits<double>::quiet_NaN();
  testing::ExpectReason(
      [&] {
        (void)filter.Process({200, {nan, 2.5, 0.0}}, {1, 200, good});
      },
      "rbpf_invalid_odometry");
  EXPECT_EQ(filter.ScanCount(), 1u);

  // NaN, infinite, negative and over-range beams are no returns, not errors.
  core::LaserScan odd = good;
  for (size_t i = 0; i < odd.ranges.size(); i += 4) odd.ranges[i] = std::numeric_limits<float>::quiet_NaN();
  for (size_t i = 1; i < odd.ranges.size(); i += 4) odd.ranges[i] = odd.range_max + 100.0f;
  odd.ranges[2] = -1.0f;
  odd.ranges[6] = std::numeric_limits<float>::infinity();
  const UpdateResult r = filter.Process({200, {2.3, 2.5, 0.0}}, {1, 200, odd});
  EXPECT_TRUE(std::isfinite(r.T_map_base.x_m));
  EXPECT_EQ(filter.ScanCount(), 2u);

  core::LaserScan all_nan = good;
  for (float& v : all_nan.ranges) v = std::numeric_limits<float>::quiet_NaN();
  const UpdateResult blind = filter.Process({300, {2.6, 2.5, 0.0}}, {2, 300, all_nan});
  EXPECT_EQ(blind.matched_particles, 0);  // motion model only
  EXPECT_TRUE(std::isfinite(blind.T_map_base.x_m));

  RbpfOptions bad = TestOptions();
  bad.particles = -1;
  testing::ExpectReason([&] { Rbpf f(bad, start); }, "invalid_rbpf_options");
  testing::ExpectReason([&] { Rbpf f(TestOptions(), {nan, 0, 0}); }, "invalid_rbpf_options");
}

TEST(PrepareScanTest, SortsBeamsAsDocumented) {
  RbpfOptions o;
  o.max_usable_range_m = 10.0;
  core::LaserScan scan;
  scan.angle_min = 0.0f;
  scan.angle_increment = 0.1f;
  scan.range_min = 0.1f;
  scan.range_max = 30.0f;
  scan.ranges = {1.0f, 0.05f, std::numeric_limits<float>::quiet_NaN(), 15.0f, 30.0f, 45.0f};
  PreparedScan p = PrepareScan(scan, o);
  ASSERT_EQ(p.beams.size(), 2u);  // 1 m hit, 15 m cut to a 10 m clearing beam; the rest dropped
  EXPECT_TRUE(p.beams[0].hit);
  EXPECT_FALSE(p.beams[1].hit);
  EXPECT_NEAR(std::hypot(p.beams[1].x_m, p.beams[1].y_m), 10.0, 1e-5);
  o.no_return = NoReturnPolicy::kClearToUsableRange;
  p = PrepareScan(scan, o);
  ASSERT_EQ(p.beams.size(), 4u);
  EXPECT_EQ(p.hits, 1u);
}

// The real Intel log (data/carmen-corrected): its corrected poses are the reference, the odometry is
// made from them with the noise of docs/rbpf.md. The first 250 scans keep the test to a few seconds.
TEST(RbpfCarmenTest, IntelRelationErrorWellBelowNoisyOdometry) {
  const std::filesystem::path log = MAPFUSE_REQUIRE_DATA("carmen-corrected/intel-corrected.log.gz");
  constexpr size_t kScans = 250;
  const std::vector<testing::CarmenScan> scans = testing::ReadCarmenScans(log, kScans);
  ASSERT_EQ(scans.size(), kScans);
  const std::vector<TrajectoryPose> reference = testing::CarmenReference(scans);
  const std::vector<TrajectoryPose> odometry =
      MakeNoisyOdometry(reference, OdometryNoise{0.05, 0.0349, 0.02, 0.02, 1, 1.0});
  RbpfOptions options;
  options.seed = 1;
  Rbpf filter(options, reference.front().T_map_base);
  for (size_t i = 0; i < scans.size(); ++i) {
    (void)filter.Process({odometry[i].stamp_ns, odometry[i].T_map_base},
                         {odometry[i].id, odometry[i].stamp_ns, testing::CarmenLaserScan(scans[i])});
  }
  const auto relations = MakeRelations(reference.size(), {true, 1000, 50, 1});
  const RelationError odom = ComputeRelationError(reference, odometry, relations, Association::kById);
  const RelationError ours =
      ComputeRelationError(reference, filter.BestTrajectory(), relations, Association::kById);
  EXPECT_LT(ours.translation_m.mean, 0.4 * odom.translation_m.mean)
      << "ours " << ours.translation_m.mean << " m, odometry " << odom.translation_m.mean << " m";
  EXPECT_LT(ours.rotation_rad.mean, 0.4 * odom.rotation_rad.mean);
}

}  // namespace
}  // namespace mapfuse::rbpf
