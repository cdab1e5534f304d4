// Read-only queries over the octree: points, rays (first occupied voxel), segments (wall crossings),
// leaves in a box and 2D projections.
#include <algorithm>
#include <cmath>
#include <limits>
#include <string>

#include "mapfuse/core/error.h"
#include "mapfuse/core/occupancy_map.h"
#include "ray_walk.h"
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
  if (!detail::KeyOf(*tree_, point_map.x(), point_map.y(), point_map.z(), key)) return {};
  return ResultOf(*tree_, tree_->search(key));
}

void OccupancyMap::QueryPoints(const float* xyz, size_t n, PointResult* out) const {
  // OcTree::search per point, without its per-level function calls: the same key computation
  // (coordToKeyChecked) and the same descent, on the raw children arrays.
  const octomap::OcTree& tree = *tree_;
  const detail::Node* root = tree_->root_node();
  const double factor = 1.0 / tree.getResolution();
  const float threshold = tree.getOccupancyThresLog();
  // probability() costs an exp(); maps hold few distinct log-odds values, so remember the last.
  float last_log_odds = std::numeric_limits<float>::quiet_NaN();
  float last_probability = 0.5f;
  for (size_t i = 0; i < n; ++i, xyz += 3) {
    out[i] = {};
    if (root == nullptr) continue;
    int key[3];
    bool inside = true;
    for (int a = 0; a < 3; ++a) {
      // The range is checked on the double: converting a far coordinate to int is undefined.
      const double scaled = std::floor(factor * xyz[a]);
      inside = inside && scaled >= -32768.0 && scaled < 32768.0;
      key[a] = inside ? static_cast<int>(scaled) + 32768 : 0;
    }
    if (!inside) continue;
    const detail::Node* node = root;
    for (int level = kTreeDepth - 1; level >= 0; --level) {
      auto* const* children = detail::Access::Children(node);
      if (children == nullptr) break;  // a pruned leaf covers the point
      const unsigned index =
          ((key[0] >> level) & 1) | (((key[1] >> level) & 1) << 1) | (((key[2] >> level) & 1) << 2);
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

// OccupancyOcTreeBase::castRay, step for step (the same DDA and stopping rules, so the same end
// voxel), without its stderr warnings: a request could otherwise print one line per ray at the
// volume's edge. No key is stored; the walk ends at max range or at the edge of the key range.
bool OccupancyMap::Tree::CastRayQuiet(const octomap::point3d& origin, const octomap::point3d& direction_in,
                                      octomap::point3d& end, bool ignore_unknown, double max_range) const {
  octomap::OcTreeKey current;
  if (!detail::KeyOf(*this, origin, current)) return false;
  if (const octomap::OcTreeNode* start = search(current)) {
    if (isNodeOccupied(start)) {
      end = keyToCoord(current);
      return true;
    }
  } else if (!ignore_unknown) {
    end = keyToCoord(current);
    return false;
  }
  const octomap::point3d direction = direction_in.normalized();
  const bool max_range_set = max_range > 0.0;
  int step[3];
  double t_max[3];
  double t_delta[3];
  for (unsigned i = 0; i < 3; ++i) {
    if (direction(i) > 0.0) {
      step[i] = 1;
    } else if (direction(i) < 0.0) {
      step[i] = -1;
    } else {
      step[i] = 0;
    }
    if (step[i] != 0) {
      double voxel_border = keyToCoord(current[i]);
      voxel_border += double(step[i] * resolution * 0.5);
      t_max[i] = (voxel_border - origin(i)) / direction(i);
      t_delta[i] = resolution / std::fabs(direction(i));
    } else {
      t_max[i] = std::numeric_limits<double>::max();
      t_delta[i] = std::numeric_limits<double>::max();
    }
  }
  if (step[0] == 0 && step[1] == 0 && step[2] == 0) return false;
  const double max_range_sq = max_range * max_range;
  for (;;) {
    unsigned dim;
    if (t_max[0] < t_max[1]) {
      dim = t_max[0] < t_max[2] ? 0 : 2;
    } else {
      dim = t_max[1] < t_max[2] ? 1 : 2;
    }
    if ((step[dim] < 0 && current[dim] == 0) || (step[dim] > 0 && current[dim] == 2 * tree_max_val - 1)) {
      end = keyToCoord(current);  // the edge of the key range
      return false;
    }
    current[dim] = static_cast<octomap::key_type>(current[dim] + step[dim]);
    t_max[dim] += t_delta[dim];
    end = keyToCoord(current);
    if (max_range_set) {
      double dist_sq = 0.0;
      for (unsigned j = 0; j < 3; ++j) dist_sq += (end(j) - origin(j)) * (end(j) - origin(j));
      if (dist_sq > max_range_sq) return false;
    }
    if (const octomap::OcTreeNode* node = search(current)) {
      if (isNodeOccupied(node)) return true;
    } else if (!ignore_unknown) {
      return false;
    }
  }
}

RayResult OccupancyMap::CastRay(const RayQuery& q, bool ignore_unknown) const {
  RayResult r;
  const octomap::point3d origin(q.origin_map.x(), q.origin_map.y(), q.origin_map.z());
  const octomap::point3d direction(q.direction_map.x(), q.direction_map.y(), q.direction_map.z());
  octomap::point3d end;
  r.hit = tree_->CastRayQuiet(origin, direction, end, ignore_unknown, q.max_range_m);
  r.point_map = Eigen::Vector3d(end.x(), end.y(), end.z());
  r.distance_m = (r.point_map - q.origin_map).norm();
  if (r.hit) {
    r.stopped_by = VoxelState::kOccupied;
  } else {
    const PointResult at_end = QueryPoint(r.point_map);
    r.stopped_by =
        at_end.state == VoxelState::kUnknown && !ignore_unknown ? VoxelState::kUnknown : VoxelState::kFree;
  }
  return r;
}

SegmentResult OccupancyMap::QuerySegment(const Eigen::Vector3d& from, const Eigen::Vector3d& to) const {
  SegmentResult r;
  r.length_m = (to - from).norm();
  const octomap::OcTree& tree = *tree_;
  octomap::OcTreeKey end_key;
  if (!detail::KeyOf(tree, to.x(), to.y(), to.z(), end_key)) {
    ThrowInvalid("out_of_bounds", "segment end is outside the map's representable volume");
  }
  const double half = tree.getResolution() / 2.0;
  bool in_run = false;
  auto visit = [&](const octomap::OcTreeKey& key) {
    const PointResult p = ResultOf(tree, tree.search(key));
    switch (p.state) {
      case VoxelState::kOccupied: {
        ++r.occupied;
        if (!in_run) ++r.occupied_runs;
        in_run = true;
        const octomap::point3d c = tree.keyToCoord(key);
        const Eigen::Vector3d center(c.x(), c.y(), c.z());
        r.occupied_length_m += ClipLength(from, to, center.array() - half, center.array() + half);
        return;
      }
      case VoxelState::kFree:
        ++r.free;
        break;
      case VoxelState::kUnknown:
        ++r.unknown;
        break;
    }
    in_run = false;
  };
  // The keys of computeRayKeys(from, to), then the end's key; visited, never stored (a stored
  // KeyRay holds 100 000 keys and a segment across the map crosses up to 196 605).
  if (!detail::TraceRay(tree, octomap::point3d(from.x(), from.y(), from.z()),
                        octomap::point3d(to.x(), to.y(), to.z()), visit)) {
    ThrowInvalid("out_of_bounds", "segment start is outside the map's representable volume");
  }
  visit(end_key);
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
  if (!detail::KeyOf(tree, clamp(box.min.x()), clamp(box.min.y()), clamp(box.min.z()), lo) ||
      !detail::KeyOf(tree, clamp(box.max.x()), clamp(box.max.y()), clamp(box.max.z()), hi)) {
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

Grid2d OccupancyMap::ProjectToGrid(double z_min, double z_max, uint64_t max_cells, bool percent) const {
  Grid2d grid;
  const octomap::OcTree& tree = *tree_;
  grid.resolution_m = tree.getResolution();
  if (tree.getRoot() == nullptr) return grid;
  double x0, y0, z0, x1, y1, z1;
  tree.getMetricMin(x0, y0, z0);
  tree.getMetricMax(x1, y1, z1);
  const octomap::OcTreeKey kmin =
      tree.coordToKey(x0 + grid.resolution_m / 2, y0 + grid.resolution_m / 2, 0.0);
  const octomap::OcTreeKey kmax =
      tree.coordToKey(x1 - grid.resolution_m / 2, y1 - grid.resolution_m / 2, 0.0);
  // The exact cell count, from the keys, before anything is allocated (a pruned leaf or two far
  // apart points make a huge extent out of a tiny map).
  const uint64_t width = kmax[0] >= kmin[0] ? uint64_t{kmax[0]} - kmin[0] + 1 : 0;
  const uint64_t height = kmax[1] >= kmin[1] ? uint64_t{kmax[1]} - kmin[1] + 1 : 0;
  if (width * height > max_cells) {
    throw Error(ErrorCode::kPayloadTooLarge, "grid_too_large",
                "the grid would have " + std::to_string(width) + " x " + std::to_string(height) + " = " +
                    std::to_string(width * height) + " cells; the limit is " + std::to_string(max_cells) +
                    " (the map's known extent at its resolution)");
  }
  grid.width = static_cast<uint32_t>(width);
  grid.height = static_cast<uint32_t>(height);
  grid.origin_m = Eigen::Vector2d(tree.keyToCoord(kmin[0]) - grid.resolution_m / 2,
                                  tree.keyToCoord(kmin[1]) - grid.resolution_m / 2);
  grid.cells.assign(static_cast<size_t>(width * height), -1);
  for (auto it = tree.begin_leafs(), end = tree.end_leafs(); it != end; ++it) {
    const double size = it.getSize();
    const double cz = it.getZ();
    if (cz + size / 2 <= z_min || cz - size / 2 > z_max) continue;
    // The column's maximum either way: occupied wins, as the most occupied leaf's probability does.
    const int8_t value = percent ? static_cast<int8_t>(std::lround(100.0 * it->getOccupancy()))
                                 : (tree.isNodeOccupied(*it) ? 100 : 0);
    // A pruned leaf covers 2^(16-depth) cells per axis: visit only those inside the grid.
    const long span = 1L << (tree.getTreeDepth() - it.getDepth());
    const octomap::OcTreeKey key = it.getIndexKey();  // lowest corner key of the leaf
    const long col0 = std::max(0L, static_cast<long>(key[0]) - kmin[0]);
    const long col1 = std::min(static_cast<long>(width), static_cast<long>(key[0]) + span - kmin[0]);
    const long row0 = std::max(0L, static_cast<long>(key[1]) - kmin[1]);
    const long row1 = std::min(static_cast<long>(height), static_cast<long>(key[1]) + span - kmin[1]);
    for (long row = row0; row < row1; ++row) {
      int8_t* line = grid.cells.data() + static_cast<size_t>(row) * width;
      for (long col = col0; col < col1; ++col) {
        if (value > line[col]) line[col] = value;
      }
    }
  }
  return grid;
}

}  // namespace mapfuse::core
