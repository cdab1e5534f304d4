// Private: the OcTree subclass behind OccupancyMap and raw node access for the batch algorithms.
#pragma once

#include <octomap/OcTree.h>

#include <cmath>
#include <cstdint>

#include "mapfuse/core/change_set.h"
#include "mapfuse/core/occupancy_map.h"

namespace mapfuse::core::detail {
struct NodeAccessTag {};
}  // namespace mapfuse::core::detail

namespace octomap {
// OcTreeDataNode befriends every OcTreeBaseImpl specialisation; this one only exposes the children
// array so that batch updates can create, prune and free nodes without OctoMap's per-key descent
// (and without OctoMap's deleteNodeChild, which leaks the child's children array).
template <>
class OcTreeBaseImpl<mapfuse::core::detail::NodeAccessTag, mapfuse::core::detail::NodeAccessTag> {
 public:
  static AbstractOcTreeNode**& Children(OcTreeDataNode<float>* node) { return node->children; }
  static AbstractOcTreeNode* const* Children(const OcTreeDataNode<float>* node) { return node->children; }
};
}  // namespace octomap

namespace mapfuse::core::detail {

using Node = octomap::OcTreeNode;
using Access = octomap::OcTreeBaseImpl<NodeAccessTag, NodeAccessTag>;

inline Node* ChildOf(Node* node, unsigned i) {
  auto** c = Access::Children(node);
  return c ? static_cast<Node*>(c[i]) : nullptr;
}
inline const Node* ChildOf(const Node* node, unsigned i) {
  auto* const* c = Access::Children(node);
  return c ? static_cast<const Node*>(c[i]) : nullptr;
}
inline bool HasChildren(const Node* node) {
  auto* const* c = Access::Children(node);
  if (c == nullptr) return false;
  for (unsigned i = 0; i < 8; ++i)
    if (c[i] != nullptr) return true;
  return false;
}

/// Morton bits of child `index` of a node at `depth` (0 = root).
inline uint64_t ChildMorton(uint64_t parent_morton, int depth, unsigned index) {
  return parent_morton | (uint64_t{index} << (3 * (kTreeDepth - 1 - depth)));
}
/// Child index of `morton` below a node at `depth`.
inline unsigned ChildIndex(uint64_t morton, int depth) {
  return static_cast<unsigned>((morton >> (3 * (kTreeDepth - 1 - depth))) & 7u);
}

/// The OcTree with access to its root and size bookkeeping.
class Tree : public octomap::OcTree {
 public:
  explicit Tree(double resolution) : octomap::OcTree(resolution) {}
  Tree(const Tree& other) : octomap::OcTree(other) {}
  /// Deep copy of a tree read by liboctomap.
  explicit Tree(const octomap::OcTree& other) : octomap::OcTree(other) {}

  Node* root_node() { return root; }
  const Node* root_node() const { return root; }
  void set_root(Node* node) { root = node; }
  void AddToSize(long delta) {
    tree_size = static_cast<size_t>(static_cast<long>(tree_size) + delta);
    size_changed = true;
  }

  /// Creates child `i` (log-odds 0) of `node`.
  Node* NewChild(Node* node, unsigned i) {
    auto*& c = Access::Children(node);
    if (c == nullptr) {
      c = new octomap::AbstractOcTreeNode*[8];
      for (unsigned k = 0; k < 8; ++k) c[k] = nullptr;
    }
    Node* child = new Node();
    c[i] = child;
    AddToSize(1);
    return child;
  }
  /// Frees `node`'s whole subtree below it (the node stays, as a leaf).
  void FreeChildren(Node* node) {
    auto*& c = Access::Children(node);
    if (c == nullptr) return;
    for (unsigned k = 0; k < 8; ++k) {
      if (c[k] != nullptr) {
        auto* child = static_cast<Node*>(c[k]);
        FreeChildren(child);
        delete child;
        AddToSize(-1);
      }
    }
    delete[] c;
    c = nullptr;
  }
  /// Frees child `i` of `node` with its subtree; frees the array when it becomes empty.
  void FreeChild(Node* node, unsigned i) {
    auto*& c = Access::Children(node);
    auto* child = static_cast<Node*>(c[i]);
    FreeChildren(child);
    delete child;
    AddToSize(-1);
    c[i] = nullptr;
    if (!HasChildren(node)) {
      delete[] c;
      c = nullptr;
    }
  }
  /// Frees the root with everything.
  void FreeRoot() {
    if (root == nullptr) return;
    FreeChildren(root);
    delete root;
    root = nullptr;
    AddToSize(-1);
  }
  /// OctoMap's getMaxChildLogOdds (max over existing children).
  static float MaxChildLogOdds(const Node* node) {
    float max = -std::numeric_limits<float>::max();
    for (unsigned k = 0; k < 8; ++k) {
      const Node* child = ChildOf(node, k);
      if (child != nullptr && child->getLogOdds() > max) max = child->getLogOdds();
    }
    return max;
  }
  /// OctoMap's isNodeCollapsible.
  static bool Collapsible(const Node* node) {
    const Node* first = ChildOf(node, 0);
    if (first == nullptr || HasChildren(first)) return false;
    for (unsigned k = 1; k < 8; ++k) {
      const Node* child = ChildOf(node, k);
      if (child == nullptr || HasChildren(child) || !(*child == *first)) return false;
    }
    return true;
  }
  /// OctoMap's pruneNode: collapses 8 equal leaf children into `node`.
  bool Prune(Node* node) {
    if (!Collapsible(node)) return false;
    node->copyData(*ChildOf(node, 0));
    FreeChildren(node);
    return true;
  }
};

/// OcTree::coordToKeyChecked without its undefined behaviour: stock converts resolution_factor * x
/// to int before it checks the range (UB for a coordinate beyond 2^31 voxels, or NaN: a scan origin of
/// 1e12 m). The same key for every coordinate stock handles: floor(factor * x) with factor =
/// 1 / resolution in double, as stock; the floor by truncation and a correction (no libm call:
/// fusion computes a key per raw point).
inline bool KeyOfScaled(double scaled, octomap::key_type& key) {
  if (!(scaled >= -32768.0 && scaled < 32768.0)) return false;
  int i = static_cast<int>(scaled);  // towards zero; in range, so defined
  if (static_cast<double>(i) > scaled) --i;
  key = static_cast<octomap::key_type>(i + 32768);
  return true;
}
inline bool KeyOf(const octomap::OcTree& tree, double coordinate, octomap::key_type& key) {
  return KeyOfScaled((1.0 / tree.getResolution()) * coordinate, key);
}
inline bool KeyOf(const octomap::OcTree& tree, double x, double y, double z, octomap::OcTreeKey& key) {
  return KeyOf(tree, x, key[0]) && KeyOf(tree, y, key[1]) && KeyOf(tree, z, key[2]);
}
inline bool KeyOf(const octomap::OcTree& tree, const octomap::point3d& p, octomap::OcTreeKey& key) {
  return KeyOf(tree, p.x(), p.y(), p.z(), key);
}

inline LeafState StateOf(const Node* node) {
  if (node == nullptr || HasChildren(node)) return {};
  return {true, node->getLogOdds()};
}

}  // namespace mapfuse::core::detail

namespace mapfuse::core {
class OccupancyMap::Tree : public detail::Tree {
 public:
  using detail::Tree::Tree;
  /// octomap's castRay without its warnings on stderr (queries.cpp).
  bool CastRayQuiet(const octomap::point3d& origin, const octomap::point3d& direction, octomap::point3d& end,
                    bool ignore_unknown, double max_range) const;
};
}  // namespace mapfuse::core
