#include "mapfuse/core/map_metrics.h"

#include <cmath>
#include <cstdint>
#include <limits>

#include "mapfuse/core/error.h"
#include "mapfuse/core/occupancy_map.h"

namespace mapfuse::core {
namespace {

double Share(size_t part, size_t whole, double if_empty) {
  return whole == 0 ? if_empty : static_cast<double>(part) / static_cast<double>(whole);
}

/// Calls f(centre) for every max-depth voxel of every leaf of `map` in `state`.
template <typename F>
void ForEachVoxel(const OccupancyMap& map, VoxelState state, F&& f) {
  // The whole representable volume (LeavesInBox clamps), so that no partly covered leaf is missed.
  const Box3d everything{Eigen::Vector3d::Constant(-1e9), Eigen::Vector3d::Constant(1e9)};
  std::vector<LeafInfo> leaves;
  map.LeavesInBox(everything, state, std::numeric_limits<size_t>::max(), leaves);
  const double res = map.options().resolution_m;
  for (const LeafInfo& leaf : leaves) {
    const int64_t n = std::max<int64_t>(1, std::llround(leaf.size_m / res));
    const Eigen::Vector3d first = leaf.center_map - Eigen::Vector3d::Constant(leaf.size_m / 2 - res / 2);
    for (int64_t i = 0; i < n; ++i) {
      for (int64_t j = 0; j < n; ++j) {
        for (int64_t k = 0; k < n; ++k) f(first + res * Eigen::Vector3d(i, j, k));
      }
    }
  }
}

/// Calls f(centre) for every voxel whose centre is in the box.
template <typename F>
void ForEachVoxelIn(const Box3d& box, double res, F&& f) {
  Eigen::Array3i lo, hi;
  for (int a = 0; a < 3; ++a) {
    lo[a] = static_cast<int>(std::ceil(box.min[a] / res - 0.5));
    hi[a] = static_cast<int>(std::floor(box.max[a] / res - 0.5));
  }
  for (int i = lo[0]; i <= hi[0]; ++i) {
    for (int j = lo[1]; j <= hi[1]; ++j) {
      for (int k = lo[2]; k <= hi[2]; ++k)
        f(res * (Eigen::Vector3d(i, j, k) + Eigen::Vector3d::Constant(0.5)));
    }
  }
}

}  // namespace

MapQuality CompareMaps(const OccupancyMap& map, const OccupancyMap& reference,
                       const std::vector<Box3d>& openings, const Box3d& interior) {
  const double res = map.options().resolution_m;
  if (std::abs(res - reference.options().resolution_m) > 1e-9 * res) {
    ThrowInvalid("resolution_mismatch", "the map and the reference have different resolutions");
  }
  MapQuality q;
  ForEachVoxel(reference, VoxelState::kOccupied, [&](const Eigen::Vector3d& c) {
    ++q.reference_occupied;
    if (map.QueryPoint(c).state == VoxelState::kOccupied) ++q.reference_occupied_found;
  });
  ForEachVoxel(map, VoxelState::kOccupied, [&](const Eigen::Vector3d& c) {
    ++q.map_occupied;
    if (reference.QueryPoint(c).state == VoxelState::kOccupied) ++q.map_occupied_confirmed;
  });
  for (const Box3d& box : openings) {
    ForEachVoxelIn(box, res, [&](const Eigen::Vector3d& c) {
      if (reference.QueryPoint(c).state != VoxelState::kFree) return;
      ++q.opening_free;
      if (map.QueryPoint(c).state == VoxelState::kFree) ++q.opening_free_kept;
    });
  }
  ForEachVoxelIn(interior, res, [&](const Eigen::Vector3d& c) {
    ++q.interior;
    if (map.QueryPoint(c).state == VoxelState::kUnknown) ++q.interior_unknown;
  });
  q.completeness = Share(q.reference_occupied_found, q.reference_occupied, 1.0);
  q.precision = Share(q.map_occupied_confirmed, q.map_occupied, 1.0);
  q.openings_preserved = Share(q.opening_free_kept, q.opening_free, 1.0);
  q.unknown_inside = Share(q.interior_unknown, q.interior, 0.0);
  return q;
}

}  // namespace mapfuse::core
