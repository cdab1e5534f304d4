#include "mapfuse/rbpf/scan_matcher.h"

#include <gtest/gtest.h>

#include <cmath>

#include "testing/laser_sim.h"

namespace mapfuse::rbpf {
namespace {

// Walls off the cell boundaries, as in a real map.
std::vector<testing::Segment> ShiftedRoom() {
  std::vector<testing::Segment> w = testing::TestRoom();
  for (auto& s : w) {
    s.x0 += 0.013;
    s.x1 += 0.013;
    s.y0 += 0.027;
    s.y1 += 0.027;
  }
  return w;
}

TEST(ScanMatcherTest, RecoversAKnownOffsetOnASimulatedScan) {
  const RbpfOptions options;
  const auto world = ShiftedRoom();
  TiledGrid grid(options.resolution_m);
  for (const Pose2& p :
       {Pose2{1.5, 3.0, 0.0}, Pose2{2.5, 3.2, 0.3}, Pose2{3.0, 2.5, -0.2}, Pose2{5.0, 3.0, 0.5}}) {
    grid.IntegrateScan(p, PrepareScan(testing::SimulateScan(world, p), options), 0.85f, -0.4f, -4.0f, 4.0f);
  }
  const ScanMatcher matcher(options);
  const Pose2 kOffset{0.06, -0.05, 0.03};  // 7.8 cm and 1.7 degrees
  double sum_m = 0.0;
  int n = 0;
  for (const Pose2& truth :
       {Pose2{2.2, 2.8, 0.1}, Pose2{3.4, 3.0, -0.2}, Pose2{2.8, 2.4, 0.25}, Pose2{4.6, 2.9, 0.0}}) {
    const PreparedScan scan = PrepareScan(testing::SimulateScan(world, truth), options);
    const Pose2 guess{truth.x_m + kOffset.x_m, truth.y_m + kOffset.y_m, truth.theta_rad + kOffset.theta_rad};
    const ScanMatch m = matcher.Match(grid, scan, guess);
    const double error_m = std::hypot(m.T_map_base.x_m - truth.x_m, m.T_map_base.y_m - truth.y_m);
    EXPECT_LT(error_m, 0.04) << truth.x_m;
    EXPECT_LT(std::abs(NormalizeAngle(m.T_map_base.theta_rad - truth.theta_rad)), 0.012) << truth.x_m;
    EXPECT_GT(m.fit.score, matcher.Fit(grid, scan, guess).score);
    sum_m += error_m;
    ++n;
  }
  EXPECT_LT(sum_m / n, 0.03);
}

// The refinement after the climb (point to line on walls, point to point elsewhere) gives the sub-cell
// pose: in the exact room it lands closer to the truth than the climb alone, within a centimetre.
TEST(ScanMatcherTest, RefinementLandsCloserThanTheClimbAlone) {
  RbpfOptions options;
  const auto world = ShiftedRoom();
  TiledGrid grid(options.resolution_m);
  for (const Pose2& p :
       {Pose2{1.5, 3.0, 0.0}, Pose2{2.5, 3.2, 0.3}, Pose2{3.0, 2.5, -0.2}, Pose2{5.0, 3.0, 0.5}}) {
    grid.IntegrateScan(p, PrepareScan(testing::SimulateScan(world, p), options), 0.85f, -0.4f, -4.0f, 4.0f);
  }
  RbpfOptions climb_only = options;
  climb_only.matcher.icp_iterations = 0;
  const ScanMatcher refined(options), climb(climb_only);
  const Pose2 kOffset{0.04, -0.03, 0.02};  // 5 cm and 1.1 degrees
  double refined_m = 0.0, climb_m = 0.0, refined_rad = 0.0, climb_rad = 0.0;
  int n = 0;
  for (const Pose2& truth : {Pose2{2.2, 2.8, 0.1}, Pose2{3.4, 3.0, -0.2}, Pose2{2.8, 2.4, 0.25},
                             Pose2{4.6, 2.9, 0.0}, Pose2{1.8, 3.4, -0.1}, Pose2{3.9, 2.6, 0.15}}) {
    const PreparedScan scan = PrepareScan(testing::SimulateScan(world, truth), options);
    const Pose2 guess{truth.x_m + kOffset.x_m, truth.y_m + kOffset.y_m, truth.theta_rad + kOffset.theta_rad};
    const Pose2 a = refined.Match(grid, scan, guess).T_map_base;
    const Pose2 b = climb.Match(grid, scan, guess).T_map_base;
    refined_m += std::hypot(a.x_m - truth.x_m, a.y_m - truth.y_m);
    climb_m += std::hypot(b.x_m - truth.x_m, b.y_m - truth.y_m);
    refined_rad += std::abs(NormalizeAngle(a.theta_rad - truth.theta_rad));
    climb_rad += std::abs(NormalizeAngle(b.theta_rad - truth.theta_rad));
    ++n;
  }
  EXPECT_LT(refined_m / n, 0.01);
  EXPECT_LT(refined_rad / n, 0.004);
  EXPECT_LT(refined_m, climb_m);
  EXPECT_LT(refined_rad, climb_rad);
}

TEST(ScanMatcherTest, EmptyGridMatchesNothing) {
  const RbpfOptions options;
  const TiledGrid grid(options.resolution_m);
  const PreparedScan scan = PrepareScan(testing::SimulateScan(ShiftedRoom(), {2, 2, 0}), options);
  const ScanFit fit = ScanMatcher(options).Fit(grid, scan, {2, 2, 0});
  EXPECT_EQ(fit.matched_beams, 0);
  EXPECT_EQ(fit.score, 0.0);
  EXPECT_LT(fit.log_likelihood, 0.0);
}

}  // namespace
}  // namespace mapfuse::rbpf
