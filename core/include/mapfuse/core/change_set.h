// Change sets: the unit of versioning. A version of a map is described by the leaves that changed
// since the previous version; a snapshot is the change set from the empty map. See docs/formats/diff.md.
#pragma once

#include <cstddef>
#include <cstdint>
#include <functional>
#include <string>
#include <string_view>
#include <vector>

namespace mapfuse::core {

/// Maximum octree depth (OctoMap's 16 levels of 16-bit keys).
inline constexpr int kTreeDepth = 16;

/// Address of an octree node: the Morton code of the voxel key at full depth (x in the lowest bit of
/// each triple, 48 bits in all) with the bits below the node's depth cleared, and the depth
/// (0 = root, 16 = voxel at map resolution). Sorting by `Packed()` is a pre-order of the tree.
struct NodeAddress {
  uint64_t morton = 0;
  uint8_t depth = kTreeDepth;

  [[nodiscard]] uint64_t Packed() const { return (morton << 5) | depth; }
  static NodeAddress FromPacked(uint64_t packed) {
    return {packed >> 5, static_cast<uint8_t>(packed & 31u)};
  }
  bool operator==(const NodeAddress&) const = default;
};

/// What sits at a node address: a leaf with a log-odds value, or nothing (absent or an inner node).
struct LeafState {
  bool is_leaf = false;
  float log_odds = 0.0f;
  bool operator==(const LeafState&) const = default;
};

/// One changed leaf position: its state before and after the change.
struct LeafChange {
  NodeAddress address;
  LeafState before;
  LeafState after;
  bool operator==(const LeafChange&) const = default;
};

/// Changes sorted by address (pre-order), at most one per address, never before == after.
struct ChangeSet {
  std::vector<LeafChange> changes;

  [[nodiscard]] bool empty() const { return changes.empty(); }
  [[nodiscard]] size_t size() const { return changes.size(); }
  bool operator==(const ChangeSet&) const = default;
};

/// The change set that undoes `changes`.
[[nodiscard]] ChangeSet Inverse(const ChangeSet& changes);

/// The single change set equivalent to applying `first` then `second`.
[[nodiscard]] ChangeSet Compose(const ChangeSet& first, const ChangeSet& second);

/// Composes a sequence in order (first element applied first).
[[nodiscard]] ChangeSet ComposeAll(const std::vector<ChangeSet>& sequence);

/// Sorts by address and checks uniqueness; throws core::Error(kInternal) on duplicates.
void Normalize(ChangeSet& changes);

/// Uncompressed binary encoding (docs/formats/diff.md). Deterministic.
[[nodiscard]] std::string Encode(const ChangeSet& changes);

/// Encode()'s bytes handed to `sink` in pieces of about `chunk_bytes` (concatenated they are
/// Encode()'s output), so a big set can be compressed without its whole encoding in memory.
void EncodeChunks(const ChangeSet& changes, const std::function<void(std::string_view)>& sink,
                  size_t chunk_bytes = size_t{1} << 20);

/// The size of Encode()'s output, without encoding.
[[nodiscard]] uint64_t EncodedSize(const ChangeSet& changes);

/// Decodes Encode()'s output. Throws core::Error(kInvalidArgument, "invalid_diff") on malformed input.
[[nodiscard]] ChangeSet Decode(std::string_view bytes);

/// Morton code of a full-depth key.
[[nodiscard]] uint64_t MortonEncode(uint16_t kx, uint16_t ky, uint16_t kz);
/// Inverse of MortonEncode.
void MortonDecode(uint64_t morton, uint16_t& kx, uint16_t& ky, uint16_t& kz);

}  // namespace mapfuse::core
