#include "mapfuse/core/mesh.h"

#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <fstream>
#include <set>
#include <sstream>
#include <string>
#include <tuple>

#include "mapfuse/core/error.h"
#include "testing/data_dir.h"

namespace mapfuse::core {
namespace {

constexpr double kTol = 1e-9;
constexpr double kCubeArea = 24.0;  // [-1, 1]^3
constexpr double kResolution = 0.05;

// A unit right triangle and a unit square (two triangles) in each text format.
constexpr const char* kObjSquare =
    "# square\n"
    "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n"
    "vn 0 0 1\n"
    "f 1//1 2//1 3//1 4//1\n";
constexpr const char* kObjNegative = "v 0 0 0\nv 1 0 0\nv 0 1 0\nf -3 -2 -1\n";
constexpr const char* kOffPentagon = "OFF\n5 1 0\n0 0 0\n1 0 0\n1.5 1 0\n0.5 1.5 0\n-0.5 1 0\n5 0 1 2 3 4\n";
constexpr const char* kAsciiStl =
    "solid tri\n"
    " facet normal 0 0 1\n  outer loop\n   vertex 0 0 0\n   vertex 1 0 0\n   vertex 0 1 0\n  endloop\n"
    " endfacet\n"
    "endsolid tri\n";
constexpr const char* kAsciiPly =
    "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n"
    "property uchar red\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n"
    "0 0 0 255\n1 0 0 255\n1 1 0 255\n0 1 0 255\n4 0 1 2 3\n";

std::string ReadFile(const std::filesystem::path& path) {
  std::ifstream in(path, std::ios::binary);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

template <typename T>
void Append(std::string& out, T value) {
  char bytes[sizeof(T)];
  std::memcpy(bytes, &value, sizeof(T));
  out.append(bytes, sizeof(T));
}

std::string BinaryStl(const std::vector<std::array<Eigen::Vector3f, 3>>& facets) {
  std::string out(80, ' ');
  out.replace(0, 5, "solid");  // some exporters do this; the size rule must still win
  Append<uint32_t>(out, static_cast<uint32_t>(facets.size()));
  for (const auto& f : facets) {
    for (int k = 0; k < 3; ++k) Append<float>(out, 0.0f);
    for (const auto& v : f) {
      for (int k = 0; k < 3; ++k) Append<float>(out, v[k]);
    }
    Append<uint16_t>(out, 0);
  }
  return out;
}

std::string BinaryPly(bool double_coords, bool int_count) {
  std::string out = "ply\nformat binary_little_endian 1.0\nelement vertex 3\n";
  const char* t = double_coords ? "double" : "float";
  out += std::string("property ") + t + " x\nproperty " + t + " y\nproperty " + t + " z\n";
  out +=
      std::string("element face 1\nproperty list ") + (int_count ? "int" : "uchar") + " int vertex_indices\n";
  out += "end_header\n";
  const float xyz[3][3] = {{0, 0, 0}, {2, 0, 0}, {0, 2, 0}};
  for (const auto& v : xyz) {
    for (float c : v) double_coords ? Append<double>(out, c) : Append<float>(out, c);
  }
  int_count ? Append<int32_t>(out, 3) : Append<uint8_t>(out, 3);
  for (int32_t i : {0, 1, 2}) Append<int32_t>(out, i);
  return out;
}

void ExpectInvalidMesh(std::string_view bytes, MeshFormat format) {
  try {
    (void)ReadMesh(bytes, format);
    ADD_FAILURE() << "expected invalid_mesh for: " << std::string(bytes.substr(0, 80));
  } catch (const Error& e) {
    EXPECT_EQ(e.reason(), "invalid_mesh");
    EXPECT_EQ(e.code(), ErrorCode::kInvalidArgument);
  }
}

using VoxelKey = std::tuple<int64_t, int64_t, int64_t>;

VoxelKey KeyOf(const Eigen::Vector3f& p, double res) {
  return {static_cast<int64_t>(std::floor(p.x() / res)), static_cast<int64_t>(std::floor(p.y() / res)),
          static_cast<int64_t>(std::floor(p.z() / res))};
}

TriangleMesh Cube(double half_size, const Eigen::Vector3d& centre) {
  TriangleMesh mesh;
  for (int i = 0; i < 8; ++i) {
    mesh.vertices.push_back(centre +
                            half_size * Eigen::Vector3d(i & 1 ? 1 : -1, i & 2 ? 1 : -1, i & 4 ? 1 : -1));
  }
  // Two triangles per face; orientation does not matter here.
  mesh.triangles = {{0, 1, 3}, {0, 3, 2}, {4, 5, 7}, {4, 7, 6}, {0, 1, 5}, {0, 5, 4},
                    {2, 3, 7}, {2, 7, 6}, {0, 2, 6}, {0, 6, 4}, {1, 3, 7}, {1, 7, 5}};
  return mesh;
}

// ---- real files ----

TEST(MeshTest, ReadsTheCgalTriangleCube) {
  const std::string bytes = ReadFile(MAPFUSE_REQUIRE_DATA("meshes-box/cube_cgal.off"));
  ASSERT_EQ(DetectMeshFormat(bytes), MeshFormat::kOff);
  const ParsedMesh parsed = ReadMeshWithStats(bytes, MeshFormat::kOff);
  EXPECT_EQ(parsed.mesh.vertices.size(), 8u);
  EXPECT_EQ(parsed.mesh.triangles.size(), 12u);
  EXPECT_EQ(parsed.stats.degenerate_triangles, 0u);
  EXPECT_NEAR(SurfaceArea(parsed.mesh), kCubeArea, kTol);
}

TEST(MeshTest, FansTheCgalQuadCube) {
  const std::string bytes = ReadFile(MAPFUSE_REQUIRE_DATA("meshes-box/cube_quad_cgal.off"));
  const ParsedMesh parsed = ReadMeshWithStats(bytes, *DetectMeshFormat(bytes));
  EXPECT_EQ(parsed.mesh.vertices.size(), 8u);
  EXPECT_EQ(parsed.stats.polygons, 6u);
  EXPECT_EQ(parsed.mesh.triangles.size(), 12u);
  EXPECT_NEAR(SurfaceArea(parsed.mesh), kCubeArea, kTol);
}

TEST(MeshTest, ReadsThePclBinaryPlyCube) {
  const std::string bytes = ReadFile(MAPFUSE_REQUIRE_DATA("meshes-box/cube_pcl.ply"));
  ASSERT_EQ(DetectMeshFormat(bytes), MeshFormat::kPly);
  const TriangleMesh mesh = ReadMesh(bytes, MeshFormat::kPly);
  // VCG writes each face's corners separately: 24 vertices, not welded.
  EXPECT_EQ(mesh.vertices.size(), 24u);
  EXPECT_EQ(mesh.triangles.size(), 12u);
  EXPECT_NEAR(SurfaceArea(mesh), kCubeArea, 1e-6);
  for (const Eigen::Vector3d& v : mesh.vertices) EXPECT_NEAR(v.cwiseAbs().maxCoeff(), 1.0, 1e-6);
}

// ---- formats ----

TEST(MeshTest, ObjFansPolygonsAndIgnoresNormals) {
  ASSERT_EQ(DetectMeshFormat(kObjSquare), MeshFormat::kObj);
  const TriangleMesh mesh = ReadMesh(kObjSquare, MeshFormat::kObj);
  EXPECT_EQ(mesh.vertices.size(), 4u);
  ASSERT_EQ(mesh.triangles.size(), 2u);
  EXPECT_EQ(mesh.triangles[1], (std::array<uint32_t, 3>{0, 2, 3}));
  EXPECT_NEAR(SurfaceArea(mesh), 1.0, kTol);
}

TEST(MeshTest, ObjNegativeIndicesCountBackFromTheLastVertex) {
  const TriangleMesh mesh = ReadMesh(kObjNegative, MeshFormat::kObj);
  ASSERT_EQ(mesh.triangles.size(), 1u);
  EXPECT_EQ(mesh.triangles[0], (std::array<uint32_t, 3>{0, 1, 2}));
}

TEST(MeshTest, OffFansNGons) {
  const ParsedMesh parsed = ReadMeshWithStats(kOffPentagon, MeshFormat::kOff);
  EXPECT_EQ(parsed.mesh.triangles.size(), 3u);
  EXPECT_NEAR(SurfaceArea(parsed.mesh), 2.0, kTol);  // shoelace
}

TEST(MeshTest, AsciiStl) {
  ASSERT_EQ(DetectMeshFormat(kAsciiStl), MeshFormat::kStl);
  const TriangleMesh mesh = ReadMesh(kAsciiStl, MeshFormat::kStl);
  EXPECT_EQ(mesh.triangles.size(), 1u);
  EXPECT_NEAR(SurfaceArea(mesh), 0.5, kTol);
}

TEST(MeshTest, BinaryStlEvenWithASolidHeader) {
  const std::string bytes =
      BinaryStl({{Eigen::Vector3f(0, 0, 0), Eigen::Vector3f(1, 0, 0), Eigen::Vector3f(0, 1, 0)},
                 {Eigen::Vector3f(0, 0, 1), Eigen::Vector3f(2, 0, 1), Eigen::Vector3f(0, 2, 1)}});
  ASSERT_EQ(DetectMeshFormat(bytes), MeshFormat::kStl);
  const TriangleMesh mesh = ReadMesh(bytes, MeshFormat::kStl);
  EXPECT_EQ(mesh.vertices.size(), 6u);
  EXPECT_EQ(mesh.triangles.size(), 2u);
  EXPECT_NEAR(SurfaceArea(mesh), 2.5, kTol);
}

TEST(MeshTest, AsciiPlySkipsExtraProperties) {
  const TriangleMesh mesh = ReadMesh(kAsciiPly, MeshFormat::kPly);
  EXPECT_EQ(mesh.vertices.size(), 4u);
  EXPECT_EQ(mesh.triangles.size(), 2u);
  EXPECT_NEAR(SurfaceArea(mesh), 1.0, kTol);
}

TEST(MeshTest, BinaryPlyFloatOrDoubleWithUcharOrIntCounts) {
  for (bool double_coords : {false, true}) {
    for (bool int_count : {false, true}) {
      const TriangleMesh mesh = ReadMesh(BinaryPly(double_coords, int_count), MeshFormat::kPly);
      ASSERT_EQ(mesh.triangles.size(), 1u);
      EXPECT_NEAR(SurfaceArea(mesh), 2.0, kTol);
    }
  }
}

TEST(MeshTest, DegenerateTrianglesAreDroppedAndCounted) {
  constexpr const char* kObj =
      "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 2 0 0\n"
      "f 1 2 3\n"
      "f 1 1 2\n"   // repeated vertex
      "f 1 2 4\n";  // collinear
  const ParsedMesh parsed = ReadMeshWithStats(kObj, MeshFormat::kObj);
  EXPECT_EQ(parsed.mesh.triangles.size(), 1u);
  EXPECT_EQ(parsed.stats.degenerate_triangles, 2u);
}

TEST(MeshTest, DetectsNothingInNoise) { EXPECT_FALSE(DetectMeshFormat("hello world\n").has_value()); }

// ---- transform and sampling ----

TEST(MeshTest, TransformedScalesThenMovesIntoTheMapFrame) {
  TriangleMesh mesh_model;
  mesh_model.vertices = {{1000, 0, 0}, {0, 1000, 0}, {0, 0, 1000}};
  mesh_model.triangles = {{0, 1, 2}};
  Eigen::Isometry3d T_map_model = Eigen::Isometry3d::Identity();
  T_map_model.rotate(Eigen::AngleAxisd(M_PI / 2, Eigen::Vector3d::UnitZ()));
  T_map_model.pretranslate(Eigen::Vector3d(1, 2, 3));
  const TriangleMesh mesh_map = Transformed(mesh_model, T_map_model, 0.001);  // millimetres
  EXPECT_EQ(mesh_map.triangles, mesh_model.triangles);
  EXPECT_TRUE(mesh_map.vertices[0].isApprox(Eigen::Vector3d(1, 3, 3), kTol));
  EXPECT_TRUE(mesh_map.vertices[1].isApprox(Eigen::Vector3d(0, 2, 3), kTol));
  EXPECT_TRUE(mesh_map.vertices[2].isApprox(Eigen::Vector3d(1, 2, 4), kTol));
}

TEST(MeshTest, SamplesReachEveryVoxelTheSurfaceCrosses) {
  // Off the voxel grid so that faces cut through voxels and edges leave thin slabs.
  const TriangleMesh cube = Cube(1.0, Eigen::Vector3d(0.0123, -0.0311, 0.0207));
  std::set<VoxelKey> sampled;
  for (const Eigen::Vector3f& p : SampleSurface(cube, kResolution / 2)) sampled.insert(KeyOf(p, kResolution));
  std::set<VoxelKey> crossed;  // a much denser sampling stands in for the exact surface
  for (const Eigen::Vector3f& p : SampleSurface(cube, kResolution / 20))
    crossed.insert(KeyOf(p, kResolution));
  size_t missing = 0;
  for (const VoxelKey& k : crossed) missing += sampled.count(k) == 0 ? 1 : 0;
  EXPECT_EQ(missing, 0u) << "of " << crossed.size();
  // No sample off the surface either.
  for (const VoxelKey& k : sampled) EXPECT_EQ(crossed.count(k), 1u);
}

TEST(MeshTest, SampleCountScalesWithAreaOverSpacingSquared) {
  const double count_1 = static_cast<double>(SampleSurface(Cube(1.0, Eigen::Vector3d::Zero()), 0.02).size());
  const double count_2 = static_cast<double>(SampleSurface(Cube(2.0, Eigen::Vector3d::Zero()), 0.02).size());
  const double count_half =
      static_cast<double>(SampleSurface(Cube(1.0, Eigen::Vector3d::Zero()), 0.01).size());
  // n^2 / 2 per triangle with n rounded up: within a few per cent of the square law.
  EXPECT_NEAR(count_2 / count_1, 4.0, 0.12);
  EXPECT_NEAR(count_half / count_1, 4.0, 0.12);
  // At least one sample per spacing^2 of surface: spacing-sized cells all get one.
  EXPECT_GE(count_1, kCubeArea / (0.02 * 0.02));
}

TEST(MeshTest, SamplingIsDeterministic) {
  const TriangleMesh cube = Cube(0.5, Eigen::Vector3d(0.1, 0.2, 0.3));
  EXPECT_EQ(SampleSurface(cube, 0.03), SampleSurface(cube, 0.03));
}

TEST(MeshTest, SampleCountPredictsTheSamplesWithoutMakingThem) {
  const TriangleMesh cube = Cube(0.5, Eigen::Vector3d(0.1, 0.2, 0.3));
  EXPECT_EQ(SampleCount(cube, 0.03), SampleSurface(cube, 0.03).size());
  // A kilometre-sized model at 2.5 cm: counted, not allocated.
  EXPECT_GT(SampleCount(Cube(1000.0, Eigen::Vector3d::Zero()), 0.025), size_t{1} << 32);
}

// ---- malformed input ----

TEST(MeshMalformedTest, EmptyInputIsInvalidInEveryFormat) {
  for (MeshFormat f : {MeshFormat::kStl, MeshFormat::kObj, MeshFormat::kOff, MeshFormat::kPly})
    ExpectInvalidMesh("", f);
}

TEST(MeshMalformedTest, ObjErrors) {
  ExpectInvalidMesh("v 0 0 0\nv 1 0 0\nv 0 1 0\n", MeshFormat::kObj);            // no faces
  ExpectInvalidMesh("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n", MeshFormat::kObj);   // index past the end
  ExpectInvalidMesh("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n", MeshFormat::kObj);   // zero index
  ExpectInvalidMesh("v 0 0 0\nv 1 0 0\nv 0 1 0\nf -4 1 2\n", MeshFormat::kObj);  // negative past the start
  ExpectInvalidMesh("v 0 0 nan\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", MeshFormat::kObj);
  ExpectInvalidMesh("v 0 0\nf 1 2 3\n", MeshFormat::kObj);
  ExpectInvalidMesh("v 0 0 0\nv 1 0 0\nf 1 2\n", MeshFormat::kObj);
  ExpectInvalidMesh("v 0 0 0\nv 0 0 0\nv 0 0 0\nf 1 2 3\n", MeshFormat::kObj);  // only degenerate
}

TEST(MeshMalformedTest, OffCountsMustFitTheBytes) {
  ExpectInvalidMesh("OFF\n1000000000 1 0\n0 0 0\n", MeshFormat::kOff);
  ExpectInvalidMesh("OFF\n3 1000000000 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n", MeshFormat::kOff);
  ExpectInvalidMesh("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 3\n", MeshFormat::kOff);
  ExpectInvalidMesh("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n99999 0 1 2\n", MeshFormat::kOff);
  ExpectInvalidMesh("OFF\n3 1 0\n0 0 0\n1 0 0\n", MeshFormat::kOff);
  ExpectInvalidMesh("OFF\n-3 1 0\n", MeshFormat::kOff);
  ExpectInvalidMesh("OFX\n3 1 0\n", MeshFormat::kOff);
}

TEST(MeshMalformedTest, StlErrors) {
  ExpectInvalidMesh("solid x\n facet normal 0 0 1\n outer loop\n vertex 0 0 0\n vertex 1 0 0\n",
                    MeshFormat::kStl);
  ExpectInvalidMesh("solid x\nendsolid x\n", MeshFormat::kStl);
  std::string truncated =
      BinaryStl({{Eigen::Vector3f(0, 0, 0), Eigen::Vector3f(1, 0, 0), Eigen::Vector3f(0, 1, 0)}});
  truncated[80] = 100;  // claims 100 facets: the size rule fails, and it is no ASCII STL either
  ExpectInvalidMesh(truncated, MeshFormat::kStl);
  std::string nan_stl =
      BinaryStl({{Eigen::Vector3f(NAN, 0, 0), Eigen::Vector3f(1, 0, 0), Eigen::Vector3f(0, 1, 0)}});
  ExpectInvalidMesh(nan_stl, MeshFormat::kStl);
}

TEST(MeshMalformedTest, PlyErrors) {
  const std::string good = BinaryPly(false, false);
  ExpectInvalidMesh(good.substr(0, good.size() - 3), MeshFormat::kPly);  // truncated body
  std::string huge = good;
  huge.replace(huge.find("vertex 3"), 8, "vertex 999999999");
  ExpectInvalidMesh(huge, MeshFormat::kPly);
  std::string bad_index = good;
  bad_index[bad_index.size() - 4] = 7;  // last index 7 of 3 vertices
  ExpectInvalidMesh(bad_index, MeshFormat::kPly);
  std::string big_endian = good;
  big_endian.replace(big_endian.find("binary_little_endian"), 20, "binary_big_endian");
  ExpectInvalidMesh(big_endian, MeshFormat::kPly);
  ExpectInvalidMesh("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nend_header\n0\n1\n2\n",
                    MeshFormat::kPly);
  ExpectInvalidMesh(
      "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
      "property float z\nend_header\n0 0 0\n",
      MeshFormat::kPly);  // a cloud, no faces
  ExpectInvalidMesh(
      "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
      "property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n"
      "0 0 0\n1 0 0\n0 1 0\n200 0 1 2\n",
      MeshFormat::kPly);  // list longer than the file
  ExpectInvalidMesh("ply\nformat ascii 1.0\nelement vertex 3\nproperty blob x\nend_header\n",
                    MeshFormat::kPly);
  ExpectInvalidMesh("ply\nformat ascii 1.0\n", MeshFormat::kPly);
}

// mesh_fuzz (UBSan): a float or ASCII index of 1e30 was cast to int64 before any range check (undefined
// behaviour, reported by UBSan).
TEST(MeshMalformedTest, PlyIndexBeyondInt64IsAnErrorNotAnOverflow) {
  std::string binary =
      "ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
      "property float z\nelement face 1\nproperty list uchar float vertex_indices\nend_header\n";
  for (const float v : {0.f, 0.f, 0.f, 1.f, 0.f, 0.f, 0.f, 1.f, 0.f})
    binary.append(reinterpret_cast<const char*>(&v), 4);
  binary.push_back(3);
  for (const float i : {0.f, 1.f, 1e30f}) binary.append(reinterpret_cast<const char*>(&i), 4);
  ExpectInvalidMesh(binary, MeshFormat::kPly);
  ExpectInvalidMesh(
      "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
      "element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 "
      "1e300\n",
      MeshFormat::kPly);
  ExpectInvalidMesh(
      "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
      "element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 "
      "-1e300\n",
      MeshFormat::kPly);
}

TEST(MeshMalformedTest, EveryTruncationOrCorruptionIsAnErrorNotACrash) {
  const std::vector<std::pair<std::string, MeshFormat>> inputs = {
      {kObjSquare, MeshFormat::kObj},
      {kOffPentagon, MeshFormat::kOff},
      {kAsciiStl, MeshFormat::kStl},
      {kAsciiPly, MeshFormat::kPly},
      {BinaryPly(true, true), MeshFormat::kPly},
      {BinaryStl({{Eigen::Vector3f(0, 0, 0), Eigen::Vector3f(1, 0, 0), Eigen::Vector3f(0, 1, 0)}}),
       MeshFormat::kStl}};
  for (const auto& [bytes, format] : inputs) {
    for (size_t n = 0; n <= bytes.size(); ++n) {
      try {
        (void)ReadMesh(std::string_view(bytes).substr(0, n), format);
      } catch (const Error& e) {
        EXPECT_EQ(e.reason(), "invalid_mesh");
      }
      for (const char c : {'\xff', '\0', '9', '-'}) {
        if (n == bytes.size()) break;
        std::string corrupt = bytes;
        corrupt[n] = c;
        try {
          (void)ReadMesh(corrupt, format);
        } catch (const Error& e) {
          EXPECT_EQ(e.reason(), "invalid_mesh");
        }
      }
    }
  }
}

TEST(MeshMalformedTest, NonPositiveSpacingIsRejected) {
  const TriangleMesh cube = Cube(1.0, Eigen::Vector3d::Zero());
  for (double spacing : {0.0, -1.0, std::nan("")}) {
    try {
      (void)SampleSurface(cube, spacing);
      ADD_FAILURE() << spacing;
    } catch (const Error& e) {
      EXPECT_EQ(e.reason(), "invalid_spacing");
    }
  }
}

}  // namespace
}  // namespace mapfuse::core
