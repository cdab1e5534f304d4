// Quality of an occupancy map against a reference (e.g. a simulator's ground truth), as issue 4
// defines it: completeness, precision, openings preserved, unknown share inside the room.
#pragma once

#include <cstddef>
#include <cstdint>
#include <vector>

#include "mapfuse/core/geometry.h"

namespace mapfuse::core {

class OccupancyMap;

/// Shares in [0, 1] and the voxel counts they come from. All counts are of voxels at the maps'
/// resolution (pruned leaves expanded). A share whose denominator is 0 is 1 (nothing to miss).
struct MapQuality {
  double completeness = 1.0;        ///< reference_occupied_found / reference_occupied
  double precision = 1.0;           ///< map_occupied_confirmed / map_occupied
  double openings_preserved = 1.0;  ///< opening_free_kept / opening_free
  double unknown_inside = 0.0;      ///< interior_unknown / interior

  size_t reference_occupied = 0;        ///< voxels the reference calls occupied
  size_t reference_occupied_found = 0;  ///< ... that the map calls occupied too
  size_t map_occupied = 0;              ///< voxels the map calls occupied
  size_t map_occupied_confirmed = 0;    ///< ... that the reference calls occupied too
  size_t opening_free = 0;              ///< reference-free voxels with their centre in an opening box
  size_t opening_free_kept = 0;         ///< ... that the map calls free
  size_t interior = 0;                  ///< voxels with their centre in the interior box
  size_t interior_unknown = 0;          ///< ... unknown in the map
};

/// Compares `map` with `reference` (same resolution, else Error "resolution_mismatch"). A voxel
/// belongs to a box when its centre lies in it (boundaries included); overlapping opening boxes
/// count a voxel once per box. Const on both maps: safe alongside other const calls on them. Cost:
/// one point query per occupied voxel of either map and per voxel of the boxes; more than max_voxels
/// of them: Error(kPayloadTooLarge, "too_large"), checked before any.
[[nodiscard]] MapQuality CompareMaps(const OccupancyMap& map, const OccupancyMap& reference,
                                     const std::vector<Box3d>& openings, const Box3d& interior,
                                     uint64_t max_voxels = UINT64_MAX);

}  // namespace mapfuse::core
