// Read-only queries over the octree: points, rays (first occupied voxel), segments (wall crossings),
// leaves in a box and 2D projections.
#include <algorithm>
#include <cmath>
#include <limits>

#include "mapfuse/core/error.h"
#include "mapfuse/core/occupancy_map.h"
#include "tree.h"

namespace mapfuse::core {
namespace {

PointResult ResultOf(const octomap::OcTree& tree, const octomap::OcTreeNode* node) {
  if (node == nullptr) return {};
  return {tree.isNodeOccupied(node) ? VoxelState::kOccupied : VoxelState::kFree,
          static_cast<float>(node->getOccupancy())};
}

// Length of the part of segment [a, b] inside the axis-aligned box [lo, hi] (slab method).
double ClipLength(const Eigen::Vector3d& a, const Eigen::Vector3d& b, const Eigen::Vector3d& lo,
                  const Eigen::Vector3d& hi) {
  const Eigen::Vector3d d = b - a;
  double t0 = 0.0, t1 = 1.0;
  for (int i = 0; i < 3; ++i) {
    if (std::abs(d[i]) < 1e-15) {
      if (a[i] < lo[i] || a[i] > hi[i]) return 0.0;
      continue;
    }
    double ta = (lo[i] - a[i]) / d[i];
    double tb = (hi[i] - a[i]) / d[i];
    if (ta > tb) std::swap(ta, tb);
    t0 = std::max(t0, ta);
    t1 = std::min(t1, tb);
    if (t0 >= t1) return 0.0;
  }
  return (t1 - t0) * d.norm();
}

}  // namespace

PointResult OccupancyMap::QueryPoint(const Eigen::Vector3d& point_map) const {
  octomap::OcTreeKey key;
  if (!tree_->coordToKeyChecked(point_map.x(), point_map.y(), point_map.z(), key)) return {};
  return ResultOf(*tree_, tree_->search(key));
}

void OccupancyMap::QueryPoints(const float* xyz, size_t n, PointResult* out) const {
  // OcTree::search per point, without its per-level function calls: the same key computation
  // (coordToKeyChecked) and the same descent, on the raw children arrays.
  const octomap::OcTree& tree = *tree_;
  const detail::Node* root = tree_->root_node();
  const double factor = 1.0 / tree.getResolution();
  const float threshold = tree.getOccupancyThresLog();
  constexpr int kMaxKey = 1 << 16;
  // probability() costs an exp(); maps hold few distinct log-odds values, so remember the last.
  float last_log_odds = std::numeric_limits<float>::quiet_NaN();
  float last_probability = 0.5f;
  for (size_t i = 0; i < n; ++i, xyz += 3) {
    out[i] = {};
    if (root == nullptr) continue;
    int key[3];
    bool inside = true;
    for (int a = 0; a < 3; ++a) {
      key[a] = static_cast<int>(std::floor(factor * xyz[a])) + 32768;
      inside = inside && key[a] >= 0 && key[a] < kMaxKey;
    }
    if (!inside) continue;
    const detail::Node* node = root;
    for (int level = kTreeDepth - 1; level >= 0; --level) {
      auto* const* children = detail::Access::Children(node);
      if (children == nullptr) break;  // a pruned leaf covers the point
      const unsigned index = ((key[0] >> level) & 1) | (((key[1] >> level) & 1) << 1) | (((key[2] >> level) & 1) << 2);
      const auto* child = static_cast<const detail::Node*>(children[index]);
      if (child == nullptr) {
        node = detail::HasChildren(node) ? nullptr : node;
        break;
      }
      node = child;
    }
    if (node == nullptr) continue;
    const float l = node->getLogOdds();
    if (l != last_log_odds) {
      last_log_odds = l;
      last_probability = static_cast<float>(node->getOccupancy());
    }
    out[i] = {l >= threshold ? VoxelState::kOccupied : VoxelState::kFree, last_probability};
  }
}

RayResult OccupancyMap::CastRay(const RayQuery& q, bool ignore_unknown) const {
  RayResult r;
  const octomap::point3d origin(q.origin_map.x(), q.origin_map.y(), q.origin_map.z());
  const octomap::point3d direction(q.direction_map.x(), q.direction_map.y(), q.direction_map.z());
  octomap::point3d end;
  r.hit = tree_->castRay(origin, direction, end, ignore_unknown, q.max_range_m);
  r.point_map = Eigen::Vector3d(end.x(), end.y(), end.z());
  r.distance_m = (r.point_map - q.origin_map).norm();
  if (r.hit) {
    r.stopped_by = VoxelState::kOccupied;
  } else {
    const PointResult at_end = QueryPoint(r.point_map);
    r.stopped_by = at_end.state == VoxelState::kUnknown && !ignore_unknown ? VoxelState::kUnknown : VoxelState::kFree;
  }
  return r;
}

SegmentResult OccupancyMap::QuerySegment(const Eigen::Vector3d& from, const Eigen::Vector3d& to) const {
  SegmentResult r;
  r.length_m = (to - from).norm();
  const octomap::OcTree& tree = *tree_;
  octomap::OcTreeKey end_key;
  if (!tree.coordToKeyChecked(to.x(), to.y(), to.z(), end_key)) {
    ThrowInvalid("out_of_bounds", "segment end is outside the map's representable volume");
  }
  octomap::KeyRay ray;
  if (!tree.computeRayKeys(octomap::point3d(from.x(), from.y(), from.z()), octomap::point3d(to.x(), to.y(), to.z()),
                           ray)) {
    ThrowInvalid("out_of_bounds", "segment start is outside the map's representable volume");
  }
  std::vector<octomap::OcTreeKey> keys(ray.begin(), ray.end());
  keys.push_back(end_key);
  const double half = tree.getResolution() / 2.0;
  bool in_run = false;
  for (const auto& key : keys) {
    const PointResult p = ResultOf(tree, tree.search(key));
    switch (p.state) {
      case VoxelState::kOccupied: {
        ++r.occupied;
        if (!in_run) ++r.occupied_runs;
        in_run = true;
        const octomap::point3d c = tree.keyToCoord(key);
        const Eigen::Vector3d center(c.x(), c.y(), c.z());
        r.occupied_length_m += ClipLength(from, to, center.array() - half, center.array() + half);
        continue;
      }
      case VoxelState::kFree:
        ++r.free;
        break;
      case VoxelState::kUnknown:
        ++r.unknown;
        break;
    }
    in_run = false;
  }
  return r;
}

bool OccupancyMap::LeavesInBox(const Box3d& box, std::optional<VoxelState> state, size_t limit,
                               std::vector<LeafInfo>& out) const {
  const octomap::OcTree& tree = *tree_;
  if (tree.getRoot() == nullptr) return true;
  octomap::OcTreeKey lo, hi;
  // Clamp the box to the representable volume.
  const double bound = tree.getResolution() * 32767.0;
  auto clamp = [&](double v) { return std::clamp(v, -bound, bound); };
  if (!tree.coordToKeyChecked(clamp(box.min.x()), clamp(box.min.y()), clamp(box.min.z()), lo) ||
      !tree.coordToKeyChecked(clamp(box.max.x()), clamp(box.max.y()), clamp(box.max.z()), hi)) {
    return true;
  }
  for (auto it = tree.begin_leafs_bbx(lo, hi), end = tree.end_leafs_bbx(); it != end; ++it) {
    const VoxelState s = tree.isNodeOccupied(*it) ? VoxelState::kOccupied : VoxelState::kFree;
    if (state && *state != s) continue;
    if (out.size() >= limit) return false;
    const octomap::point3d c = it.getCoordinate();
    out.push_back({Eigen::Vector3d(c.x(), c.y(), c.z()), it.getSize(), it->getLogOdds(),
                   static_cast<uint8_t>(it.getDepth())});
  }
  return true;
}

Grid2d OccupancyMap::ProjectToGrid(double z_min, double z_max) const {
  Grid2d grid;
  const octomap::OcTree& tree = *tree_;
  grid.resolution_m = tree.getResolution();
  if (tree.getRoot() == nullptr) return grid;
  double x0, y0, z0, x1, y1, z1;
  tree.getMetricMin(x0, y0, z0);
  tree.getMetricMax(x1, y1, z1);
  octomap::OcTreeKey kmin = tree.coordToKey(x0 + grid.resolution_m / 2, y0 + grid.resolution_m / 2, 0.0);
  octomap::OcTreeKey kmax = tree.coordToKey(x1 - grid.resolution_m / 2, y1 - grid.resolution_m / 2, 0.0);
  grid.width = static_cast<uint32_t>(kmax[0] - kmin[0] + 1);
  grid.height = static_cast<uint32_t>(kmax[1] - kmin[1] + 1);
  grid.origin_m = Eigen::Vector2d(tree.keyToCoord(kmin[0]) - grid.resolution_m / 2,
                                  tree.keyToCoord(kmin[1]) - grid.resolution_m / 2);
  grid.cells.assign(static_cast<size_t>(grid.width) * grid.height, -1);
  for (auto it = tree.begin_leafs(), end = tree.end_leafs(); it != end; ++it) {
    const double size = it.getSize();
    const double cz = it.getZ();
    if (cz + size / 2 <= z_min || cz - size / 2 > z_max) continue;
    const int8_t value = tree.isNodeOccupied(*it) ? 100 : 0;
    // A pruned leaf covers 2^(16-depth) cells per axis.
    const int span = 1 << (tree.getTreeDepth() - it.getDepth());
    const octomap::OcTreeKey key = it.getIndexKey();  // lowest corner key of the leaf
    for (int dy = 0; dy < span; ++dy) {
      const long row = static_cast<long>(key[1]) + dy - kmin[1];
      if (row < 0 || row >= static_cast<long>(grid.height)) continue;
      for (int dx = 0; dx < span; ++dx) {
        const long col = static_cast<long>(key[0]) + dx - kmin[0];
        if (col < 0 || col >= static_cast<long>(grid.width)) continue;
        int8_t& cell = grid.cells[static_cast<size_t>(row) * grid.width + static_cast<size_t>(col)];
        if (value > cell) cell = value;
      }
    }
  }
  return grid;
}

}  // namespace mapfuse::core
