#include "mapfuse/core/change_set.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <functional>

#include "mapfuse/core/error.h"

namespace mapfuse::core {
namespace {

constexpr char kMagic[4] = {'M', 'F', 'D', '1'};

// Spreads the 16 bits of v to every third bit.
uint64_t Spread3(uint64_t v) {
  v &= 0x1fffffull;
  v = (v | v << 32) & 0x1f00000000ffffull;
  v = (v | v << 16) & 0x1f0000ff0000ffull;
  v = (v | v << 8) & 0x100f00f00f00f00full;
  v = (v | v << 4) & 0x10c30c30c30c30c3ull;
  v = (v | v << 2) & 0x1249249249249249ull;
  return v;
}

uint16_t Compact3(uint64_t v) {
  v &= 0x1249249249249249ull;
  v = (v ^ (v >> 2)) & 0x10c30c30c30c30c3ull;
  v = (v ^ (v >> 4)) & 0x100f00f00f00f00full;
  v = (v ^ (v >> 8)) & 0x1f0000ff0000ffull;
  v = (v ^ (v >> 16)) & 0x1f00000000ffffull;
  v = (v ^ (v >> 32)) & 0x1fffffull;
  return static_cast<uint16_t>(v);
}

void PutVarint(std::string& out, uint64_t v) {
  while (v >= 0x80) {
    out.push_back(static_cast<char>((v & 0x7F) | 0x80));
    v >>= 7;
  }
  out.push_back(static_cast<char>(v));
}

[[noreturn]] void Malformed(const std::string& what) {
  ThrowInvalid("invalid_diff", "malformed diff: " + what);
}

struct Reader {
  std::string_view in;
  size_t pos = 0;
  uint64_t Varint() {
    uint64_t v = 0;
    for (int shift = 0; shift < 64; shift += 7) {
      if (pos >= in.size()) Malformed("truncated varint");
      auto byte = static_cast<uint8_t>(in[pos++]);
      v |= uint64_t{byte & 0x7Fu} << shift;
      if ((byte & 0x80) == 0) return v;
    }
    Malformed("varint too long");
  }
  uint8_t Byte() {
    if (pos >= in.size()) Malformed("truncated");
    return static_cast<uint8_t>(in[pos++]);
  }
  float Float() {
    if (in.size() - pos < 4) Malformed("truncated float");
    uint32_t bits = 0;
    for (int i = 0; i < 4; ++i) bits |= uint32_t{static_cast<uint8_t>(in[pos + i])} << (8 * i);
    pos += 4;
    float f;
    std::memcpy(&f, &bits, 4);
    if (!std::isfinite(f)) Malformed("non-finite log-odds");
    return f;
  }
};

void PutFloat(std::string& out, float f) {
  uint32_t bits;
  std::memcpy(&bits, &f, 4);
  for (int i = 0; i < 4; ++i) out.push_back(static_cast<char>((bits >> (8 * i)) & 0xFF));
}

bool ValidAddress(const NodeAddress& a) {
  if (a.depth > kTreeDepth) return false;
  if (a.morton >> 48) return false;
  const int low_bits = 3 * (kTreeDepth - a.depth);
  return low_bits == 0 || (a.morton & ((uint64_t{1} << low_bits) - 1)) == 0;
}

bool IsAncestor(const NodeAddress& a, const NodeAddress& b) {
  if (a.depth >= b.depth) return false;
  const int shift = 3 * (kTreeDepth - a.depth);
  return (a.morton >> shift) == (b.morton >> shift);
}

// A leaf has no descendants: in a change set made from two trees no entry below an address whose
// `before` (`after`) is a leaf has a `before` (`after`) leaf itself. Such bytes would build a tree
// unlike the one they were taken from. Entries are in pre-order, so the ancestors of an entry are a
// path of at most 17 entries: a stack.
void CheckNoLeafBelowALeaf(const ChangeSet& changes) {
  struct Ancestor {
    NodeAddress address;
    bool leaf_before_on_path, leaf_after_on_path;
  };
  Ancestor path[kTreeDepth + 1];
  int n = 0;
  for (const auto& c : changes.changes) {
    while (n > 0 && !IsAncestor(path[n - 1].address, c.address)) --n;
    const bool before_above = n > 0 && path[n - 1].leaf_before_on_path;
    const bool after_above = n > 0 && path[n - 1].leaf_after_on_path;
    if ((before_above && c.before.is_leaf) || (after_above && c.after.is_leaf))
      Malformed("a leaf below a leaf");
    path[n++] = {c.address, before_above || c.before.is_leaf, after_above || c.after.is_leaf};
  }
}

}  // namespace

uint64_t MortonEncode(uint16_t kx, uint16_t ky, uint16_t kz) {
  return Spread3(kx) | (Spread3(ky) << 1) | (Spread3(kz) << 2);
}

void MortonDecode(uint64_t morton, uint16_t& kx, uint16_t& ky, uint16_t& kz) {
  kx = Compact3(morton);
  ky = Compact3(morton >> 1);
  kz = Compact3(morton >> 2);
}

ChangeSet Inverse(const ChangeSet& changes) {
  ChangeSet out;
  out.changes.reserve(changes.size());
  for (const auto& c : changes.changes) out.changes.push_back({c.address, c.after, c.before});
  return out;
}

ChangeSet Compose(const ChangeSet& first, const ChangeSet& second) {
  ChangeSet out;
  out.changes.reserve(first.size() + second.size());
  auto a = first.changes.begin(), ae = first.changes.end();
  auto b = second.changes.begin(), be = second.changes.end();
  while (a != ae || b != be) {
    if (b == be || (a != ae && a->address.Packed() < b->address.Packed())) {
      out.changes.push_back(*a++);
    } else if (a == ae || b->address.Packed() < a->address.Packed()) {
      out.changes.push_back(*b++);
    } else {
      if (!(a->after == b->before)) {
        throw Error(ErrorCode::kInternal, "internal", "change sets do not chain", "Compose: after != before");
      }
      if (!(a->before == b->after)) out.changes.push_back({a->address, a->before, b->after});
      ++a;
      ++b;
    }
  }
  return out;
}

ChangeSet ComposeAll(const std::vector<ChangeSet>& sequence) {
  if (sequence.empty()) return {};
  if (sequence.size() == 1) return sequence.front();
  // Composition is associative, so any bracketing gives the same set. Each Compose copies both
  // operands, so compose the adjacent pair that is smallest together first (a Huffman-like order
  // restricted to neighbours): many small sets cost O(n log k) as a balanced tree would, and a
  // large set among small ones (a snapshot-sized import, then scans) is copied once, not log k times.
  const size_t k = sequence.size();
  std::vector<ChangeSet> sets(k);
  std::vector<bool> owned(k, false);  // sets[i] holds a composed result (else read sequence[i])
  std::vector<size_t> prev(k), next(k), stamp(k, 0);
  for (size_t i = 0; i < k; ++i) {
    prev[i] = i - 1;  // wraps for i == 0: never read
    next[i] = i + 1;
  }
  auto at = [&](size_t i) -> const ChangeSet& { return owned[i] ? sets[i] : sequence[i]; };
  struct Pair {
    size_t size, left, left_stamp, right_stamp;
    bool operator>(const Pair& o) const { return size != o.size ? size > o.size : left > o.left; }
  };
  std::vector<Pair> heap;
  auto push = [&](size_t left) {
    const size_t right = next[left];
    heap.push_back({at(left).size() + at(right).size(), left, stamp[left], stamp[right]});
    std::push_heap(heap.begin(), heap.end(), std::greater<>());
  };
  for (size_t i = 0; i + 1 < k; ++i) push(i);
  size_t first = 0, remaining = k;
  while (remaining > 1) {
    std::pop_heap(heap.begin(), heap.end(), std::greater<>());
    const Pair pair = heap.back();
    heap.pop_back();
    const size_t left = pair.left;
    if (next[left] >= k || pair.left_stamp != stamp[left] || pair.right_stamp != stamp[next[left]]) continue;  // stale
    if (left != first && prev[left] < k && next[prev[left]] != left) continue;  // left was merged away
    const size_t right = next[left];
    sets[left] = Compose(at(left), at(right));
    owned[left] = true;
    if (owned[right]) ChangeSet().changes.swap(sets[right].changes);  // free it now
    ++stamp[left];
    ++stamp[right];  // right is gone: pairs naming it are stale
    next[left] = next[right];
    if (next[left] < k) prev[next[left]] = left;
    --remaining;
    if (left != first) push(prev[left]);
    if (next[left] < k) push(left);
  }
  return owned[first] ? std::move(sets[first]) : sequence[first];
}

void Normalize(ChangeSet& changes) {
  auto& v = changes.changes;
  std::stable_sort(v.begin(), v.end(), [](const LeafChange& x, const LeafChange& y) {
    return x.address.Packed() < y.address.Packed();
  });
  for (size_t i = 1; i < v.size(); ++i) {
    if (v[i].address == v[i - 1].address) {
      throw Error(ErrorCode::kInternal, "internal", "duplicate address in change set", "Normalize");
    }
  }
  std::erase_if(v, [](const LeafChange& c) { return c.before == c.after; });
}

void EncodeChunks(const ChangeSet& changes, const std::function<void(std::string_view)>& sink, size_t chunk_bytes) {
  const auto& v = changes.changes;
  std::string out;
  out.reserve(chunk_bytes + 16);
  const auto flush = [&](bool force) {
    if (out.size() >= chunk_bytes || (force && !out.empty())) {
      sink(out);
      out.clear();
    }
  };
  out.append(kMagic, 4);
  for (int i = 0; i < 8; ++i) out.push_back(static_cast<char>((uint64_t{v.size()} >> (8 * i)) & 0xFF));
  uint64_t previous = 0;
  for (const auto& c : v) {
    const uint64_t packed = c.address.Packed();
    PutVarint(out, packed - previous);
    previous = packed;
    flush(false);
  }
  for (const auto& c : v) {
    out.push_back(static_cast<char>((c.before.is_leaf ? 1 : 0) | (c.after.is_leaf ? 2 : 0)));
    flush(false);
  }
  for (const auto& c : v) {
    if (c.before.is_leaf) PutFloat(out, c.before.log_odds);
    flush(false);
  }
  for (const auto& c : v) {
    if (c.after.is_leaf) PutFloat(out, c.after.log_odds);
    flush(false);
  }
  flush(true);
}

uint64_t EncodedSize(const ChangeSet& changes) {
  uint64_t bytes = 12 + changes.changes.size();
  uint64_t previous = 0;
  for (const auto& c : changes.changes) {
    uint64_t delta = c.address.Packed() - previous;
    previous = c.address.Packed();
    do {
      ++bytes;
      delta >>= 7;
    } while (delta != 0);
    bytes += 4 * (uint64_t{c.before.is_leaf} + uint64_t{c.after.is_leaf});
  }
  return bytes;
}

std::string Encode(const ChangeSet& changes) {
  std::string out;
  out.reserve(EncodedSize(changes));
  EncodeChunks(changes, [&](std::string_view chunk) { out.append(chunk); }, size_t{1} << 16);
  return out;
}

ChangeSet Decode(std::string_view bytes) {
  if (bytes.size() < 12 || std::memcmp(bytes.data(), kMagic, 4) != 0) Malformed("bad magic or header");
  uint64_t count = 0;
  for (int i = 0; i < 8; ++i) count |= uint64_t{static_cast<uint8_t>(bytes[4 + i])} << (8 * i);
  // Every change takes at least 6 bytes (varint, flags, and a float: a change without a leaf on
  // either side is a no-op, refused): bound the allocation (32 bytes a change) by the input.
  if (count > (bytes.size() - 12) / 6) Malformed("count larger than the data");
  Reader r{bytes, 12};
  ChangeSet out;
  out.changes.resize(count);
  uint64_t packed = 0;
  for (uint64_t i = 0; i < count; ++i) {
    const uint64_t delta = r.Varint();
    if (i > 0 && delta == 0) Malformed("addresses not strictly increasing");
    if (delta > (uint64_t{1} << 53) - 1 - packed) Malformed("address out of range");
    packed += delta;
    out.changes[i].address = NodeAddress::FromPacked(packed);
    if (!ValidAddress(out.changes[i].address)) Malformed("invalid node address");
  }
  for (uint64_t i = 0; i < count; ++i) {
    const uint8_t flags = r.Byte();
    if (flags > 3) Malformed("bad flags");
    out.changes[i].before.is_leaf = flags & 1;
    out.changes[i].after.is_leaf = flags & 2;
  }
  for (auto& c : out.changes)
    if (c.before.is_leaf) c.before.log_odds = r.Float();
  for (auto& c : out.changes)
    if (c.after.is_leaf) c.after.log_odds = r.Float();
  if (r.pos != bytes.size()) Malformed("trailing bytes");
  for (const auto& c : out.changes)
    if (c.before == c.after) Malformed("no-op change");
  CheckNoLeafBelowALeaf(out);
  return out;
}

}  // namespace mapfuse::core
