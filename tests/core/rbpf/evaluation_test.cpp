#include "mapfuse/rbpf/evaluation.h"

#include <gtest/gtest.h>

#include <cmath>

#include "testing/expect_error.h"

namespace mapfuse::rbpf {
namespace {

std::vector<TrajectoryPose> Line(size_t n, double step_m) {
  std::vector<TrajectoryPose> t;
  for (size_t i = 0; i < n; ++i) {
    t.push_back({static_cast<int64_t>(i), static_cast<int64_t>(i) * 1000, {i * step_m, 0.0, 0.0}});
  }
  return t;
}

TEST(RelationErrorTest, ZeroForTheReferenceItself) {
  const auto ref = Line(20, 0.5);
  const RelationError e =
      ComputeRelationError(ref, ref, MakeRelations(ref.size(), {true, 50, 10, 3}), Association::kById);
  EXPECT_EQ(e.relations, 19u + 50u);
  EXPECT_NEAR(e.translation_m.mean, 0.0, 1e-12);
  EXPECT_NEAR(e.rotation_rad.mean, 0.0, 1e-12);
}

TEST(RelationErrorTest, OneBadStepShowsInOneConsecutiveRelation) {
  const auto ref = Line(11, 1.0);
  auto est = ref;
  for (size_t i = 6; i < est.size(); ++i) est[i].T_map_base.x_m += 0.1;  // step 5 -> 6 is 10 cm long
  const RelationError e = ComputeRelationError(ref, est, MakeRelations(ref.size(), {}), Association::kById);
  EXPECT_EQ(e.relations, 10u);
  EXPECT_NEAR(e.translation_m.mean, 0.01, 1e-9);
  EXPECT_NEAR(e.translation_m.std, 0.03, 1e-9);  // one 0.1 among ten values
}

TEST(RelationErrorTest, AssociatesByNearestStamp) {
  const auto ref = Line(5, 1.0);
  auto est = ref;
  for (auto& p : est) {
    p.id += 100;       // ids do not match
    p.stamp_ns += 40;  // within the gap
  }
  const auto relations = MakeRelations(ref.size(), {});
  EXPECT_EQ(ComputeRelationError(ref, est, relations, Association::kById).unmatched, 4u);
  const RelationError e = ComputeRelationError(ref, est, relations, Association::kByNearestStamp, 50);
  EXPECT_EQ(e.relations, 4u);
  EXPECT_EQ(ComputeRelationError(ref, est, relations, Association::kByNearestStamp, 10).relations, 0u);
}

TEST(RelationErrorTest, RandomPairsAreSeeded) {
  const RelationOptions o{false, 100, 20, 9};
  const auto a = MakeRelations(500, o);
  const auto b = MakeRelations(500, o);
  ASSERT_EQ(a.size(), 100u);
  for (size_t i = 0; i < a.size(); ++i) {
    EXPECT_EQ(a[i].from, b[i].from);
    EXPECT_EQ(a[i].to, b[i].to);
    EXPECT_GE(a[i].to - a[i].from, 1u);
    EXPECT_LE(a[i].to - a[i].from, 20u);
    EXPECT_LT(a[i].to, 500u);
  }
}

TEST(OdometryNoiseTest, NoNoiseIsTheReference) {
  const auto ref = Line(10, 0.5);
  const auto odom = MakeNoisyOdometry(ref, {0.0, 0.0, 0.0, 0.0, 1, 1.0});
  for (size_t i = 0; i < ref.size(); ++i) {
    EXPECT_NEAR(odom[i].T_map_base.x_m, ref[i].T_map_base.x_m, 1e-12);
    EXPECT_EQ(odom[i].id, ref[i].id);
  }
}

TEST(OdometryNoiseTest, ScaleBiasStretchesThePath) {
  const auto ref = Line(101, 0.5);
  const auto odom = MakeNoisyOdometry(ref, {0.0, 0.0, 0.0, 0.02, 1, 1.0});
  EXPECT_NEAR(odom.back().T_map_base.x_m, 50.0 * 1.02, 1e-9);
}

TEST(OdometryNoiseTest, LevelsShowInTheRelationErrorAndAreSeeded) {
  const auto ref = Line(2001, 0.5);
  const OdometryNoise noise{0.05, 0.0349, 0.02, 0.02, 5, 1.0};
  const auto odom = MakeNoisyOdometry(ref, noise);
  const auto again = MakeNoisyOdometry(ref, noise);
  EXPECT_EQ(odom.back().T_map_base.x_m, again.back().T_map_base.x_m);
  const RelationError e = ComputeRelationError(ref, odom, MakeRelations(ref.size(), {}), Association::kById);
  // Per 0.5 m step: 0.05 * sqrt(0.5) = 3.5 cm per axis plus a 1 cm bias -> |e| about 4.6 cm; heading
  // 0.0349 * sqrt(0.5) rad per step.
  EXPECT_NEAR(e.translation_m.mean, 0.046, 0.005);
  EXPECT_NEAR(e.rotation_rad.mean, 0.0349 * std::sqrt(0.5) * std::sqrt(2.0 / M_PI), 0.002);
  // The drift does not depend on the sampling: the same path in 0.1 m steps ends as far off.
  const auto dense = Line(10001, 0.1);
  const OdometryNoise unbiased{0.05, 0.0, 0.0, 0.0, 5, 1.0};
  double sq_sparse = 0.0, sq_dense = 0.0;
  for (uint64_t seed = 1; seed <= 200; ++seed) {
    OdometryNoise n = unbiased;
    n.seed = seed;
    const double a = MakeNoisyOdometry(ref, n).back().T_map_base.x_m - 1000.0;
    const double b = MakeNoisyOdometry(dense, n).back().T_map_base.x_m - 1000.0;
    sq_sparse += a * a / 200;
    sq_dense += b * b / 200;
  }
  EXPECT_NEAR(std::sqrt(sq_sparse), 0.05 * std::sqrt(1000.0), 0.3);  // 1.58 m after 1 km
  EXPECT_NEAR(std::sqrt(sq_dense), 0.05 * std::sqrt(1000.0), 0.3);
}

// Malformed input.
TEST(OdometryNoiseTest, BadLevelsAreRefused) {
  const auto ref = Line(3, 0.5);
  testing::ExpectReason(
      [&] {
        (void)MakeNoisyOdometry(ref, {-0.1, 0, 0, 0, 1, 1.0});
      },
      "invalid_odometry_noise");
  testing::ExpectReason(
      [&] {
        (void)MakeNoisyOdometry(ref, {0, 0, 0, 1.0, 1, 1.0});
      },
      "invalid_odometry_noise");
  testing::ExpectReason(
      [&] {
        (void)ComputeRelationError(ref, ref, {{0, 7}}, Association::kById);
      },
      "invalid_relation");
}

}  // namespace
}  // namespace mapfuse::rbpf
