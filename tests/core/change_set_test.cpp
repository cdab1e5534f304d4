#include "mapfuse/core/change_set.h"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <map>
#include <random>

#include "mapfuse/core/error.h"
#include "mapfuse/core/occupancy_map.h"

namespace mapfuse::core {
namespace {

LeafChange Leaf(uint64_t morton, uint8_t depth, std::optional<float> before, std::optional<float> after) {
  LeafChange c;
  c.address = {morton, depth};
  if (before) c.before = {true, *before};
  if (after) c.after = {true, *after};
  return c;
}

ChangeSet RandomChangeSet(std::mt19937_64& rng, size_t n) {
  ChangeSet cs;
  std::uniform_int_distribution<uint64_t> key(0, (uint64_t{1} << 48) - 1);
  std::uniform_real_distribution<float> value(-2.0f, 3.5f);
  for (size_t i = 0; i < n; ++i) {
    const int kind = static_cast<int>(rng() % 3);
    cs.changes.push_back(Leaf(key(rng), 16, kind != 0 ? std::optional<float>(value(rng)) : std::nullopt,
                              kind != 1 ? std::optional<float>(value(rng)) : std::nullopt));
  }
  Normalize(cs);
  return cs;
}

TEST(MortonTest, RoundTripsAndOrdersChildren) {
  uint16_t x, y, z;
  MortonDecode(MortonEncode(0xFFFF, 0x1234, 0x8001), x, y, z);
  EXPECT_EQ(x, 0xFFFF);
  EXPECT_EQ(y, 0x1234);
  EXPECT_EQ(z, 0x8001);
  // OctoMap's child index: x adds 1, y adds 2, z adds 4 at each level.
  EXPECT_EQ(MortonEncode(1, 0, 0), 1u);
  EXPECT_EQ(MortonEncode(0, 1, 0), 2u);
  EXPECT_EQ(MortonEncode(0, 0, 1), 4u);
  EXPECT_EQ(MortonEncode(2, 0, 0), 8u);
}

TEST(ChangeSetTest, EncodeDecodeRoundTrip) {
  std::mt19937_64 rng(1);
  const ChangeSet cs = RandomChangeSet(rng, 5000);
  EXPECT_EQ(Decode(Encode(cs)), cs);
  EXPECT_EQ(Decode(Encode(ChangeSet{})), ChangeSet{});
}

TEST(ChangeSetTest, EncodeChunksConcatenateToEncodeAndEncodedSizeMatches) {
  std::mt19937_64 rng(2);
  for (const size_t n : {size_t{0}, size_t{1}, size_t{5000}}) {
    const ChangeSet cs = RandomChangeSet(rng, n);
    const std::string whole = Encode(cs);
    EXPECT_EQ(EncodedSize(cs), whole.size()) << n;
    for (const size_t chunk : {size_t{1}, size_t{7}, size_t{4096}}) {
      std::string joined;
      size_t pieces = 0;
      EncodeChunks(cs, [&](std::string_view piece) {
        EXPECT_FALSE(piece.empty());
        joined.append(piece);
        ++pieces;
      }, chunk);
      EXPECT_EQ(joined, whole) << n << " " << chunk;
      if (chunk == 7) {
        EXPECT_GE(pieces, whole.size() / 16) << "pieces of about the chunk size";
      }
    }
  }
}

TEST(ChangeSetTest, ComposeChainsAndDropsNoOps) {
  ChangeSet a{{Leaf(8, 16, std::nullopt, 0.4f), Leaf(16, 16, 1.0f, 2.0f)}};
  ChangeSet b{{Leaf(8, 16, 0.4f, std::nullopt), Leaf(16, 16, 2.0f, 3.0f), Leaf(24, 16, std::nullopt, -1.0f)}};
  const ChangeSet ab = Compose(a, b);
  ASSERT_EQ(ab.size(), 2u);
  EXPECT_EQ(ab.changes[0], Leaf(16, 16, 1.0f, 3.0f));
  EXPECT_EQ(ab.changes[1], Leaf(24, 16, std::nullopt, -1.0f));
  EXPECT_EQ(ComposeAll({a, b}), ab);
  EXPECT_TRUE(Compose(ab, Inverse(ab)).empty());
}

/// A history over a small pool of addresses: each set's `before` is the state the previous left.
std::vector<ChangeSet> ChainedHistory(std::mt19937_64& rng, const std::vector<size_t>& sizes) {
  std::map<uint64_t, float> state;
  std::vector<ChangeSet> out;
  std::uniform_real_distribution<float> value(-2.0f, 3.5f);
  for (const size_t n : sizes) {
    std::map<uint64_t, LeafChange> changes;
    while (changes.size() < n) {
      const uint64_t morton = (rng() % 6000) * 8;
      if (changes.count(morton)) continue;
      const auto it = state.find(morton);
      const bool remove = it != state.end() && rng() % 4 == 0;
      changes[morton] = Leaf(morton, 16, it != state.end() ? std::optional<float>(it->second) : std::nullopt,
                             remove ? std::nullopt : std::optional<float>(value(rng)));
    }
    ChangeSet set;
    for (auto& [morton, c] : changes) {
      if (c.after.is_leaf) state[morton] = c.after.log_odds;
      else state.erase(morton);
      set.changes.push_back(c);
    }
    out.push_back(std::move(set));
  }
  return out;
}

TEST(ChangeSetTest, ComposeAllEqualsComposingInOrderWhateverTheSizes) {
  std::mt19937_64 rng(5);
  // A large set among small ones (an import, then scans), and sets of every size in between.
  for (const std::vector<size_t>& sizes : std::vector<std::vector<size_t>>{
           {5000, 3, 7, 1, 40, 2, 9},  {2, 3, 4000, 5, 1, 6, 7, 8, 3000}, {1, 1, 1}, {10, 4000}, {4000, 10, 10},
           {50, 50, 50, 50, 50, 50, 50, 50, 50, 50, 50, 50, 50}, {7}}) {
    const std::vector<ChangeSet> history = ChainedHistory(rng, sizes);
    ChangeSet folded = history.front();
    for (size_t i = 1; i < history.size(); ++i) folded = Compose(folded, history[i]);
    EXPECT_EQ(ComposeAll(history), folded) << sizes.size() << " sets";
  }
}

TEST(ChangeSetTest, NormalizeSortsPreOrder) {
  ChangeSet cs{
      {Leaf(8, 16, std::nullopt, 1.0f), Leaf(0, 15, 1.0f, std::nullopt), Leaf(0, 16, std::nullopt, 1.0f)}};
  Normalize(cs);
  EXPECT_EQ(cs.changes[0].address, (NodeAddress{0, 15}));
  EXPECT_EQ(cs.changes[1].address, (NodeAddress{0, 16}));
  EXPECT_EQ(cs.changes[2].address, (NodeAddress{8, 16}));
}

// ---- malformed input ----

void ExpectInvalid(const std::string& bytes) {
  try {
    (void)Decode(bytes);
    FAIL() << "decoded malformed input";
  } catch (const Error& e) {
    EXPECT_EQ(e.reason(), "invalid_diff");
  }
}

TEST(ChangeSetTest, DecodeRejectsMalformedInput) {
  std::mt19937_64 rng(2);
  const std::string good = Encode(RandomChangeSet(rng, 100));
  ExpectInvalid("");
  ExpectInvalid("XXXX00000000");
  ExpectInvalid(good.substr(0, good.size() - 1));  // truncated
  ExpectInvalid(good + "x");                       // trailing
  std::string huge_count = good;
  huge_count[11] = '\x7f';  // count far beyond the data
  ExpectInvalid(huge_count);
  // A depth-15 address with low bits set is not a node address.
  ChangeSet bad{{Leaf(1, 15, std::nullopt, 1.0f)}};
  ExpectInvalid(Encode(bad));
}

TEST(ChangeSetTest, DecodeNeverCrashesOnCorruptedBytes) {
  std::mt19937_64 rng(3);
  const std::string good = Encode(RandomChangeSet(rng, 50));
  for (int i = 0; i < 2000; ++i) {
    std::string bad = good;
    bad[12 + rng() % (bad.size() - 12)] = static_cast<char>(rng());
    try {
      (void)Decode(bad);
    } catch (const Error& e) {
      EXPECT_EQ(e.reason(), "invalid_diff");
    }
  }
}

TEST(ChangeSetTest, CountBeyondSixBytesAChangeIsRefusedBeforeAllocating) {
  // 1 000 000 changes claimed by 2 MB of zeros: every change needs a float, so at most 333 333.
  std::string bytes = "MFD1";
  const uint64_t count = 1'000'000;
  for (int i = 0; i < 8; ++i) bytes.push_back(static_cast<char>((count >> (8 * i)) & 0xFF));
  bytes.append(2'000'000, '\0');
  ExpectInvalid(bytes);
}

TEST(ChangeSetTest, DecodedAddressesNeverLieBelowDepthSixteen) {
  std::mt19937_64 rng(4);
  for (int i = 0; i < 2000; ++i) {
    std::string bytes = Encode(RandomChangeSet(rng, 5));
    bytes[12 + rng() % 5] = static_cast<char>(rng());
    try {
      for (const auto& c : Decode(bytes).changes) {
        ASSERT_LE(c.address.depth, kTreeDepth);
        ASSERT_EQ(c.address.morton >> 48, 0u);
        if (c.before.is_leaf) ASSERT_TRUE(std::isfinite(c.before.log_odds));
        if (c.after.is_leaf) ASSERT_TRUE(std::isfinite(c.after.log_odds));
      }
    } catch (const Error& e) {
      EXPECT_EQ(e.reason(), "invalid_diff");
    }
  }
}

TEST(ChangeSetTest, LeafBelowALeafIsRefused) {
  // A depth-15 leaf and, below it, a depth-16 leaf after the change: no tree has both.
  ExpectInvalid(Encode(ChangeSet{{Leaf(0, 15, std::nullopt, 1.0f), Leaf(1, 16, std::nullopt, 2.0f)}}));
  ExpectInvalid(Encode(ChangeSet{{Leaf(0, 14, 1.0f, std::nullopt), Leaf(9, 16, 2.0f, std::nullopt)}}));
  // A leaf that becomes an inner node with leaf children is a real change.
  const ChangeSet split{
      {Leaf(0, 15, 1.0f, std::nullopt), Leaf(0, 16, std::nullopt, 1.0f), Leaf(1, 16, std::nullopt, 2.0f)}};
  EXPECT_EQ(Decode(Encode(split)), split);
}

TEST(ChangeSetTest, ChangeSetsOfRealTreesPassTheTreeCheck) {
  OccupancyMap::Options o;
  o.resolution_m = 0.1;
  OccupancyMap a(o), b(o);
  std::mt19937 rng(6);
  std::uniform_real_distribution<float> u(-3.0f, 3.0f);
  for (int scan = 0; scan < 5; ++scan) {
    Points3f points;
    for (int i = 0; i < 300; ++i) points.emplace_back(u(rng), u(rng), u(rng) * 0.3f);
    const ChangeSet changes = (scan % 2 ? a : b).InsertPointCloud(points, Eigen::Vector3f::Zero());
    EXPECT_EQ(Decode(Encode(changes)), changes);
  }
  EXPECT_EQ(Decode(Encode(a.DiffTo(b))), a.DiffTo(b));
  EXPECT_EQ(Decode(Encode(a.Snapshot())), a.Snapshot());
}

TEST(RecordedScanCodecTest, NanMaxRangeIsRefused) {
  RecordedScan scan;
  scan.endpoints = {1, 2, 3};
  scan.max_range_m = std::numeric_limits<double>::quiet_NaN();
  try {
    (void)DecodeRecordedScan(EncodeRecordedScan(scan));
    FAIL() << "decoded a NaN max range";
  } catch (const Error& e) {
    EXPECT_EQ(e.reason(), "invalid_measurement");
  }
  scan.max_range_m = -1.0;
  EXPECT_EQ(DecodeRecordedScan(EncodeRecordedScan(scan)).endpoints, scan.endpoints);
}

TEST(RecordedScanCodecTest, CorruptedBytesNeverCrashOrGiveCodesBeyondFullDepth) {
  std::mt19937_64 rng(5);
  RecordedScan scan;
  for (uint64_t c = 0; c < 200; ++c) scan.endpoints.push_back(c * 977 + (c << 40));
  const std::string good = EncodeRecordedScan(scan);
  for (int i = 0; i < 2000; ++i) {
    std::string bad = good;
    bad[rng() % bad.size()] = static_cast<char>(rng());
    if (i % 3 == 0) bad.resize(rng() % bad.size());
    try {
      const RecordedScan decoded = DecodeRecordedScan(bad);
      for (uint64_t c : decoded.endpoints) ASSERT_LT(c, uint64_t{1} << 48);
      ASSERT_TRUE(decoded.origin_map.allFinite());
    } catch (const Error& e) {
      EXPECT_EQ(e.reason(), "invalid_measurement");
    }
  }
}

}  // namespace
}  // namespace mapfuse::core
