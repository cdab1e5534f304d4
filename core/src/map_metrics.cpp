#include "mapfuse/core/map_metrics.h"

#include <algorithm>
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

std::vector<LeafInfo> Leaves(const OccupancyMap& map, VoxelState state) {
  // The whole representable volume (LeavesInBox clamps), so that no partly covered leaf is missed.
  const Box3d everything{Eigen::Vector3d::Constant(-1e9), Eigen::Vector3d::Constant(1e9)};
  std::vector<LeafInfo> leaves;
  map.LeavesInBox(everything, state, std::numeric_limits<size_t>::max(), leaves);
  return leaves;
}

/// Max-depth voxels in these leaves (a pruned leaf of depth d holds 8^(16-d)).
uint64_t VoxelCount(const std::vector<LeafInfo>& leaves) {
  uint64_t n = 0;
  for (const LeafInfo& leaf : leaves) n += uint64_t{1} << (3 * (kTreeDepth - leaf.depth));
  return n;
}

/// Calls f(centre) for every max-depth voxel of every leaf.
template <typename F>
void ForEachVoxel(const OccupancyMap& map, const std::vector<LeafInfo>& leaves, F&& f) {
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

/// Voxels with their centre in the box (as ForEachVoxelIn visits them), as a double: boxes can be huge.
double BoxVoxels(const Box3d& box, double res) {
  double n = 1;
  for (int a = 0; a < 3; ++a) {
    n *= std::max(0.0, std::floor(box.max[a] / res - 0.5) - std::ceil(box.min[a] / res - 0.5) + 1);
  }
  return n;
}

/// Calls f(centre) for every voxel whose centre is in the box.
template <typename F>
void ForEachVoxelIn(const Box3d& box, double res, F&& f) {
  Eigen::Array3i lo, hi;
  for (int a = 0; a < 3; ++a) {
    // Beyond the representable volume there are no voxels; clamping also keeps the casts defined.
    const double bound = 32768.0;
    lo[a] = static_cast<int>(std::clamp(std::ceil(box.min[a] / res - 0.5), -bound, bound));
    hi[a] = static_cast<int>(std::clamp(std::floor(box.max[a] / res - 0.5), -bound - 1, bound));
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
                       const std::vector<Box3d>& openings, const Box3d& interior, uint64_t max_voxels) {
  const double res = map.options().resolution_m;
  if (std::abs(res - reference.options().resolution_m) > 1e-9 * res) {
    ThrowInvalid("resolution_mismatch", "the map and the reference have different resolutions");
  }
  // Bound the work before doing it: one point query per voxel of the occupied leaves and the boxes.
  const std::vector<LeafInfo> reference_leaves = Leaves(reference, VoxelState::kOccupied);
  const std::vector<LeafInfo> map_leaves = Leaves(map, VoxelState::kOccupied);
  double work = static_cast<double>(VoxelCount(reference_leaves)) + static_cast<double>(VoxelCount(map_leaves));
  for (const Box3d& box : openings) work += BoxVoxels(box, res);
  work += BoxVoxels(interior, res);
  if (work > static_cast<double>(max_voxels)) {
    throw Error(ErrorCode::kPayloadTooLarge, "too_large",
                "comparing these maps takes " + std::to_string(static_cast<uint64_t>(work)) +
                    " voxel queries (limit " + std::to_string(max_voxels) + ")");
  }
  MapQuality q;
  ForEachVoxel(reference, reference_leaves, [&](const Eigen::Vector3d& c) {
    ++q.reference_occupied;
    if (map.QueryPoint(c).state == VoxelState::kOccupied) ++q.reference_occupied_found;
  });
  ForEachVoxel(map, map_leaves, [&](const Eigen::Vector3d& c) {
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
