// The volume a closed initial-guess mesh encloses, as the voxels of the map's grid (issue 4, the
// `prior` merge strategy sets the prior of the enclosed volume as well as of the surface).
#pragma once

#include <cstddef>

#include "mapfuse/core/geometry.h"
#include "mapfuse/core/mesh.h"

namespace mapfuse::core {

/// Voxel centres inside a mesh, and how many grid columns could not be decided.
struct EnclosedVoxels {
  Points3f centres;         ///< centres of voxels whose centre lies inside the mesh
  size_t open_columns = 0;  ///< grid columns crossed an odd number of times (mesh not closed there); skipped
};

/// Voxels of the grid with edge resolution_m (voxel i spans [i*res, (i+1)*res), centre (i+0.5)*res on
/// each axis: OctoMap's grid) whose centre is inside the closed mesh `mesh_map`, by the parity of the
/// crossings of a vertical line through each column centre (x, y), for the columns over the mesh's xy
/// bounds. Orientation and vertex sharing do not matter: crossings are decided in exact integer
/// arithmetic with a symbolic perturbation of the line, so a line through a shared edge or vertex is
/// counted once, duplicate (unwelded) vertices behave like shared ones and vertical triangles are never
/// crossed. Along z a centre on a crossing belongs to the span above it: [z_in, z_out).
/// Centres come column by column (x fastest, then y), each column from the bottom up.
/// Throws Error(kInvalidArgument, "invalid_resolution") for a resolution that is not > 0 and finite,
/// "invalid_mesh" for non-finite vertices or out-of-range indices, and "initial_guess_too_large" when
/// more than max_voxels centres would be produced, or when the mesh's xy bounds span more than max_voxels
/// columns, or its triangles cover more than 8 max_voxels columns in all (checked before allocating).
/// Pure function, thread safe.
[[nodiscard]] EnclosedVoxels VoxelsInside(const TriangleMesh& mesh_map, double resolution_m,
                                          size_t max_voxels);

}  // namespace mapfuse::core
