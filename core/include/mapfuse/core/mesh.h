// Triangle meshes for initial-guess models (issue 4): small, defensive readers for STL, OBJ, OFF and
// PLY, a rigid transform with a unit scale, and deterministic surface sampling for fusion.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <array>
#include <cstddef>
#include <cstdint>
#include <optional>
#include <string_view>
#include <vector>

#include "mapfuse/core/geometry.h"

namespace mapfuse::core {

/// An indexed triangle mesh in the frame and units of whoever holds it.
struct TriangleMesh {
  std::vector<Eigen::Vector3d> vertices;
  std::vector<std::array<uint32_t, 3>> triangles;  ///< indices into vertices
};

/// File formats ReadMesh understands.
enum class MeshFormat : uint8_t {
  kStl,  ///< binary or ASCII, told apart from the bytes
  kObj,  ///< v / f records; polygons fanned; negative (relative) indices
  kOff,  ///< OFF header; n-gons fanned
  kPly,  ///< ascii or binary_little_endian; vertex x,y,z; face list vertex_indices
};

/// What the reader did beyond copying triangles.
struct MeshStats {
  size_t polygons = 0;              ///< faces in the file (each polygon once)
  size_t degenerate_triangles = 0;  ///< zero-area triangles dropped (repeated or collinear vertices)
};

/// A parsed mesh and what parsing it did.
struct ParsedMesh {
  TriangleMesh mesh;
  MeshStats stats;
};

/// Guesses the format from the first bytes (PLY/OFF magic, "solid ... facet", the binary STL size
/// rule 84 + 50 n, OBJ "v " records); nullopt if none fits.
[[nodiscard]] std::optional<MeshFormat> DetectMeshFormat(std::string_view bytes);

/// Parses a mesh. Throws Error(kInvalidArgument, "invalid_mesh") on malformed input, counts that do
/// not fit the bytes, non-finite coordinates, out-of-range indices, or a mesh with no non-degenerate
/// triangle. Zero-area triangles are dropped and counted. Pure function, thread safe.
[[nodiscard]] ParsedMesh ReadMeshWithStats(std::string_view bytes, MeshFormat format);

/// The vertices of a PLY file as a point cloud (ascii or binary_little_endian; other elements, faces
/// included, are read and ignored). NaN vertices are skipped and counted; infinite ones are refused.
/// Throws Error(kInvalidArgument, "invalid_mesh") like ReadMesh.
struct PlyCloud {
  std::vector<Eigen::Vector3f> points;
  size_t skipped_nan = 0;
};
[[nodiscard]] PlyCloud ReadPlyCloud(std::string_view bytes);

/// ReadMeshWithStats without the stats.
[[nodiscard]] TriangleMesh ReadMesh(std::string_view bytes, MeshFormat format);

/// The mesh with every vertex v replaced by T_map_model * (scale_to_m * v): the model's units are
/// scaled to metres first (e.g. 0.001 for millimetres), then moved into the map frame.
[[nodiscard]] TriangleMesh Transformed(const TriangleMesh& mesh_model, const Eigen::Isometry3d& T_map_model,
                                       double scale_to_m);

/// Total surface area (in the mesh's units squared).
[[nodiscard]] double SurfaceArea(const TriangleMesh& mesh);

/// Deterministic samples on the surface. Each triangle (a, b, c) is cut into n^2 similar triangles
/// with n = ceil(longest edge / spacing_m), and every grid point a + i/n (b-a) + j/n (c-a), i+j <= n,
/// is a sample (vertices and edges included, so shared edges are sampled by both triangles). Every
/// point of the surface is then within spacing_m / sqrt(3) of a sample, and the count is about
/// (longest edge / spacing)^2 / 2 per triangle, i.e. proportional to area / spacing^2 for a given
/// triangle shape. Callers fusing into a map pass spacing_m = resolution / 2 so that every voxel the
/// surface crosses with more than a sliver gets a sample; box edges and corners are always sampled.
/// spacing_m must be > 0 and finite (Error "invalid_spacing" otherwise).
[[nodiscard]] Points3f SampleSurface(const TriangleMesh& mesh_map, double spacing_m);

/// How many points SampleSurface(mesh_map, spacing_m) returns, without allocating them: lets a caller
/// refuse a mesh far too large for its map before sampling it. Same errors as SampleSurface.
[[nodiscard]] size_t SampleCount(const TriangleMesh& mesh_map, double spacing_m);

}  // namespace mapfuse::core
