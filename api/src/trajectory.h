// Private: a robot's current pose and a downsampled trail of where it went, in bounded memory. A
// point is kept when the robot moved `min_step_m` or turned `min_turn_rad` since the last kept one;
// when `max_points` are kept, every second point is dropped and the step doubles, so a long session
// keeps an evenly thinned trail of its whole run.
#pragma once

#include <array>
#include <cstdint>
#include <optional>
#include <vector>

#include "mapfuse/core/pose.h"

namespace mapfuse::api {

struct TrajectoryOptions {
  double min_step_m = 0.05;
  double min_turn_rad = 0.1;
  size_t max_points = 2048;  ///< >= 4
};

/// Not thread safe: the owner serialises access.
class Trajectory {
 public:
  explicit Trajectory(TrajectoryOptions options = {});

  struct Point {
    std::array<double, 3> position_m{};
    int64_t stamp_ns = 0;
  };
  struct Current {
    std::array<double, 7> pose{};  ///< T_map_base as [tx, ty, tz, qx, qy, qz, qw]
    int64_t stamp_ns = 0;
  };

  /// Records the base pose at a frame's stamp.
  void Add(int64_t stamp_ns, const core::Pose3& T_map_base);

  [[nodiscard]] const std::optional<Current>& current() const { return current_; }
  [[nodiscard]] const std::vector<Point>& points() const { return points_; }
  /// The spacing now in force (grows as the trail is thinned).
  [[nodiscard]] double step_m() const { return step_m_; }
  /// Incremented whenever kept points are dropped (so an index into points() from before is stale).
  [[nodiscard]] uint64_t generation() const { return generation_; }
  /// Poses recorded in all.
  [[nodiscard]] uint64_t poses_seen() const { return poses_seen_; }

 private:
  TrajectoryOptions options_;
  std::optional<Current> current_;
  core::Pose3 last_kept_ = core::Pose3::Identity();
  std::vector<Point> points_;
  double step_m_;
  double turn_rad_;
  uint64_t generation_ = 0;
  uint64_t poses_seen_ = 0;
};

}  // namespace mapfuse::api
