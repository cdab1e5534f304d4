// Geometry value types. Frames are named in variable names (points_map, T_map_sensor); units in
// suffixes (_m). Conventions: docs/architecture.md#frames.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <vector>

namespace mapfuse::core {

/// A point cloud in the frame its name says.
using Points3f = std::vector<Eigen::Vector3f>;

/// Axis-aligned box in the map frame, min <= max component-wise.
struct Box3d {
  Eigen::Vector3d min = Eigen::Vector3d::Zero();
  Eigen::Vector3d max = Eigen::Vector3d::Zero();
};

}  // namespace mapfuse::core
