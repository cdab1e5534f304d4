// Enclosed voxels by ray parity, decided exactly. Vertex x and y are snapped to an integer lattice of
// 2^20 steps per voxel edge, on which every column centre is a lattice point, so the 2D orientation
// tests that decide whether a column's vertical line crosses a triangle are exact (128-bit products).
// Ties (the line through an edge or a vertex of the projection) are broken by the symbolic
// perturbation p + (eps, eps^2), i.e. the rasteriser's "top-left" fill rule: every point of the plane
// is then covered by exactly one of the triangles that tile a region around it, so a closed surface
// is crossed an even number of times whatever its triangulation, shared or duplicated vertices and
// vertical faces (zero projected area, never crossed). See Edelsbrunner & Muecke, "Simulation of
// Simplicity" (1990) for the perturbation argument.
#include "mapfuse/core/mesh_volume.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <string>
#include <vector>

#include "mapfuse/core/error.h"

namespace mapfuse::core {
namespace {

using Int128 = __int128;

constexpr int64_t kSteps = int64_t{1} << 20;  ///< lattice steps per voxel edge
constexpr int64_t kHalf = kSteps / 2;         ///< column centres sit at ix * kSteps + kHalf
/// |coordinate| / resolution (x, y and z) must stay below this: lattice differences fit in int64 and
/// voxel indices along z in int64.
constexpr double kMaxCells = 1099511627776.0;  // 2^40
/// Column tests allowed per voxel the caller accepts: bounds the work a mesh of many large, stacked
/// triangles could cause before it produced a single voxel.
constexpr double kWorkPerVoxel = 8.0;

[[noreturn]] void TooLarge(const std::string& message) { ThrowInvalid("initial_guess_too_large", message); }

int64_t FloorDiv(int64_t a, int64_t b) { return a / b - ((a % b != 0) && ((a < 0) != (b < 0))); }
int64_t CeilDiv(int64_t a, int64_t b) { return -FloorDiv(-a, b); }

struct Vertex2 {
  int64_t x = 0, y = 0;
};

/// Twice the signed area of (u, v, p): > 0 when p is left of u -> v.
Int128 Orient(const Vertex2& u, const Vertex2& v, const Vertex2& p) {
  return static_cast<Int128>(v.x - u.x) * (p.y - u.y) - static_cast<Int128>(v.y - u.y) * (p.x - u.x);
}

/// Whether a point exactly on edge u -> v of a counter-clockwise triangle belongs to it: the sign of
/// the orientation after moving the point by (eps, eps^2). Opposite edge directions get opposite
/// answers, so an edge shared by two triangles on either side of it is owned by exactly one.
bool OwnsEdge(const Vertex2& u, const Vertex2& v) {
  const int64_t dx = v.x - u.x;
  const int64_t dy = v.y - u.y;
  return dy < 0 || (dy == 0 && dx > 0);
}

bool Covers(Int128 e, const Vertex2& u, const Vertex2& v) { return e > 0 || (e == 0 && OwnsEdge(u, v)); }

/// Column index range [lo, hi] whose centres lie in the lattice interval [min, max].
struct Range {
  int64_t lo = 0, hi = -1;
  [[nodiscard]] int64_t size() const { return hi >= lo ? hi - lo + 1 : 0; }
};

Range Columns(int64_t min, int64_t max) {
  return {CeilDiv(min - kHalf, kSteps), FloorDiv(max - kHalf, kSteps)};
}

struct Crossing {
  uint64_t column = 0;
  double z = 0.0;
  bool operator<(const Crossing& o) const { return column != o.column ? column < o.column : z < o.z; }
};

/// Voxel index range [lo, hi) whose centres (k + 0.5) res lie in [z_in, z_out).
std::pair<int64_t, int64_t> Span(double z_in, double z_out, double res) {
  return {static_cast<int64_t>(std::ceil(z_in / res - 0.5)),
          static_cast<int64_t>(std::ceil(z_out / res - 0.5))};
}

}  // namespace

EnclosedVoxels VoxelsInside(const TriangleMesh& mesh_map, double resolution_m, size_t max_voxels) {
  if (!(resolution_m > 0.0) || !std::isfinite(resolution_m))
    ThrowInvalid("invalid_resolution", "resolution must be > 0 and finite");
  const double res = resolution_m;
  EnclosedVoxels out;
  if (mesh_map.triangles.empty()) return out;

  // Snap x and y to the lattice; z stays as given (it only places crossings along a column).
  std::vector<Vertex2> lattice;
  lattice.reserve(mesh_map.vertices.size());
  for (const Eigen::Vector3d& v : mesh_map.vertices) {
    if (!v.allFinite()) ThrowInvalid("invalid_mesh", "non-finite vertex coordinate");
    if (v.cwiseAbs().maxCoeff() / res >= kMaxCells) TooLarge("mesh coordinates too far from the origin");
    lattice.push_back({std::llround(v.x() / res * kSteps), std::llround(v.y() / res * kSteps)});
  }
  Vertex2 lo{std::numeric_limits<int64_t>::max(), std::numeric_limits<int64_t>::max()};
  Vertex2 hi{std::numeric_limits<int64_t>::min(), std::numeric_limits<int64_t>::min()};
  for (const auto& t : mesh_map.triangles) {
    for (const uint32_t i : t) {
      if (i >= lattice.size()) ThrowInvalid("invalid_mesh", "vertex index out of range");
      lo = {std::min(lo.x, lattice[i].x), std::min(lo.y, lattice[i].y)};
      hi = {std::max(hi.x, lattice[i].x), std::max(hi.y, lattice[i].y)};
    }
  }
  const Range grid_x = Columns(lo.x, hi.x);
  const Range grid_y = Columns(lo.y, hi.y);
  const double max_voxels_d = static_cast<double>(max_voxels);
  if (static_cast<double>(grid_x.size()) * static_cast<double>(grid_y.size()) > max_voxels_d)
    TooLarge("the mesh spans more grid columns than the voxel limit");

  // Work guard first: the column tests every triangle's bounding box asks for.
  double work = 0.0;
  for (const auto& t : mesh_map.triangles) {
    const Vertex2 &a = lattice[t[0]], &b = lattice[t[1]], &c = lattice[t[2]];
    const Range rx = Columns(std::min({a.x, b.x, c.x}), std::max({a.x, b.x, c.x}));
    const Range ry = Columns(std::min({a.y, b.y, c.y}), std::max({a.y, b.y, c.y}));
    work += static_cast<double>(rx.size()) * static_cast<double>(ry.size());
  }
  if (work > kWorkPerVoxel * max_voxels_d) TooLarge("the mesh's triangles cover too many grid columns");

  std::vector<Crossing> crossings;
  for (const auto& t : mesh_map.triangles) {
    uint32_t ia = t[0], ib = t[1], ic = t[2];
    Int128 area2 = Orient(lattice[ia], lattice[ib], lattice[ic]);
    if (area2 == 0) continue;  // vertical (or degenerate once projected): never crossed
    if (area2 < 0) {
      std::swap(ib, ic);
      area2 = -area2;
    }
    const Vertex2 &a = lattice[ia], &b = lattice[ib], &c = lattice[ic];
    const double za = mesh_map.vertices[ia].z(), zb = mesh_map.vertices[ib].z(),
                 zc = mesh_map.vertices[ic].z();
    const double inv_area2 = 1.0 / static_cast<double>(area2);
    const Range rx = Columns(std::min({a.x, b.x, c.x}), std::max({a.x, b.x, c.x}));
    const Range ry = Columns(std::min({a.y, b.y, c.y}), std::max({a.y, b.y, c.y}));
    for (int64_t iy = ry.lo; iy <= ry.hi; ++iy) {
      for (int64_t ix = rx.lo; ix <= rx.hi; ++ix) {
        const Vertex2 p{ix * kSteps + kHalf, iy * kSteps + kHalf};
        const Int128 wa = Orient(b, c, p);
        const Int128 wb = Orient(c, a, p);
        const Int128 wc = Orient(a, b, p);
        if (!Covers(wa, b, c) || !Covers(wb, c, a) || !Covers(wc, a, b)) continue;
        // Barycentric weights are exact; the plane's height at the centre follows from them.
        const double z =
            (static_cast<double>(wa) * za + static_cast<double>(wb) * zb + static_cast<double>(wc) * zc) *
            inv_area2;
        const auto column = static_cast<uint64_t>((iy - grid_y.lo) * grid_x.size() + (ix - grid_x.lo));
        crossings.push_back({column, z});
      }
    }
  }
  std::sort(crossings.begin(), crossings.end());

  // Count before allocating: the enclosed volume, not the bounding box, decides the limit.
  double total = 0.0;
  for (size_t i = 0; i < crossings.size();) {
    size_t j = i;
    while (j < crossings.size() && crossings[j].column == crossings[i].column) ++j;
    if ((j - i) % 2 == 1) {
      ++out.open_columns;
    } else {
      for (size_t k = i; k < j; k += 2) {
        const auto [k_lo, k_hi] = Span(crossings[k].z, crossings[k + 1].z, res);
        total += static_cast<double>(std::max<int64_t>(0, k_hi - k_lo));
      }
    }
    i = j;
  }
  if (total > max_voxels_d)
    TooLarge("the mesh encloses " + std::to_string(static_cast<uint64_t>(total)) +
             " voxels, more than the limit of " + std::to_string(max_voxels));

  out.centres.reserve(static_cast<size_t>(total));
  for (size_t i = 0; i < crossings.size();) {
    size_t j = i;
    while (j < crossings.size() && crossings[j].column == crossings[i].column) ++j;
    if ((j - i) % 2 == 0) {
      const auto column = static_cast<int64_t>(crossings[i].column);
      const double x = (static_cast<double>(grid_x.lo + column % grid_x.size()) + 0.5) * res;
      const double y = (static_cast<double>(grid_y.lo + column / grid_x.size()) + 0.5) * res;
      for (size_t k = i; k < j; k += 2) {
        const auto [k_lo, k_hi] = Span(crossings[k].z, crossings[k + 1].z, res);
        for (int64_t kz = k_lo; kz < k_hi; ++kz)
          out.centres.emplace_back(static_cast<float>(x), static_cast<float>(y),
                                   static_cast<float>((static_cast<double>(kz) + 0.5) * res));
      }
    }
    i = j;
  }
  return out;
}

}  // namespace mapfuse::core
