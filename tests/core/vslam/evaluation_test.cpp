#include "mapfuse/vslam/evaluation.h"

#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <functional>
#include <sstream>
#include <string>

#include "mapfuse/core/error.h"
#include "testing/data_dir.h"
#include "testing/expect_error.h"

namespace mapfuse::vslam {
namespace {

constexpr int64_t kNs = 1'000'000'000;

// A TUM trajectory file ("timestamp tx ty tz qx qy qz qw", '#' comments); the CLI's reader is
// tools/src/tum.cpp, this one keeps the test free of tools/.
std::vector<StampedPose> ReadTum(const std::filesystem::path& path) {
  std::ifstream in(path);
  std::vector<StampedPose> poses;
  std::string line;
  while (std::getline(in, line)) {
    if (line.empty() || line[0] == '#') continue;
    std::istringstream fields(line);
    std::string stamp;
    double tx, ty, tz, qx, qy, qz, qw;
    fields >> stamp >> tx >> ty >> tz >> qx >> qy >> qz >> qw;
    const size_t dot = stamp.find('.');
    std::string frac = dot == std::string::npos ? "" : stamp.substr(dot + 1);
    frac.resize(9, '0');
    StampedPose p;
    p.stamp_ns = std::stoll(stamp.substr(0, dot)) * kNs + std::stoll(frac);
    p.T_world_camera.linear() = Eigen::Quaterniond(qw, qx, qy, qz).normalized().toRotationMatrix();
    p.T_world_camera.translation() = Eigen::Vector3d(tx, ty, tz);
    poses.push_back(p);
  }
  return poses;
}

std::vector<StampedPose> Line(int poses, double speed_m_per_s, double period_s, int64_t start_ns = 0) {
  std::vector<StampedPose> out;
  for (int i = 0; i < poses; ++i) {
    StampedPose p;
    p.stamp_ns = start_ns + static_cast<int64_t>(std::llround(i * period_s * 1e9));
    p.T_world_camera.translation() = Eigen::Vector3d(speed_m_per_s * i * period_s, 0, 0);
    out.push_back(p);
  }
  return out;
}

TEST(AssociateStampsTest, TakesClosestPairsFirstAndUsesEachStampOnce) {
  // 0.000 and 0.015 both lie within 0.02 of 0.010: the closer one (0.015, 5 ms) wins it, 0.000 gets
  // nothing else within range; 0.100 is 30 ms from 0.070, out of range.
  const std::vector<int64_t> first{0, 15'000'000, 100'000'000};
  const std::vector<int64_t> second{10'000'000, 70'000'000};
  const auto m = AssociateStamps(first, second, {});
  ASSERT_EQ(m.size(), 1u);
  EXPECT_EQ(m[0], std::make_pair(size_t{1}, size_t{0}));
  AssociationOptions wide;
  wide.max_difference_s = 0.05;
  const auto w = AssociateStamps(first, second, wide);
  ASSERT_EQ(w.size(), 2u);
  EXPECT_EQ(w[0], std::make_pair(size_t{1}, size_t{0}));
  EXPECT_EQ(w[1], std::make_pair(size_t{2}, size_t{1}));
  AssociationOptions offset;
  offset.offset_s = -0.010;  // second - 10 ms: 0.000 matches 0.010 exactly
  const auto o = AssociateStamps(first, second, offset);
  ASSERT_FALSE(o.empty());
  EXPECT_EQ(o[0], std::make_pair(size_t{0}, size_t{0}));
}

TEST(SummarizeTest, GivesNumpyStatistics) {
  const ErrorSummary s = Summarize({3, 1, 4, 1});
  EXPECT_EQ(s.count, 4u);
  EXPECT_DOUBLE_EQ(s.mean, 2.25);
  EXPECT_DOUBLE_EQ(s.median, 2.0);  // (1 + 3) / 2
  EXPECT_DOUBLE_EQ(s.rmse, std::sqrt(27.0 / 4));
  EXPECT_DOUBLE_EQ(s.std, std::sqrt(((0.75 * 0.75) + 1.25 * 1.25 * 2 + 1.75 * 1.75) / 4));
  EXPECT_DOUBLE_EQ(s.min, 1);
  EXPECT_DOUBLE_EQ(s.max, 4);
  EXPECT_DOUBLE_EQ(Summarize({5, 1, 2}).median, 2);
}

TEST(AteTest, RigidAlignmentRemovesAFrameChangeAndRecoversIt) {
  std::vector<StampedPose> reference;
  for (int i = 0; i < 50; ++i) {
    StampedPose p;
    p.stamp_ns = i * kNs / 30;
    p.T_world_camera.translation() = Eigen::Vector3d(std::cos(i * 0.1), std::sin(i * 0.13), 0.01 * i);
    reference.push_back(p);
  }
  Eigen::Isometry3d T_est_ref = Eigen::Isometry3d::Identity();
  T_est_ref.linear() = Eigen::AngleAxisd(0.7, Eigen::Vector3d(0.3, 0.2, 0.9).normalized()).toRotationMatrix();
  T_est_ref.translation() = Eigen::Vector3d(2, -1, 0.5);
  std::vector<StampedPose> estimate = reference;
  for (StampedPose& p : estimate) p.T_world_camera = T_est_ref * p.T_world_camera;

  const AteResult aligned = ComputeAte(reference, estimate, {});
  EXPECT_EQ(aligned.translation_m.count, 50u);
  EXPECT_LT(aligned.translation_m.rmse, 1e-9);
  EXPECT_TRUE(aligned.T_reference_estimate.isApprox(T_est_ref.inverse(), 1e-9));

  AteOptions none;
  none.alignment = Alignment::kNone;
  EXPECT_GT(ComputeAte(reference, estimate, none).translation_m.rmse, 1.0);

  // A 2 % scale error is left by the rigid alignment and removed by the similarity one.
  for (StampedPose& p : estimate) p.T_world_camera.translation() *= 1.02;
  EXPECT_GT(ComputeAte(reference, estimate, {}).translation_m.rmse, 0.005);
  AteOptions sim;
  sim.alignment = Alignment::kSimilarity;
  const AteResult s = ComputeAte(reference, estimate, sim);
  EXPECT_LT(s.translation_m.rmse, 1e-9);
  EXPECT_NEAR(s.scale, 1 / 1.02, 1e-9);
}

TEST(AteTest, OnlyAssociatedPosesCount) {
  const std::vector<StampedPose> reference = Line(30, 1.0, 0.1);
  std::vector<StampedPose> estimate = Line(30, 1.0, 0.1, 50'000'000);  // 50 ms late: nothing within 20 ms
  testing::ExpectReason([&] { (void)ComputeAte(reference, estimate, {}); }, "too_few_matches");
  AteOptions late;
  late.association.offset_s = -0.05;
  EXPECT_EQ(ComputeAte(reference, estimate, late).translation_m.count, 30u);
}

TEST(RpeTest, DriftPerSecondAndPerMetre) {
  // The estimate reads 10 % long on a straight line at 0.5 m/s: over 1 s it is 5 cm off, over 1 m 10 cm.
  const std::vector<StampedPose> reference = Line(101, 0.5, 0.1);
  const std::vector<StampedPose> estimate = Line(101, 0.55, 0.1);
  const RpeResult per_second = ComputeRpe(reference, estimate, {});
  EXPECT_EQ(per_second.translation_m.count, 90u);  // i = 0..89 (j = i + 10); the pairs ending on the last pose dropped
  EXPECT_NEAR(per_second.translation_m.rmse, 0.05, 1e-9);
  EXPECT_NEAR(per_second.rotation_rad.max, 0.0, 1e-9);
  RpeOptions per_metre;
  per_metre.unit = DeltaUnit::kMetres;  // along the estimate's path: 1 m is 1/0.55 s
  const RpeResult m = ComputeRpe(reference, estimate, per_metre);
  EXPECT_NEAR(m.translation_m.median, 1.0 - 1.0 / 1.1, 0.01);

  RpeOptions frames;
  frames.unit = DeltaUnit::kFrames;
  frames.delta = 1;
  EXPECT_NEAR(ComputeRpe(reference, estimate, frames).translation_m.mean, 0.005, 1e-9);

  // A constant yaw drift of 0.02 rad per step shows as 0.2 rad per second.
  std::vector<StampedPose> turning = reference;
  for (size_t i = 0; i < turning.size(); ++i) {
    turning[i].T_world_camera.linear() = Eigen::AngleAxisd(0.02 * i, Eigen::Vector3d::UnitZ()).toRotationMatrix();
  }
  std::vector<StampedPose> still = reference;
  for (StampedPose& p : still) p.T_world_camera.translation().setZero();
  std::vector<StampedPose> turning_still = turning;
  for (StampedPose& p : turning_still) p.T_world_camera.translation().setZero();
  EXPECT_NEAR(ComputeRpe(still, turning_still, {}).rotation_rad.mean, 0.2, 1e-9);
}

TEST(RpeTest, RejectsBadOptionsAndTooFewPoses) {
  const std::vector<StampedPose> reference = Line(10, 1, 0.1);
  RpeOptions zero;
  zero.delta = 0;
  testing::ExpectReason([&] { (void)ComputeRpe(reference, reference, zero); }, "invalid_rpe_options");
  RpeOptions nan;
  nan.delta = std::nan("");
  testing::ExpectReason([&] { (void)ComputeRpe(reference, reference, nan); }, "invalid_rpe_options");
  testing::ExpectReason([&] { (void)ComputeRpe(reference, Line(1, 1, 0.1), {}); }, "too_few_matches");
  // The estimate lies 100 s after the reference: no reference pose near any of its stamps.
  testing::ExpectReason([&] { (void)ComputeRpe(reference, Line(30, 1, 0.1, 100 * kNs), {}); }, "too_few_matches");
  std::vector<StampedPose> bad = reference;
  bad[3].T_world_camera.translation().x() = std::nan("");
  testing::ExpectReason([&] { (void)ComputeRpe(reference, bad, {}); }, "invalid_trajectory");
  testing::ExpectReason([&] { (void)ComputeAte(reference, bad, {}); }, "invalid_trajectory");
}

// The TUM benchmark's own evaluate_ate.py on the fr2/desk ORB-SLAM estimate (evo doc/performance.md,
// see the data's SOURCE.md): 2223 pairs, rmse 0.008144 m. The script prints 6 decimals and aligns
// with its own SVD code: 1e-6 covers both.
TEST(AteTest, MatchesTheTumScriptOnFr2DeskOrb) {
  const std::filesystem::path gt = MAPFUSE_REQUIRE_DATA("tum-rgbd-trajectories/fr2_desk_groundtruth.txt");
  const std::filesystem::path est = MAPFUSE_REQUIRE_DATA("tum-rgbd-trajectories/fr2_desk_ORB.txt");
  const AteResult r = ComputeAte(ReadTum(gt), ReadTum(est), {});
  EXPECT_EQ(r.translation_m.count, 2223u);
  EXPECT_NEAR(r.translation_m.rmse, 0.008144, 1e-6);
  EXPECT_NEAR(r.translation_m.mean, 0.007514, 1e-6);
  EXPECT_NEAR(r.translation_m.median, 0.007432, 1e-6);
  EXPECT_NEAR(r.translation_m.std, 0.003140, 1e-6);
  EXPECT_NEAR(r.translation_m.min, 0.000332, 1e-6);
  EXPECT_NEAR(r.translation_m.max, 0.024329, 1e-6);
}

// fr1/xyz RGBD-SLAM: 786 pairs, rmse 0.013473 m rigid; Sim(3) scale 1.0079, rmse 0.013394 (SOURCE.md).
TEST(AteTest, MatchesTheReferenceFiguresOnFr1XyzRgbdSlam) {
  const std::filesystem::path gt = MAPFUSE_REQUIRE_DATA("tum-rgbd-trajectories/freiburg1_xyz-groundtruth.txt");
  const std::filesystem::path est = MAPFUSE_REQUIRE_DATA("tum-rgbd-trajectories/freiburg1_xyz-rgbdslam.txt");
  const std::vector<StampedPose> reference = ReadTum(gt);
  const std::vector<StampedPose> estimate = ReadTum(est);
  const AteResult r = ComputeAte(reference, estimate, {});
  EXPECT_EQ(r.translation_m.count, 786u);
  EXPECT_NEAR(r.translation_m.rmse, 0.013473, 5e-7);
  // SOURCE.md's median is an earlier computation of ours, not a published figure; this one is 2 um
  // below it (numpy's median: the mean of the two middle values of an even count).
  EXPECT_NEAR(r.translation_m.median, 0.011178, 5e-6);
  AteOptions sim;
  sim.alignment = Alignment::kSimilarity;
  const AteResult s = ComputeAte(reference, estimate, sim);
  EXPECT_NEAR(s.translation_m.rmse, 0.013394, 5e-7);
  EXPECT_NEAR(s.scale, 1.0079, 5e-5);

  // RPE per second (evaluate_rpe.py --fixed_delta --delta 1 --delta_unit s): no published oracle for
  // this file, so these are our own figures, pinned (753 pairs, 0.021217 m, 0.934 deg rmse); an
  // estimate compared with itself has none.
  const RpeResult rpe = ComputeRpe(reference, estimate, {});
  EXPECT_EQ(rpe.translation_m.count, 753u);
  EXPECT_NEAR(rpe.translation_m.rmse, 0.021217, 1e-6);
  EXPECT_NEAR(rpe.rotation_rad.rmse * 180 / M_PI, 0.934480, 1e-6);
  EXPECT_LT(ComputeRpe(reference, reference, {}).translation_m.max, 1e-12);
}

}  // namespace
}  // namespace mapfuse::vslam
