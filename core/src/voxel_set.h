// Private: a set of full-depth voxel keys inside a box, stored densely in bricks of 4 x 4 x 4 voxels,
// one 64-bit word per brick whose bit i is the voxel with Morton code (brick's code | i). A brick is
// thus one aligned run of 64 consecutive Morton codes, and the set comes out in Morton order by
// sorting only its non-empty bricks (a few thousand per depth frame) instead of every key (the
// frame's hundreds of thousands of points, or millions of ray steps). Used by fusion to remove
// duplicate end points and ray voxels in O(n) (issue 11: the full radix sort of every raw end point
// had been 29-47 % of a frame).
#pragma once

#include <algorithm>
#include <array>
#include <cstdint>
#include <vector>

#include "mapfuse/core/change_set.h"

namespace mapfuse::core::detail {

/// Morton code of (x & 3, y & 3, z & 3): the bit of a key in its brick's word.
inline unsigned BrickBit(unsigned x, unsigned y, unsigned z) {
  static constexpr std::array<uint8_t, 64> kLocal = [] {
    std::array<uint8_t, 64> t{};
    for (unsigned i = 0; i < 64; ++i) {
      const unsigned x = i & 3, y = (i >> 2) & 3, z = (i >> 4) & 3;
      t[i] = static_cast<uint8_t>((x & 1) | ((y & 1) << 1) | ((z & 1) << 2) | ((x & 2) << 2) | ((y & 2) << 3) |
                                  ((z & 2) << 4));
    }
    return t;
  }();
  return kLocal[(x & 3) | ((y & 3) << 2) | ((z & 3) << 4)];
}

/// LSD radix sort (8-bit digits) of values that agree above bit `bits` and whose low `low` bits are 0.
inline void RadixSortBits(std::vector<uint64_t>& v, int low, int bits) {
  if (v.size() < 2) return;
  if (v.size() < 64) {
    std::sort(v.begin(), v.end());
    return;
  }
  std::vector<uint64_t> tmp(v.size());
  for (int shift = low; shift < bits; shift += 8) {
    size_t count[257] = {0};
    for (uint64_t x : v) ++count[((x >> shift) & 255) + 1];
    for (int i = 0; i < 256; ++i) count[i + 1] += count[i];
    for (uint64_t x : v) tmp[count[(x >> shift) & 255]++] = x;
    v.swap(tmp);
  }
}

/// Number of significant bits where the values differ (0 when all equal).
inline int DifferingBits(const std::vector<uint64_t>& v) {
  uint64_t diff = 0;
  for (uint64_t x : v) diff |= x ^ v.front();
  return diff == 0 ? 0 : 64 - __builtin_clzll(diff);
}

class BrickSet {
 public:
  /// 4 Mi bricks (32 MiB of words, 256 Mi voxels): a 640 x 480 frame with 7 m rays at 1 cm fits.
  static constexpr uint64_t kMaxBricks = uint64_t{1} << 22;

  /// The box [lo, hi] (keys, inclusive); false (and unusable) if it needs more than kMaxBricks.
  bool Init(const uint16_t lo[3], const uint16_t hi[3]) {
    uint64_t bricks = 1;
    for (int i = 0; i < 3; ++i) {
      lo_[i] = static_cast<uint16_t>(lo[i] & ~3u);
      dim_[i] = ((uint64_t{hi[i]} >> 2) - (uint64_t{lo_[i]} >> 2)) + 1;
      bricks *= dim_[i];
      if (bricks > kMaxBricks) return false;
    }
    words_.assign(bricks, 0);
    return true;
  }
  /// Same box as `other`, empty.
  void InitLike(const BrickSet& other) {
    std::copy(other.lo_, other.lo_ + 3, lo_);
    std::copy(other.dim_, other.dim_ + 3, dim_);
    words_.assign(other.words_.size(), 0);
  }

  /// Adds a key; keys outside the box go to an overflow list (Morton codes, maybe repeated).
  __attribute__((always_inline)) void Add(uint16_t x, uint16_t y, uint16_t z) {
    // Unsigned wrap-around makes keys below lo huge: one comparison per axis.
    const uint64_t bx = (uint64_t{x} - lo_[0]) >> 2, by = (uint64_t{y} - lo_[1]) >> 2, bz = (uint64_t{z} - lo_[2]) >> 2;
    if (bx < dim_[0] && by < dim_[1] && bz < dim_[2]) {
      words_[bx + dim_[0] * (by + dim_[1] * bz)] |= uint64_t{1} << BrickBit(x, y, z);
    } else {
      overflow_.push_back(MortonEncode(x, y, z));
    }
  }
  void Add(const uint16_t k[3]) { Add(k[0], k[1], k[2]); }

  /// ORs `other` (same box) into this set.
  void Merge(const BrickSet& other) {
    for (size_t w = 0; w < words_.size(); ++w) words_[w] |= other.words_[w];
    overflow_.insert(overflow_.end(), other.overflow_.begin(), other.overflow_.end());
  }

  [[nodiscard]] bool has_overflow() const { return !overflow_.empty(); }
  [[nodiscard]] const std::vector<uint64_t>& overflow() const { return overflow_; }

  /// The Morton codes of the non-empty bricks (low 6 bits 0), sorted; with `also`, the union of both
  /// sets' bricks (same box).
  [[nodiscard]] std::vector<uint64_t> SortedBricks(const BrickSet* also = nullptr) const {
    std::vector<uint64_t> bricks;
    size_t w = 0;
    for (uint64_t bz = 0; bz < dim_[2]; ++bz) {
      for (uint64_t by = 0; by < dim_[1]; ++by) {
        for (uint64_t bx = 0; bx < dim_[0]; ++bx, ++w) {
          if ((words_[w] | (also != nullptr ? also->words_[w] : 0)) == 0) continue;
          bricks.push_back(MortonEncode(static_cast<uint16_t>(lo_[0] + (bx << 2)), static_cast<uint16_t>(lo_[1] + (by << 2)),
                                        static_cast<uint16_t>(lo_[2] + (bz << 2))));
        }
      }
    }
    if (!bricks.empty()) RadixSortBits(bricks, 6, DifferingBits(bricks));
    return bricks;
  }

  /// The word of the brick with Morton code `brick` (one of SortedBricks).
  [[nodiscard]] uint64_t Word(uint64_t brick) const {
    uint16_t x, y, z;
    MortonDecode(brick, x, y, z);
    return words_[((x - lo_[0]) >> 2) + dim_[0] * (((y - lo_[1]) >> 2) + dim_[1] * ((z - lo_[2]) >> 2))];
  }

  /// Appends the set's Morton codes in ascending order (overflow excluded).
  void AppendSorted(std::vector<uint64_t>& out) const {
    for (uint64_t brick : SortedBricks()) {
      for (uint64_t word = Word(brick); word != 0; word &= word - 1) out.push_back(brick | __builtin_ctzll(word));
    }
  }

 private:
  uint16_t lo_[3] = {0, 0, 0};
  uint64_t dim_[3] = {0, 0, 0};
  std::vector<uint64_t> words_;
  std::vector<uint64_t> overflow_;
};

}  // namespace mapfuse::core::detail
