// The odometry motion model (Thrun, Burgard, Fox, "Probabilistic Robotics", tables 5.5 and 5.6):
// the increment between two odometry poses as rot1, trans, rot2, sampled and evaluated with the
// variances of MotionModelOptions.
#pragma once

#include <random>

#include "mapfuse/rbpf/options.h"
#include "mapfuse/rbpf/pose2.h"

namespace mapfuse::rbpf {

/// Samples and evaluates x_t ~ p(x_t | x_{t-1}, u) for u = (odometry before, odometry after).
/// Stateless apart from its options; thread safe (the generator is the caller's).
class OdometryMotionModel {
 public:
  explicit OdometryMotionModel(const MotionModelOptions& options) : options_(options) {}

  /// A pose drawn for a robot that was at `T_map_prev` when odometry read `odom_prev` and now reads
  /// `odom_now`.
  [[nodiscard]] Pose2 Sample(const Pose2& T_map_prev, const Pose2& odom_prev, const Pose2& odom_now,
                             std::mt19937_64& rng) const;

  /// log p(T_map_now | T_map_prev, odom_prev, odom_now), up to the same additive constant for every
  /// pose pair with the same odometry.
  [[nodiscard]] double LogDensity(const Pose2& T_map_now, const Pose2& T_map_prev, const Pose2& odom_prev,
                                  const Pose2& odom_now) const;

 private:
  struct Sigmas {
    double rot1, trans, rot2;
  };
  [[nodiscard]] Sigmas SigmasOf(double rot1, double trans, double rot2) const;

  MotionModelOptions options_;
};

/// An increment as rot1 (turn towards the displacement), trans (its length), rot2 (the rest of the
/// turn). A displacement under 1 mm has rot1 = 0; a backward move keeps trans > 0 with rot1 turned
/// by pi, so backing up is not read as two half turns.
struct OdometryIncrement {
  double rot1_rad = 0.0;
  double trans_m = 0.0;
  double rot2_rad = 0.0;
  bool backward = false;
};
[[nodiscard]] OdometryIncrement DecomposeIncrement(const Pose2& from, const Pose2& to);

}  // namespace mapfuse::rbpf
