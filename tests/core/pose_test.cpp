#include "mapfuse/core/pose.h"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>

#include "mapfuse/core/error.h"
#include "testing/expect_error.h"

namespace mapfuse::core {
namespace {

constexpr double kTol = 1e-9;
constexpr double kPi = 3.14159265358979323846;
constexpr int64_t kSecondNs = 1'000'000'000;

using testing::ExpectReason;

double Yaw(const Pose3& pose) { return std::atan2(pose.linear()(1, 0), pose.linear()(0, 0)); }

TEST(PoseTest, FromArrayMapsSensorPointsToTheParentFrame) {
  // 90 degrees about z, then 1 m along x: the sensor's +x is the parent's +y.
  const double s = std::sqrt(0.5);
  const Pose3 T_map_sensor = PoseFromArray({1, 0, 0, 0, 0, s, s});
  const Eigen::Vector3d point_map = T_map_sensor * Eigen::Vector3d(2, 0, 0);
  EXPECT_NEAR(point_map.x(), 1.0, kTol);
  EXPECT_NEAR(point_map.y(), 2.0, kTol);
  EXPECT_NEAR(point_map.z(), 0.0, kTol);
}

TEST(PoseTest, FromArrayNormalisesTheQuaternion) {
  const Pose3 pose = PoseFromArray({0, 0, 0, 0, 0, 2, 2});
  EXPECT_NEAR((pose.linear() * pose.linear().transpose() - Eigen::Matrix3d::Identity()).norm(), 0.0, kTol);
  EXPECT_NEAR(Yaw(pose), kPi / 2, kTol);
}

TEST(PoseTest, ToArrayRoundTripsWithNonNegativeW) {
  const std::array<double, 7> wire = {0.1, -2.0, 0.3, -0.5, 0.5, -0.5, 0.5};
  const std::array<double, 7> back = PoseToArray(PoseFromArray(wire));
  for (int i = 0; i < 7; ++i) EXPECT_NEAR(back[i], wire[i], kTol) << i;
  // -q is the same rotation; the wire form picks qw >= 0.
  const std::array<double, 7> flipped = PoseToArray(PoseFromArray({0, 0, 0, 0, 0, -0.6, -0.8}));
  EXPECT_NEAR(flipped[5], 0.6, kTol);
  EXPECT_NEAR(flipped[6], 0.8, kTol);
}

TEST(PoseTest, PlanarIsARotationAboutZ) {
  const Pose3 pose = PoseFromPlanar(1.0, 2.0, kPi / 2);
  const Eigen::Vector3d p = pose * Eigen::Vector3d(1, 0, 5);
  EXPECT_NEAR(p.x(), 1.0, kTol);
  EXPECT_NEAR(p.y(), 3.0, kTol);
  EXPECT_NEAR(p.z(), 5.0, kTol);
}

TEST(PoseTest, InterpolateLerpsTranslationAndSlerpsRotation) {
  const Pose3 a = PoseFromPlanar(0.0, 0.0, 0.0);
  const Pose3 b = PoseFromPlanar(2.0, 4.0, kPi / 2);
  const Pose3 quarter = Interpolate(a, b, 0.25);
  EXPECT_NEAR(quarter.translation().x(), 0.5, kTol);
  EXPECT_NEAR(quarter.translation().y(), 1.0, kTol);
  EXPECT_NEAR(Yaw(quarter), kPi / 8, kTol);
  EXPECT_TRUE(Interpolate(a, b, 0.0).isApprox(a, kTol));
  EXPECT_TRUE(Interpolate(a, b, 1.0).isApprox(b, kTol));
}

TEST(PoseTest, InterpolateTakesTheShorterArc) {
  // 170 deg to -170 deg: halfway is 180 deg, not 0.
  const Pose3 a = PoseFromPlanar(0, 0, 170.0 * kPi / 180.0);
  const Pose3 b = PoseFromPlanar(0, 0, -170.0 * kPi / 180.0);
  EXPECT_NEAR(std::abs(Yaw(Interpolate(a, b, 0.5))), kPi, 1e-9);
}

TEST(OdometryBufferTest, EmptyBufferAnswersEmpty) {
  OdometryBuffer buffer;
  Pose3 pose;
  EXPECT_EQ(buffer.At(0, pose), OdometryBuffer::Lookup::kEmpty);
}

TEST(OdometryBufferTest, ExactStampsReturnTheStoredPose) {
  OdometryBuffer buffer;
  buffer.Add(1 * kSecondNs, PoseFromPlanar(1, 0, 0));
  buffer.Add(2 * kSecondNs, PoseFromPlanar(2, 0, 0.5));
  Pose3 pose;
  ASSERT_EQ(buffer.At(1 * kSecondNs, pose), OdometryBuffer::Lookup::kOk);
  EXPECT_TRUE(pose.isApprox(PoseFromPlanar(1, 0, 0), kTol));
  ASSERT_EQ(buffer.At(2 * kSecondNs, pose), OdometryBuffer::Lookup::kOk);
  EXPECT_TRUE(pose.isApprox(PoseFromPlanar(2, 0, 0.5), kTol));
}

TEST(OdometryBufferTest, InterpolatesPlanarPoseHalfway) {
  OdometryBuffer buffer;
  buffer.Add(10 * kSecondNs, PoseFromPlanar(0.0, 0.0, 0.0));
  buffer.Add(11 * kSecondNs, PoseFromPlanar(1.0, -2.0, 1.0));
  buffer.Add(12 * kSecondNs, PoseFromPlanar(5.0, 5.0, 2.0));
  Pose3 T_odom_base;
  ASSERT_EQ(buffer.At(10 * kSecondNs + kSecondNs / 2, T_odom_base), OdometryBuffer::Lookup::kOk);
  EXPECT_NEAR(T_odom_base.translation().x(), 0.5, kTol);
  EXPECT_NEAR(T_odom_base.translation().y(), -1.0, kTol);
  EXPECT_NEAR(Yaw(T_odom_base), 0.5, kTol);
  ASSERT_EQ(buffer.At(11 * kSecondNs + kSecondNs / 4, T_odom_base), OdometryBuffer::Lookup::kOk);
  EXPECT_NEAR(T_odom_base.translation().x(), 2.0, kTol);
  EXPECT_NEAR(Yaw(T_odom_base), 1.25, kTol);
}

TEST(OdometryBufferTest, SlerpsFullRotations) {
  OdometryBuffer buffer;
  const Eigen::Quaterniond qa(Eigen::AngleAxisd(0.2, Eigen::Vector3d(1, 2, 3).normalized()));
  const Eigen::Quaterniond qb(Eigen::AngleAxisd(1.4, Eigen::Vector3d(-1, 0, 2).normalized()));
  buffer.Add(0, PoseFromArray({0, 0, 0, qa.x(), qa.y(), qa.z(), qa.w()}));
  buffer.Add(100, PoseFromArray({1, 1, 1, qb.x(), qb.y(), qb.z(), qb.w()}));
  Pose3 pose;
  ASSERT_EQ(buffer.At(30, pose), OdometryBuffer::Lookup::kOk);
  EXPECT_TRUE(
      Eigen::Quaterniond(pose.linear()).isApprox(qa.slerp(0.3, qb), 1e-9) ||
      Eigen::Quaterniond(pose.linear()).isApprox(Eigen::Quaterniond(-qa.slerp(0.3, qb).coeffs()), 1e-9));
  EXPECT_TRUE(pose.translation().isApprox(Eigen::Vector3d::Constant(0.3), kTol));
}

TEST(OdometryBufferTest, StampsOutsideTheBufferAreTooOldOrNotYet) {
  OdometryBuffer buffer;
  buffer.Add(5 * kSecondNs, Pose3::Identity());
  buffer.Add(6 * kSecondNs, Pose3::Identity());
  Pose3 pose = PoseFromPlanar(7, 7, 0);
  EXPECT_EQ(buffer.At(5 * kSecondNs - 1, pose), OdometryBuffer::Lookup::kTooOld);
  EXPECT_EQ(buffer.At(6 * kSecondNs + 1, pose), OdometryBuffer::Lookup::kNotYet);
  EXPECT_TRUE(pose.isApprox(PoseFromPlanar(7, 7, 0)));  // untouched on failure
}

TEST(OdometryBufferTest, EqualStampReplacesTheNewest) {
  OdometryBuffer buffer;
  buffer.Add(1, PoseFromPlanar(1, 0, 0));
  buffer.Add(1, PoseFromPlanar(2, 0, 0));
  EXPECT_EQ(buffer.size(), 1u);
  Pose3 pose;
  ASSERT_EQ(buffer.At(1, pose), OdometryBuffer::Lookup::kOk);
  EXPECT_NEAR(pose.translation().x(), 2.0, kTol);
}

TEST(OdometryBufferTest, DropsEntriesOlderThanTheWindow) {
  OdometryBuffer::Options options;
  options.keep_s = 2.0;
  OdometryBuffer buffer(options);
  for (int64_t s = 0; s <= 10; ++s) buffer.Add(s * kSecondNs, PoseFromPlanar(static_cast<double>(s), 0, 0));
  EXPECT_EQ(buffer.oldest_stamp_ns(), 8 * kSecondNs);  // newest - 2 s is still kept
  EXPECT_EQ(buffer.size(), 3u);
  Pose3 pose;
  EXPECT_EQ(buffer.At(7 * kSecondNs, pose), OdometryBuffer::Lookup::kTooOld);
  EXPECT_EQ(buffer.At(8 * kSecondNs, pose), OdometryBuffer::Lookup::kOk);
}

TEST(OdometryBufferTest, KeepsAtLeastTwoEntriesAcrossAGap) {
  OdometryBuffer::Options options;
  options.keep_s = 1.0;
  OdometryBuffer buffer(options);
  buffer.Add(0, PoseFromPlanar(0, 0, 0));
  buffer.Add(100 * kSecondNs, PoseFromPlanar(10, 0, 0));
  EXPECT_EQ(buffer.size(), 2u);
  Pose3 pose;
  ASSERT_EQ(buffer.At(50 * kSecondNs, pose), OdometryBuffer::Lookup::kOk);
  EXPECT_NEAR(pose.translation().x(), 5.0, kTol);
  buffer.Add(200 * kSecondNs, PoseFromPlanar(20, 0, 0));
  EXPECT_EQ(buffer.size(), 2u);
  EXPECT_EQ(buffer.oldest_stamp_ns(), 100 * kSecondNs);
}

TEST(OdometryBufferTest, HandlesStampsAtTheEndsOfTheInt64Range) {
  OdometryBuffer buffer;
  const int64_t lo = std::numeric_limits<int64_t>::min();
  const int64_t hi = std::numeric_limits<int64_t>::max();
  buffer.Add(lo, PoseFromPlanar(0, 0, 0));
  buffer.Add(hi, PoseFromPlanar(2, 0, 0));
  Pose3 pose;
  ASSERT_EQ(buffer.At(0, pose), OdometryBuffer::Lookup::kOk);
  EXPECT_NEAR(pose.translation().x(), 1.0, 1e-6);
}

// ---- malformed input ----

TEST(PoseTest, RejectsNonFiniteValuesAndZeroQuaternions) {
  const double nan = std::numeric_limits<double>::quiet_NaN();
  const double inf = std::numeric_limits<double>::infinity();
  ExpectReason([&] { (void)PoseFromArray({nan, 0, 0, 0, 0, 0, 1}); }, "invalid_pose");
  ExpectReason([&] { (void)PoseFromArray({0, 0, 0, 0, 0, inf, 1}); }, "invalid_pose");
  ExpectReason([] { (void)PoseFromArray({0, 0, 0, 0, 0, 0, 0}); }, "invalid_pose");
  ExpectReason([] { (void)PoseFromArray({0, 0, 0, 1e-7, 0, 0, 1e-7}); }, "invalid_pose");
  ExpectReason([&] { (void)PoseFromPlanar(0, 0, nan); }, "invalid_pose");
}

TEST(OdometryBufferTest, RejectsStampsGoingBack) {
  OdometryBuffer buffer;
  buffer.Add(2 * kSecondNs, PoseFromPlanar(1, 0, 0));
  ExpectReason([&] { buffer.Add(2 * kSecondNs - 1, PoseFromPlanar(9, 0, 0)); }, "out_of_order");
  EXPECT_EQ(buffer.size(), 1u);
  Pose3 pose;
  ASSERT_EQ(buffer.At(2 * kSecondNs, pose), OdometryBuffer::Lookup::kOk);
  EXPECT_NEAR(pose.translation().x(), 1.0, kTol);
}

TEST(OdometryBufferTest, RejectsInvalidOptions) {
  for (double keep_s : {0.0, -1.0, std::numeric_limits<double>::quiet_NaN(), 1e7}) {
    OdometryBuffer::Options options;
    options.keep_s = keep_s;
    ExpectReason([&] { OdometryBuffer buffer(options); }, "invalid_options");
  }
}

}  // namespace
}  // namespace mapfuse::core
