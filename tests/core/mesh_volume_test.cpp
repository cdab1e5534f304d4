// VoxelsInside against brute force: analytic boxes, the real box meshes made into a room, nested
// shells, open meshes, faces and vertices exactly on the grid, and the guards.
#include "mapfuse/core/mesh_volume.h"

#include <gtest/gtest.h>

#include <array>
#include <cmath>
#include <fstream>
#include <functional>
#include <limits>
#include <map>
#include <numbers>
#include <set>
#include <sstream>
#include <string>
#include <tuple>

#include "mapfuse/core/error.h"
#include "testing/data_dir.h"
#include "testing/expect_error.h"

namespace mapfuse::core {
namespace {

constexpr size_t kNoLimit = 100'000'000;
constexpr double kCoarseRes = 0.1;
constexpr double kRoomRes = 0.05;
const Eigen::Vector3d kRoomSize(4.0, 3.0, 2.5);
const Eigen::Vector3d kRoomOrigin(0.013, -0.027, 0.011);  // off the grid: no centre on a wall

using Key = std::tuple<int64_t, int64_t, int64_t>;

std::string ReadFile(const std::filesystem::path& path) {
  std::ifstream in(path, std::ios::binary);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

/// A box with each face cut into n x n squares of two triangles. `welded` shares vertices between
/// faces and squares; otherwise every triangle has its own three vertices (like unwelded exports).
/// `flip` reverses every triangle's orientation.
TriangleMesh Box(const Eigen::Vector3d& min, const Eigen::Vector3d& max, int n = 1, bool welded = true,
                 bool flip = false) {
  TriangleMesh mesh;
  std::map<std::tuple<double, double, double>, uint32_t> index;
  auto vertex = [&](const Eigen::Vector3d& v) -> uint32_t {
    if (welded) {
      const auto key = std::make_tuple(v.x(), v.y(), v.z());
      const auto it = index.find(key);
      if (it != index.end()) return it->second;
      index[key] = static_cast<uint32_t>(mesh.vertices.size());
    }
    mesh.vertices.push_back(v);
    return static_cast<uint32_t>(mesh.vertices.size() - 1);
  };
  const Eigen::Vector3d size = max - min;
  for (int axis = 0; axis < 3; ++axis) {
    const int u = (axis + 1) % 3, w = (axis + 2) % 3;
    for (int side = 0; side < 2; ++side) {
      auto at = [&](int i, int j) {
        Eigen::Vector3d p;
        p[axis] = side ? max[axis] : min[axis];
        p[u] = min[u] + size[u] * i / n;
        p[w] = min[w] + size[w] * j / n;
        return p;
      };
      for (int i = 0; i < n; ++i) {
        for (int j = 0; j < n; ++j) {
          std::array<Eigen::Vector3d, 4> q = {at(i, j), at(i + 1, j), at(i + 1, j + 1), at(i, j + 1)};
          // Outward orientation: counter-clockwise seen from outside on the max side.
          const bool reverse = (side == 0) != flip;
          for (const auto& tri : {std::array<int, 3>{0, 1, 2}, std::array<int, 3>{0, 2, 3}}) {
            std::array<uint32_t, 3> t = {vertex(q[tri[0]]), vertex(q[tri[1]]), vertex(q[tri[2]])};
            if (reverse) std::swap(t[1], t[2]);
            mesh.triangles.push_back(t);
          }
        }
      }
    }
  }
  return mesh;
}

/// Every voxel centre of the grid in [lo, hi] for which `inside` holds, as integer keys.
std::set<Key> BruteForce(const Eigen::Vector3d& lo, const Eigen::Vector3d& hi, double res,
                         const std::function<bool(const Eigen::Vector3d&)>& inside) {
  std::set<Key> keys;
  const Eigen::Vector3i a = (lo / res).array().floor().cast<int>() - 1;
  const Eigen::Vector3i b = (hi / res).array().floor().cast<int>() + 1;
  for (int x = a.x(); x <= b.x(); ++x)
    for (int y = a.y(); y <= b.y(); ++y)
      for (int z = a.z(); z <= b.z(); ++z) {
        const Eigen::Vector3d c = (Eigen::Vector3d(x, y, z).array() + 0.5) * res;
        if (inside(c)) keys.emplace(x, y, z);
      }
  return keys;
}

std::set<Key> Keys(const Points3f& centres, double res) {
  std::set<Key> keys;
  for (const Eigen::Vector3f& c : centres) {
    keys.emplace(static_cast<int64_t>(std::floor(c.x() / res)), static_cast<int64_t>(std::floor(c.y() / res)),
                 static_cast<int64_t>(std::floor(c.z() / res)));
  }
  return keys;
}

bool InBox(const Eigen::Vector3d& p, const Eigen::Vector3d& min, const Eigen::Vector3d& max) {
  return (p.array() > min.array()).all() && (p.array() < max.array()).all();
}

/// The real [-1, 1]^3 cube stretched and moved onto the room.
TriangleMesh ToRoom(const TriangleMesh& cube) {
  TriangleMesh room = cube;
  for (Eigen::Vector3d& v : room.vertices)
    v = kRoomOrigin + kRoomSize.cwiseProduct((v + Eigen::Vector3d::Ones()) / 2.0);
  return room;
}

void ExpectRoomMatchesBruteForce(const std::filesystem::path& path) {
  const std::string bytes = ReadFile(path);
  const TriangleMesh room = ToRoom(ReadMesh(bytes, *DetectMeshFormat(bytes)));
  const EnclosedVoxels got = VoxelsInside(room, kRoomRes, kNoLimit);
  const Eigen::Vector3d max = kRoomOrigin + kRoomSize;
  const std::set<Key> expected = BruteForce(
      kRoomOrigin, max, kRoomRes, [&](const Eigen::Vector3d& p) { return InBox(p, kRoomOrigin, max); });
  EXPECT_EQ(got.open_columns, 0u) << path;
  EXPECT_EQ(got.centres.size(), expected.size()) << path;
  EXPECT_EQ(Keys(got.centres, kRoomRes), expected) << path;
}

// ---- boxes against brute force ----

TEST(MeshVolumeTest, CubeOffTheGridGivesExactlyTheCentresInside) {
  const Eigen::Vector3d min = Eigen::Vector3d::Constant(0.013), max = Eigen::Vector3d::Constant(1.013);
  const EnclosedVoxels got = VoxelsInside(Box(min, max), kCoarseRes, kNoLimit);
  const std::set<Key> expected =
      BruteForce(min, max, kCoarseRes, [&](const Eigen::Vector3d& p) { return InBox(p, min, max); });
  EXPECT_EQ(expected.size(), 1000u);
  EXPECT_EQ(got.open_columns, 0u);
  EXPECT_EQ(got.centres.size(), expected.size());
  EXPECT_EQ(Keys(got.centres, kCoarseRes), expected);
}

TEST(MeshVolumeTest, CentresAreOnTheGridColumnByColumnBottomUp) {
  const EnclosedVoxels got =
      VoxelsInside(Box({0.013, 0.013, 0.013}, {0.313, 0.213, 0.313}), kCoarseRes, kNoLimit);
  ASSERT_EQ(got.centres.size(), 3u * 2u * 3u);
  for (size_t i = 0; i < got.centres.size(); ++i) {
    const Eigen::Vector3f& c = got.centres[i];
    for (int k = 0; k < 3; ++k) EXPECT_NEAR(std::fmod(c[k] / kCoarseRes, 1.0), 0.5, 1e-4);
    if (i % 3 != 0) {
      EXPECT_GT(c.z(), got.centres[i - 1].z());  // within a column, upwards
    }
  }
  EXPECT_LT(got.centres[0].x(), got.centres[3].x());  // x fastest
}

TEST(MeshVolumeTest, OrientationAndWeldingDoNotMatter) {
  const Eigen::Vector3d min(0.013, 0.021, 0.007), max(0.87, 0.66, 0.51);
  const size_t reference = VoxelsInside(Box(min, max), kCoarseRes, kNoLimit).centres.size();
  EXPECT_GT(reference, 0u);
  for (const bool welded : {true, false}) {
    for (const bool flip : {true, false}) {
      const EnclosedVoxels got = VoxelsInside(Box(min, max, 3, welded, flip), kCoarseRes, kNoLimit);
      EXPECT_EQ(got.centres.size(), reference) << "welded " << welded << " flip " << flip;
      EXPECT_EQ(got.open_columns, 0u);
    }
  }
}

TEST(MeshVolumeTest, CubeRotatedAboutZMatchesPointInCube) {
  const Eigen::Vector3d centre(1.0123, 0.9871, 1.0049);
  constexpr double kHalf = 0.5;
  const Eigen::Isometry3d T_map_cube(Eigen::Translation3d(centre) *
                                     Eigen::AngleAxisd(std::numbers::pi / 4, Eigen::Vector3d::UnitZ()));
  const TriangleMesh cube = Transformed(
      Box(-Eigen::Vector3d::Constant(kHalf), Eigen::Vector3d::Constant(kHalf), 2), T_map_cube, 1.0);
  const EnclosedVoxels got = VoxelsInside(cube, kRoomRes, kNoLimit);
  const std::set<Key> expected =
      BruteForce(centre.array() - 1.0, centre.array() + 1.0, kRoomRes, [&](const Eigen::Vector3d& p) {
        return ((T_map_cube.inverse() * p).cwiseAbs().array() < kHalf).all();
      });
  EXPECT_EQ(got.open_columns, 0u);
  EXPECT_EQ(got.centres.size(), expected.size());
  EXPECT_EQ(Keys(got.centres, kRoomRes), expected);
}

TEST(MeshVolumeTest, NestedShellsEncloseOnlyTheWall) {
  const Eigen::Vector3d outer_min(0.013, 0.013, 0.013), outer_max(2.013, 1.513, 1.213);
  const Eigen::Vector3d inner_min(0.313, 0.287, 0.241), inner_max(1.713, 1.239, 0.977);
  const std::set<Key> expected = BruteForce(outer_min, outer_max, kRoomRes, [&](const Eigen::Vector3d& p) {
    return InBox(p, outer_min, outer_max) && !InBox(p, inner_min, inner_max);
  });
  for (const bool inner_inverted : {true, false}) {
    TriangleMesh walls = Box(outer_min, outer_max);
    const TriangleMesh inner = Box(inner_min, inner_max, 1, true, inner_inverted);
    const auto offset = static_cast<uint32_t>(walls.vertices.size());
    walls.vertices.insert(walls.vertices.end(), inner.vertices.begin(), inner.vertices.end());
    for (auto t : inner.triangles) walls.triangles.push_back({t[0] + offset, t[1] + offset, t[2] + offset});
    const EnclosedVoxels got = VoxelsInside(walls, kRoomRes, kNoLimit);
    EXPECT_EQ(got.open_columns, 0u);
    EXPECT_EQ(got.centres.size(), expected.size()) << "inner inverted " << inner_inverted;
    EXPECT_EQ(Keys(got.centres, kRoomRes), expected);
  }
}

// ---- the real meshes ----

TEST(MeshVolumeTest, CgalTriangleCubeAsARoomMatchesBruteForce) {
  ExpectRoomMatchesBruteForce(MAPFUSE_REQUIRE_DATA("meshes-box/cube_cgal.off"));
}

TEST(MeshVolumeTest, CgalQuadCubeAsARoomMatchesBruteForce) {
  ExpectRoomMatchesBruteForce(MAPFUSE_REQUIRE_DATA("meshes-box/cube_quad_cgal.off"));
}

TEST(MeshVolumeTest, PclUnweldedCubeAsARoomMatchesBruteForce) {
  ExpectRoomMatchesBruteForce(MAPFUSE_REQUIRE_DATA("meshes-box/cube_pcl.ply"));
}

// ---- ties: faces, edges and vertices exactly on the grid ----

TEST(MeshVolumeTest, FacesOnVoxelBoundariesGiveWholeVoxels) {
  // Faces at multiples of the resolution: every centre is half a voxel from the nearest face.
  const EnclosedVoxels got = VoxelsInside(Box({0.5, 0.2, 0.1}, {1.5, 0.9, 0.6}, 4), kCoarseRes, kNoLimit);
  EXPECT_EQ(got.open_columns, 0u);
  EXPECT_EQ(got.centres.size(), 10u * 7u * 5u);
}

TEST(MeshVolumeTest, EdgesAndVerticesThroughColumnCentresAreCountedOnce) {
  // Faces at voxel centres, cut into squares whose vertices and edges (the diagonals too) all lie on
  // column centres: without a consistent tie rule columns would be crossed 1 or 3 times. The rule
  // owns the lower x and y boundary (the line is moved by +eps in x, +eps^2 in y) and, along z, the
  // span is [bottom, top): 9 x 9 columns of 9 voxels.
  for (const bool welded : {true, false}) {
    for (const bool flip : {true, false}) {
      const EnclosedVoxels got =
          VoxelsInside(Box({0.05, 0.05, 0.05}, {0.95, 0.95, 0.95}, 9, welded, flip), kCoarseRes, kNoLimit);
      EXPECT_EQ(got.open_columns, 0u) << "welded " << welded << " flip " << flip;
      EXPECT_EQ(got.centres.size(), 9u * 9u * 9u) << "welded " << welded << " flip " << flip;
    }
  }
}

TEST(MeshVolumeTest, VerticalTrianglesAreNeverCrossed) {
  // Only the four walls, no floor or ceiling: every line misses them all.
  TriangleMesh walls = Box({0.013, 0.013, 0.013}, {1.013, 1.013, 1.013});
  std::erase_if(walls.triangles, [&](const std::array<uint32_t, 3>& t) {
    return walls.vertices[t[0]].z() == walls.vertices[t[1]].z() &&
           walls.vertices[t[1]].z() == walls.vertices[t[2]].z();
  });
  ASSERT_EQ(walls.triangles.size(), 8u);
  const EnclosedVoxels got = VoxelsInside(walls, kCoarseRes, kNoLimit);
  EXPECT_TRUE(got.centres.empty());
  EXPECT_EQ(got.open_columns, 0u);
}

// ---- open meshes ----

TEST(MeshVolumeTest, OpenMeshReportsOpenColumnsAndSkipsThem) {
  const Eigen::Vector3d min(0.013, 0.013, 0.013), max(1.013, 1.013, 1.013);
  TriangleMesh open = Box(min, max);
  std::erase_if(open.triangles, [&](const std::array<uint32_t, 3>& t) {
    return open.vertices[t[0]].z() == max.z() && open.vertices[t[1]].z() == max.z() &&
           open.vertices[t[2]].z() == max.z();
  });
  ASSERT_EQ(open.triangles.size(), 10u);
  const EnclosedVoxels got = VoxelsInside(open, kCoarseRes, kNoLimit);
  EXPECT_EQ(got.open_columns, 100u);  // every column under the missing ceiling
  EXPECT_TRUE(got.centres.empty());
}

TEST(MeshVolumeTest, EmptyMeshEnclosesNothing) {
  const EnclosedVoxels got = VoxelsInside(TriangleMesh{}, kCoarseRes, kNoLimit);
  EXPECT_TRUE(got.centres.empty());
  EXPECT_EQ(got.open_columns, 0u);
}

// ---- malformed input and limits ----

TEST(MeshVolumeTest, LimitIsOnTheEnclosedVoxelsNotTheBoundingBox) {
  const TriangleMesh cube = Box(Eigen::Vector3d::Constant(0.013), Eigen::Vector3d::Constant(1.013));
  EXPECT_EQ(VoxelsInside(cube, kCoarseRes, 1000).centres.size(), 1000u);
  testing::ExpectReason([&] { (void)VoxelsInside(cube, kCoarseRes, 999); }, "initial_guess_too_large");
}

TEST(MeshVolumeTest, HugeMeshIsRefusedBeforeRasterising) {
  // 10 km square at 1 cm: 10^12 columns, refused from the bounds alone.
  const TriangleMesh huge = Box({0, 0, 0}, {1e4, 1e4, 1.0});
  testing::ExpectReason([&] { (void)VoxelsInside(huge, 0.01, 10'000'000); }, "initial_guess_too_large");
  const TriangleMesh far = Box({1e14, 0, 0}, {1e14 + 1, 1, 1});
  testing::ExpectReason([&] { (void)VoxelsInside(far, 0.01, kNoLimit); }, "initial_guess_too_large");
}

TEST(MeshVolumeTest, StackedTrianglesAreRefusedByTheWorkGuard) {
  // Thousands of copies of one closed box: few voxels each time, but every copy costs its columns.
  const TriangleMesh box = Box({0.013, 0.013, 0.013}, {1.013, 1.013, 0.05});
  TriangleMesh stacked;
  for (int copy = 0; copy < 200; ++copy) {
    const auto offset = static_cast<uint32_t>(stacked.vertices.size());
    stacked.vertices.insert(stacked.vertices.end(), box.vertices.begin(), box.vertices.end());
    for (auto t : box.triangles) stacked.triangles.push_back({t[0] + offset, t[1] + offset, t[2] + offset});
  }
  testing::ExpectReason([&] { (void)VoxelsInside(stacked, kCoarseRes, 1000); }, "initial_guess_too_large");
}

TEST(MeshVolumeTest, BadResolutionIsRefused) {
  const TriangleMesh cube = Box(Eigen::Vector3d::Zero(), Eigen::Vector3d::Ones());
  for (const double res : {0.0, -0.1, std::nan(""), std::numeric_limits<double>::infinity()})
    testing::ExpectReason([&] { (void)VoxelsInside(cube, res, kNoLimit); }, "invalid_resolution");
}

TEST(MeshVolumeTest, NonFiniteVertexAndBadIndexAreInvalidMesh) {
  TriangleMesh cube = Box(Eigen::Vector3d::Zero(), Eigen::Vector3d::Ones());
  TriangleMesh bad_index = cube;
  bad_index.triangles[0][1] = 1000;
  testing::ExpectReason([&] { (void)VoxelsInside(bad_index, kCoarseRes, kNoLimit); }, "invalid_mesh");
  cube.vertices[0].x() = std::nan("");
  testing::ExpectReason([&] { (void)VoxelsInside(cube, kCoarseRes, kNoLimit); }, "invalid_mesh");
}

}  // namespace
}  // namespace mapfuse::core
