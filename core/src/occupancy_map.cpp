#include "mapfuse/core/occupancy_map.h"

#include <cmath>
#include <istream>
#include <iterator>
#include <string>

#include "mapfuse/core/error.h"
#include "octomap_io.h"
#include "tree.h"

namespace mapfuse::core {

using detail::ChildIndex;
using detail::ChildMorton;
using detail::ChildOf;
using detail::HasChildren;
using detail::Node;
using detail::StateOf;

namespace {

void ConfigureTree(octomap::OcTree& tree, const SensorModel& model) {
  tree.setProbHit(model.prob_hit);
  tree.setProbMiss(model.prob_miss);
  tree.setClampingThresMin(model.clamp_min);
  tree.setClampingThresMax(model.clamp_max);
  tree.setOccupancyThres(model.occupancy_threshold);
}

// Returns true if `node` must be removed by its parent. See docs/formats/diff.md for the semantics.
bool ApplyRecurs(detail::Tree& tree, Node* node, bool created, int depth, uint64_t morton,
                 const LeafChange* b, const LeafChange* e) {
  const LeafChange* self = nullptr;
  if (b != e && b->address.depth == depth) self = b++;
  if (self != nullptr && self->after.is_leaf) {
    tree.FreeChildren(node);  // deeper changes can only be removals, subsumed by this leaf
    node->setLogOdds(self->after.log_odds);
    return false;
  }
  const bool had_children = HasChildren(node);
  while (b != e) {
    const unsigned index = ChildIndex(b->address.morton, depth);
    const LeafChange* group_end = b;
    while (group_end != e && ChildIndex(group_end->address.morton, depth) == index) ++group_end;
    Node* child = ChildOf(node, index);
    bool child_created = false;
    if (child == nullptr) {
      child = tree.NewChild(node, index);
      child_created = true;
    }
    if (ApplyRecurs(tree, child, child_created, depth + 1, ChildMorton(morton, depth, index), b, group_end)) {
      tree.FreeChild(node, index);
    }
    b = group_end;
  }
  if (!HasChildren(node)) return self != nullptr || had_children || created;
  node->setLogOdds(detail::Tree::MaxChildLogOdds(node));
  return false;
}

void SnapshotRecurs(const Node* node, int depth, uint64_t morton, std::vector<LeafChange>& out) {
  if (!HasChildren(node)) {
    out.push_back({{morton, static_cast<uint8_t>(depth)}, {}, {true, node->getLogOdds()}});
    return;
  }
  for (unsigned i = 0; i < 8; ++i) {
    if (const Node* child = ChildOf(node, i))
      SnapshotRecurs(child, depth + 1, ChildMorton(morton, depth, i), out);
  }
}

void DiffRecurs(const Node* a, const Node* b, int depth, uint64_t morton, std::vector<LeafChange>& out) {
  const LeafState sa = StateOf(a);
  const LeafState sb = StateOf(b);
  if (!(sa == sb)) out.push_back({{morton, static_cast<uint8_t>(depth)}, sa, sb});
  const bool a_inner = a != nullptr && HasChildren(a);
  const bool b_inner = b != nullptr && HasChildren(b);
  if (!a_inner && !b_inner) return;
  for (unsigned i = 0; i < 8; ++i) {
    const Node* ca = a_inner ? ChildOf(a, i) : nullptr;
    const Node* cb = b_inner ? ChildOf(b, i) : nullptr;
    if (ca != nullptr || cb != nullptr) DiffRecurs(ca, cb, depth + 1, ChildMorton(morton, depth, i), out);
  }
}

}  // namespace

const char* ToString(VoxelState state) {
  switch (state) {
    case VoxelState::kOccupied:
      return "occupied";
    case VoxelState::kFree:
      return "free";
    case VoxelState::kUnknown:
      break;
  }
  return "unknown";
}

OccupancyMap::OccupancyMap(const Options& options)
    : options_(options), tree_(std::make_unique<Tree>(options.resolution_m)) {
  if (!(options.resolution_m >= 0.001 && options.resolution_m <= 10.0)) {
    ThrowInvalid("invalid_resolution", "resolution_m must be in [0.001, 10]");
  }
  Validate(options.sensor_model);
  ConfigureTree(*tree_, options.sensor_model);
}

OccupancyMap::~OccupancyMap() = default;
OccupancyMap::OccupancyMap(OccupancyMap&&) noexcept = default;
OccupancyMap& OccupancyMap::operator=(OccupancyMap&&) noexcept = default;

OccupancyMap OccupancyMap::Clone() const {
  OccupancyMap copy(options_);
  copy.tree_ = std::make_unique<Tree>(*tree_);
  return copy;
}

void OccupancyMap::Apply(const ChangeSet& changes) {
  if (changes.empty()) return;
  Tree& tree = *tree_;
  bool created = false;
  if (tree.root_node() == nullptr) {
    tree.set_root(new Node());
    tree.AddToSize(1);
    created = true;
  }
  const LeafChange* b = changes.changes.data();
  if (ApplyRecurs(tree, tree.root_node(), created, 0, 0, b, b + changes.changes.size())) tree.FreeRoot();
}

ChangeSet OccupancyMap::Snapshot() const {
  ChangeSet out;
  if (const Node* root = tree_->root_node()) {
    out.changes.reserve(tree_->size());
    SnapshotRecurs(root, 0, 0, out.changes);
  }
  return out;
}

ChangeSet OccupancyMap::DiffTo(const OccupancyMap& other) const {
  ChangeSet out;
  const Node* a = tree_->root_node();
  const Node* b = other.tree_->root_node();
  if (a != nullptr || b != nullptr) DiffRecurs(a, b, 0, 0, out.changes);
  return out;
}

ChangeSet OccupancyMap::ChangesToReplaceWith(std::string_view file, OctomapFormat format,
                                             const OctomapImportOptions& options) const {
  OccupancyMap incoming(options_);
  detail::ReadOctomap(file, format, options.max_nodes, *incoming.tree_);
  if (tree_->root_node() == nullptr) {
    // Into an empty map every incoming leaf is a change: reserved (nodes bound leaves), because the
    // vector's doubling would otherwise hold up to 64 B a leaf while it grows (a 10 M-leaf import).
    ChangeSet out;
    out.changes.reserve(incoming.tree_->size());
    if (const Node* b = incoming.tree_->root_node()) DiffRecurs(nullptr, b, 0, 0, out.changes);
    return out;
  }
  return DiffTo(incoming);
}

ChangeSet OccupancyMap::ChangesToReplaceWith(std::istream& in, bool binary_bt) const {
  const std::string file{std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
  return ChangesToReplaceWith(file, binary_bt ? OctomapFormat::kBinary : OctomapFormat::kFull);
}

size_t OccupancyMap::NumLeaves() const { return tree_->root_node() ? tree_->getNumLeafNodes() : 0; }
size_t OccupancyMap::NumNodes() const { return tree_->size(); }
size_t OccupancyMap::MemoryUsageBytes() const { return tree_->memoryUsage(); }

std::optional<Box3d> OccupancyMap::KnownBounds() const {
  if (tree_->root_node() == nullptr) return std::nullopt;
  Box3d box;
  tree_->getMetricMin(box.min.x(), box.min.y(), box.min.z());
  tree_->getMetricMax(box.max.x(), box.max.y(), box.max.z());
  return box;
}

namespace {

// Stock writeBinary converts the tree to max likelihood and prunes it (changing it), then writes it.
// This writes the same bytes from the tree as it is: a node becomes a leaf of the pruned tree when
// its 8 children all exist and all end up leaves of one class (occupied or free), bottom up; each
// written node is two bytes of 2-bit child codes (00 unknown, 01 occupied, 10 free, 11 inner), then
// its inner children, in order. One walk; a node found collapsible takes back the bytes it wrote.
struct BinaryWriter {
  const octomap::OcTree& tree;
  std::string& data;
  uint64_t nodes = 0;

  enum Kind : uint8_t { kInner = 3, kOccupied = 1, kFree = 2 };

  // Writes `node` (which has children) and returns kInner, or rolls it back and returns the class
  // of the leaf it collapses into.
  Kind Write(const Node* node) {
    const size_t mark = data.size();
    const uint64_t nodes_before = nodes;
    data.append(2, '\0');
    ++nodes;
    Kind kinds[8];
    bool all_leaves_alike = true;
    for (unsigned i = 0; i < 8; ++i) {
      const Node* child = ChildOf(node, i);
      if (child == nullptr) {
        all_leaves_alike = false;
        kinds[i] = Kind{0};
        continue;
      }
      kinds[i] = HasChildren(child) ? Write(child) : (tree.isNodeOccupied(child) ? kOccupied : kFree);
      if (kinds[i] != kInner) ++nodes;
      if (kinds[i] == kInner || kinds[i] != kinds[0]) all_leaves_alike = false;
    }
    if (all_leaves_alike) {
      data.resize(mark);
      nodes = nodes_before;
      return kinds[0];
    }
    uint8_t low = 0, high = 0;
    for (unsigned i = 0; i < 4; ++i) {
      // Stock's std::bitset: free sets bit 2i, occupied bit 2i + 1, an inner child both.
      const unsigned code_low = kinds[i] == kInner ? 3u : kinds[i] == kOccupied ? 2u : kinds[i] == kFree ? 1u : 0u;
      const unsigned code_high =
          kinds[i + 4] == kInner ? 3u : kinds[i + 4] == kOccupied ? 2u : kinds[i + 4] == kFree ? 1u : 0u;
      low = static_cast<uint8_t>(low | (code_low << (2 * i)));
      high = static_cast<uint8_t>(high | (code_high << (2 * i)));
    }
    data[mark] = static_cast<char>(low);
    data[mark + 1] = static_cast<char>(high);
    return kInner;
  }
};

}  // namespace

void OccupancyMap::WriteBinary(std::ostream& out) const {
  // Stock's header (writeBinaryConst) over the data of the max-likelihood pruned tree.
  std::string data;
  uint64_t nodes = 0;
  if (const Node* root = tree_->root_node(); root != nullptr) {
    if (HasChildren(root)) {
      BinaryWriter writer{*tree_, data};
      if (writer.Write(root) == BinaryWriter::kInner) {
        nodes = writer.nodes;
      } else {
        data.clear();  // the whole tree prunes into its root: a leaf root, written as no children
      }
    }
    if (data.empty()) {
      data.assign(2, '\0');
      nodes = 1;
    }
  }
  out << "# Octomap OcTree binary file\n# (feel free to add / change comments, but leave the first line as it is!)\n#\n";
  out << "id " << tree_->getTreeType() << std::endl;
  out << "size " << nodes << std::endl;
  out << "res " << tree_->getResolution() << std::endl;
  out << "data" << std::endl;
  out.write(data.data(), static_cast<std::streamsize>(data.size()));
}

void OccupancyMap::WriteFull(std::ostream& out) const { tree_->write(out); }

const octomap::OcTree& OccupancyMap::tree() const { return *tree_; }

}  // namespace mapfuse::core
