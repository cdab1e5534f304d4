// Initial-guess mesh readers (core/mesh.h): STL (binary and ASCII), OBJ, OFF and PLY as
// POST /v1/maps/{id}/initial-guess runs them: format detection, ReadMeshWithStats, then the
// geometry the upload computes (area, sample count, sampling when small). Input: one selector byte
// (bits 0-1: the format; bit 2: detect it from the bytes instead), then the file.
#include <cmath>

#include "fuzz_util.h"
#include "mapfuse/core/mesh.h"

using namespace mapfuse;

namespace {
constexpr size_t kMaxSamples = 20000;  // sample only small results: the upload bounds this by its limit
}

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size < 1) return 0;
  const std::string_view bytes = fuzz::AsView(data + 1, size - 1);
  std::optional<core::MeshFormat> format = static_cast<core::MeshFormat>(data[0] & 3);
  if (data[0] & 4) format = core::DetectMeshFormat(bytes);
  if (!format) return 0;
  fuzz::ExpectCleanRejection([&] {
    const core::ParsedMesh parsed = core::ReadMeshWithStats(bytes, *format);
    const core::TriangleMesh& mesh = parsed.mesh;
    if (mesh.triangles.empty()) fuzz::Fail("accepted a mesh without triangles");
    for (const auto& v : mesh.vertices) {
      if (!v.allFinite()) fuzz::Fail("accepted a non-finite vertex");
    }
    for (const auto& t : mesh.triangles) {
      for (const uint32_t i : t) {
        if (i >= mesh.vertices.size()) fuzz::Fail("accepted a triangle index out of range");
      }
    }
    (void)core::SurfaceArea(mesh);
    const size_t count = core::SampleCount(mesh, 0.05);
    if (count <= kMaxSamples) {
      const core::Points3f samples = core::SampleSurface(mesh, 0.05);
      if (samples.size() != count) fuzz::Fail("SampleSurface and SampleCount disagree");
    }
  });
  return 0;
}
