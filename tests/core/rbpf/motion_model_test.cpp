#include "mapfuse/rbpf/motion_model.h"

#include <gtest/gtest.h>

#include <cmath>
#include <numbers>
#include <random>

namespace mapfuse::rbpf {
namespace {

constexpr int kSamples = 20000;
constexpr uint64_t kSeed = 7;

struct Moments {
  double mx = 0, my = 0, mt = 0, sx = 0, sy = 0, st = 0;
};

Moments Sample(const MotionModelOptions& options, const Pose2& odom_prev, const Pose2& odom_now) {
  OdometryMotionModel model(options);
  std::mt19937_64 rng(kSeed);
  std::vector<Pose2> s;
  for (int i = 0; i < kSamples; ++i) s.push_back(model.Sample({0, 0, 0}, odom_prev, odom_now, rng));
  Moments m;
  for (const Pose2& p : s) {
    m.mx += p.x_m / kSamples;
    m.my += p.y_m / kSamples;
    m.mt += p.theta_rad / kSamples;
  }
  for (const Pose2& p : s) {
    m.sx += (p.x_m - m.mx) * (p.x_m - m.mx) / kSamples;
    m.sy += (p.y_m - m.my) * (p.y_m - m.my) / kSamples;
    m.st += (p.theta_rad - m.mt) * (p.theta_rad - m.mt) / kSamples;
  }
  m.sx = std::sqrt(m.sx);
  m.sy = std::sqrt(m.sy);
  m.st = std::sqrt(m.st);
  return m;
}

TEST(OdometryMotionModelTest, StraightMoveHasTheModelsMeanAndSpread) {
  MotionModelOptions o;
  o.alpha1 = 0.05;
  o.alpha2 = 0.01;
  o.alpha3 = 0.01;
  o.alpha4 = 0.0;
  o.min_sigma_trans_m = 0.0;
  o.min_sigma_rot_rad = 0.0;
  const Moments m = Sample(o, {0, 0, 0}, {1.0, 0, 0});
  EXPECT_NEAR(m.mx, 1.0, 0.005);
  EXPECT_NEAR(m.my, 0.0, 0.005);
  EXPECT_NEAR(m.mt, 0.0, 0.005);
  // trans: sqrt(alpha3) = 0.1 m; heading: rot1 + rot2, each sqrt(alpha2) = 0.1 rad.
  EXPECT_NEAR(m.sx, 0.1, 0.01);
  EXPECT_NEAR(m.st, 0.1 * std::sqrt(2.0), 0.01);
  // Lateral spread from rot1 alone: 1 m * 0.1 rad.
  EXPECT_NEAR(m.sy, 0.1, 0.01);
}

TEST(OdometryMotionModelTest, TurnOnTheSpotSpreadsTheHeadingOnly) {
  MotionModelOptions o;
  o.min_sigma_trans_m = 0.0;
  o.min_sigma_rot_rad = 0.0;
  const Moments m = Sample(o, {0, 0, 0}, {0, 0, std::numbers::pi / 2});
  EXPECT_NEAR(m.mt, std::numbers::pi / 2, 0.01);
  EXPECT_NEAR(m.st, std::sqrt(o.alpha1) * std::numbers::pi / 2, 0.02);
  EXPECT_LT(m.sx, 0.1);
}

TEST(OdometryMotionModelTest, BackwardMoveIsNotTwoHalfTurns) {
  const Moments m = Sample(MotionModelOptions{}, {0, 0, 0}, {-0.5, 0, 0});
  EXPECT_NEAR(m.mx, -0.5, 0.01);
  EXPECT_NEAR(m.mt, 0.0, 0.01);
  EXPECT_LT(m.st, 0.1);
}

TEST(OdometryMotionModelTest, DensityPeaksAtTheOdometryIncrement) {
  OdometryMotionModel model(MotionModelOptions{});
  const Pose2 prev{1.0, 2.0, 0.3};
  const Pose2 odom_prev{5.0, 5.0, -1.0};
  const Pose2 odom_now = Compose(odom_prev, {0.5, 0.05, 0.1});
  const Pose2 expected = Compose(prev, Between(odom_prev, odom_now));
  const double peak = model.LogDensity(expected, prev, odom_prev, odom_now);
  EXPECT_GT(peak, model.LogDensity(Compose(expected, {0.05, 0, 0}), prev, odom_prev, odom_now));
  EXPECT_GT(peak, model.LogDensity(Compose(expected, {0, 0.05, 0}), prev, odom_prev, odom_now));
  EXPECT_GT(peak, model.LogDensity(Compose(expected, {0, 0, 0.05}), prev, odom_prev, odom_now));
  EXPECT_TRUE(std::isfinite(model.LogDensity(expected, prev, odom_prev, odom_prev)));  // standing still
}

}  // namespace
}  // namespace mapfuse::rbpf
