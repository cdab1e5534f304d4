// Private: the 3D DDA of Amanatides & Woo (1987) as OctoMap's OcTreeBaseImpl::computeRayKeys computes
// it — the same floating-point operations in the same order, so the same keys — but visiting each key
// instead of storing it in OctoMap's fixed 100 000-key KeyRay (which a ray longer than 100 000 voxels
// overflows: stock only asserts). Used by fusion (free space along rays) and segment queries.
#pragma once

#include <octomap/OcTree.h>

#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <limits>

#include "tree.h"

namespace mapfuse::core::detail {

/// Upper bound of the keys TraceRay visits between two keys: the DDA takes one step per key
/// boundary crossed, so at most the L1 distance of the keys.
inline uint64_t RaySteps(const octomap::OcTreeKey& a, const octomap::OcTreeKey& b) {
  uint64_t steps = 0;
  for (int i = 0; i < 3; ++i) steps += static_cast<uint64_t>(std::abs(int{a[i]} - int{b[i]}));
  return steps;
}

/// Visits the keys computeRayKeys(origin, end) would store, in the same order: the origin's key
/// first, then every key crossed up to but excluding the end's key. Returns false when an end is
/// out of the tree's bounds (stock returns false; nothing is visited). Unlike stock, a step that
/// would leave the key range [0, 65535] ends the walk (stock wraps around there: an assert only).
template <class Visit>
bool TraceRay(const octomap::OcTree& tree, const octomap::point3d& origin, const octomap::point3d& end,
              Visit&& visit) {
  octomap::OcTreeKey key_origin, key_end;
  if (!KeyOf(tree, origin, key_origin) || !KeyOf(tree, end, key_end)) return false;
  if (key_origin == key_end) return true;
  visit(key_origin);
  octomap::point3d direction = (end - origin);
  const float length = static_cast<float>(direction.norm());
  direction /= length;
  const double resolution = tree.getResolution();
  int step[3];
  double t_max[3];
  double t_delta[3];
  octomap::OcTreeKey current = key_origin;
  for (unsigned i = 0; i < 3; ++i) {
    if (direction(i) > 0.0) {
      step[i] = 1;
    } else if (direction(i) < 0.0) {
      step[i] = -1;
    } else {
      step[i] = 0;
    }
    if (step[i] != 0) {
      double voxel_border = tree.keyToCoord(current[i]);
      voxel_border += static_cast<float>(step[i] * resolution * 0.5);
      t_max[i] = (voxel_border - origin(i)) / direction(i);
      t_delta[i] = resolution / std::fabs(direction(i));
    } else {
      t_max[i] = std::numeric_limits<double>::max();
      t_delta[i] = std::numeric_limits<double>::max();
    }
  }
  // Stock's loop with its state in registers (an array indexed by the chosen axis kept it in memory:
  // a store-to-load chain per step). Stock's axis choice; the minimum it compares with the length is
  // the chosen axis' t_max, so one choice per step serves both: the same comparisons, the same keys.
  double t0 = t_max[0], t1 = t_max[1], t2 = t_max[2];
  const double d0 = t_delta[0], d1 = t_delta[1], d2 = t_delta[2];
  const int s0 = step[0], s1 = step[1], s2 = step[2];
  int x = current[0], y = current[1], z = current[2];
  const int ex = key_end[0], ey = key_end[1], ez = key_end[2];
  const double max_t = length;  // stock compares its double distance with the float length
  auto argmin = [&] {
    if (t0 < t1) return t0 < t2 ? 0u : 2u;
    return t1 < t2 ? 1u : 2u;
  };
  unsigned dim = argmin();
  for (;;) {
    if (dim == 0) {
      x += s0;
      if (static_cast<unsigned>(x) > 0xFFFFu) break;
      t0 += d0;
    } else if (dim == 1) {
      y += s1;
      if (static_cast<unsigned>(y) > 0xFFFFu) break;
      t1 += d1;
    } else {
      z += s2;
      if (static_cast<unsigned>(z) > 0xFFFFu) break;
      t2 += d2;
    }
    if (x == ex && y == ey && z == ez) break;
    dim = argmin();
    if ((dim == 0 ? t0 : (dim == 1 ? t1 : t2)) > max_t) break;  // the distance from the origin
    visit(octomap::OcTreeKey(static_cast<octomap::key_type>(x), static_cast<octomap::key_type>(y),
                             static_cast<octomap::key_type>(z)));
  }
  return true;
}

}  // namespace mapfuse::core::detail
