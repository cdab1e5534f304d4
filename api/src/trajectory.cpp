#include "trajectory.h"

#include <algorithm>
#include <cassert>

namespace mapfuse::api {

Trajectory::Trajectory(TrajectoryOptions options)
    : options_(options), step_m_(options.min_step_m), turn_rad_(options.min_turn_rad) {
  assert(options_.max_points >= 4);
  points_.reserve(options_.max_points);
}

void Trajectory::Add(int64_t stamp_ns, const core::Pose3& T_map_base) {
  ++poses_seen_;
  current_ = Current{core::PoseToArray(T_map_base), stamp_ns};
  if (!points_.empty()) {
    const double moved = (T_map_base.translation() - last_kept_.translation()).norm();
    const double turned = Eigen::AngleAxisd(last_kept_.linear().transpose() * T_map_base.linear()).angle();
    if (moved < step_m_ && turned < turn_rad_) return;
  }
  if (points_.size() >= options_.max_points) {
    // Keep every second point (the first stays), then double the spacing so the trail stays even.
    size_t kept = 0;
    for (size_t i = 0; i < points_.size(); i += 2) points_[kept++] = points_[i];
    points_.resize(kept);
    step_m_ *= 2;
    turn_rad_ *= 2;
    ++generation_;
  }
  const Eigen::Vector3d t = T_map_base.translation();
  points_.push_back({{t.x(), t.y(), t.z()}, stamp_ns});
  last_kept_ = T_map_base;
}

}  // namespace mapfuse::api
