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
