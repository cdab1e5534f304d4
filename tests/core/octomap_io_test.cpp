// The strict .bt/.ot reader (core/src/octomap_io.cpp) through OccupancyMap::ChangesToReplaceWith:
// the same leaves as stock OctoMap for every file stock writes, and a clear refusal with the byte
// offset for every file stock accepts but should not.
#include <gtest/gtest.h>
#include <octomap/AbstractOcTree.h>
#include <octomap/OcTree.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <fstream>
#include <limits>
#include <memory>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include "mapfuse/core/error.h"
#include "mapfuse/core/occupancy_map.h"
#include "testing/data_dir.h"

namespace mapfuse::core {
namespace {

constexpr double kResolution = 0.05;

OccupancyMap::Options Options(double resolution = kResolution) {
  OccupancyMap::Options o;
  o.resolution_m = resolution;
  return o;
}

struct Leaf {
  octomap::OcTreeKey key;
  unsigned depth;
  float log_odds;
  bool operator==(const Leaf& o) const { return key == o.key && depth == o.depth && log_odds == o.log_odds; }
};

std::vector<Leaf> LeavesOf(const octomap::OcTree& tree) {
  std::vector<Leaf> out;
  for (auto it = tree.begin_leafs(), end = tree.end_leafs(); it != end; ++it) {
    out.push_back({it.getKey(), it.getDepth(), it->getLogOdds()});
  }
  return out;
}

// A stock tree with a few thousand random scans' worth of free and occupied space.
std::unique_ptr<octomap::OcTree> StockRoom(unsigned seed, int scans = 4, int points = 500) {
  auto tree = std::make_unique<octomap::OcTree>(kResolution);
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(-3.0f, 3.0f);
  for (int scan = 0; scan < scans; ++scan) {
    octomap::Pointcloud cloud;
    for (int i = 0; i < points; ++i) cloud.push_back(u(rng), u(rng), u(rng) * 0.3f);
    tree->insertPointCloud(cloud, octomap::point3d(u(rng) * 0.2f, u(rng) * 0.2f, 0.0f));
  }
  return tree;
}

// Imports `file` into an empty map; the resulting tree.
OccupancyMap Imported(const std::string& file, OctomapFormat format, double resolution = kResolution) {
  OccupancyMap map(Options(resolution));
  map.Apply(map.ChangesToReplaceWith(file, format));
  return map;
}

std::string Header(const char* magic, uint64_t size, double resolution = kResolution) {
  std::ostringstream s;
  s << magic << "\n# comment\nid OcTree\nsize " << size << "\nres " << resolution << "\ndata\n";
  return s.str();
}
std::string OtHeader(uint64_t size) { return Header("# Octomap OcTree file", size); }
std::string BtHeader(uint64_t size) { return Header("# Octomap OcTree binary file", size); }

void OtNode(std::string& out, float log_odds, uint8_t children) {
  char bytes[4];
  std::memcpy(bytes, &log_odds, 4);
  out.append(bytes, 4);
  out.push_back(static_cast<char>(children));
}

// A .ot chain: `nodes` nodes, each the only child (index 0) of the previous one.
std::string OtChain(uint64_t nodes) {
  std::string file = OtHeader(nodes);
  for (uint64_t i = 0; i < nodes; ++i) OtNode(file, 1.0f, i + 1 < nodes ? 1 : 0);
  return file;
}

// A .bt chain of inner nodes `inner` deep ending in one occupied leaf: inner + 1 nodes.
std::string BtChain(uint64_t inner) {
  std::string file = BtHeader(inner + 1);
  for (uint64_t i = 0; i < inner; ++i) {
    file.push_back(static_cast<char>(i + 1 < inner ? 0x03 : 0x02));  // child 0: inner, or occupied leaf
    file.push_back(0);
  }
  return file;
}

// The reason of the Error ChangesToReplaceWith throws ("" if it accepts the file).
std::string Refusal(const std::string& file, OctomapFormat format, std::string* message = nullptr,
                    OctomapImportOptions options = {}) {
  OccupancyMap map(Options());
  try {
    (void)map.ChangesToReplaceWith(file, format, options);
  } catch (const Error& e) {
    if (message != nullptr) *message = e.what();
    return e.reason();
  }
  return "";
}

std::string StockBinary(octomap::OcTree& tree) {
  std::ostringstream out;
  tree.writeBinary(out);
  return out.str();
}
std::string StockFull(const octomap::OcTree& tree) {
  std::ostringstream out;
  tree.write(out);
  return out.str();
}

// ---- files stock OctoMap writes: the same leaves ----

TEST(OctomapReaderTest, Geb079ReadsToTheLeavesOfStockReadBinary) {
  const auto path = MAPFUSE_REQUIRE_DATA("octomap-samples/geb079.bt");
  std::ifstream in(path, std::ios::binary);
  const std::string file{std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
  const OccupancyMap map = Imported(file, OctomapFormat::kBinary, 0.08);
  octomap::OcTree stock(0.08);
  ASSERT_TRUE(stock.readBinary(path.string()));
  EXPECT_EQ(map.NumNodes(), 532566u);
  EXPECT_EQ(LeavesOf(map.tree()), LeavesOf(stock));
}

TEST(OctomapReaderTest, BtWrittenByStockReadsLikeStockReadBinary) {
  for (unsigned seed = 1; seed <= 3; ++seed) {
    auto written = StockRoom(seed);
    const std::string file = StockBinary(*written);
    const OccupancyMap map = Imported(file, OctomapFormat::kBinary);
    octomap::OcTree stock(kResolution);
    std::istringstream in(file);
    ASSERT_TRUE(stock.readBinary(in));
    EXPECT_EQ(LeavesOf(map.tree()), LeavesOf(stock)) << "seed " << seed;
    EXPECT_EQ(map.NumNodes(), stock.size());
  }
}

TEST(OctomapReaderTest, OtWrittenByStockReadsLikeStockRead) {
  for (unsigned seed = 1; seed <= 3; ++seed) {
    const auto written = StockRoom(seed);
    const std::string file = StockFull(*written);
    const OccupancyMap map = Imported(file, OctomapFormat::kFull);
    std::istringstream in(file);
    std::unique_ptr<octomap::AbstractOcTree> stock(octomap::AbstractOcTree::read(in));
    auto* tree = dynamic_cast<octomap::OcTree*>(stock.get());
    ASSERT_NE(tree, nullptr);
    EXPECT_EQ(LeavesOf(map.tree()), LeavesOf(*tree)) << "seed " << seed;
    EXPECT_EQ(LeavesOf(map.tree()), LeavesOf(*written));
    EXPECT_EQ(map.NumNodes(), tree->size());
  }
}

TEST(OctomapReaderTest, OurOwnExportsReadBack) {
  OccupancyMap source(Options());
  Points3f points;
  for (int i = 0; i < 200; ++i) points.emplace_back(1.0f + 0.01f * i, 0.5f, 0.2f);
  source.InsertPointCloud(points, Eigen::Vector3f::Zero());
  std::ostringstream ot;
  source.WriteFull(ot);
  const OccupancyMap copy = Imported(ot.str(), OctomapFormat::kFull);
  EXPECT_TRUE(source.DiffTo(copy).empty());
  std::ostringstream bt;
  source.WriteBinary(bt);
  EXPECT_GT(Imported(bt.str(), OctomapFormat::kBinary).NumLeaves(), 0u);
}

TEST(OctomapReaderTest, EmptyTreesReadAsEmptyMaps) {
  octomap::OcTree empty(kResolution);
  EXPECT_EQ(Imported(StockBinary(empty), OctomapFormat::kBinary).NumLeaves(), 0u);
  EXPECT_EQ(Imported(StockFull(empty), OctomapFormat::kFull).NumLeaves(), 0u);
}

TEST(OctomapReaderTest, ChainOfSixteenLevelsIsTheDeepestAccepted) {
  EXPECT_EQ(Refusal(OtChain(17), OctomapFormat::kFull), "");  // depths 0..16
  EXPECT_EQ(Refusal(BtChain(16), OctomapFormat::kBinary), "");
  const OccupancyMap map = Imported(BtChain(16), OctomapFormat::kBinary);
  EXPECT_EQ(map.NumLeaves(), 1u);
}

TEST(OctomapReaderTest, OtValuesBeyondTheClampingBoundsAreClamped) {
  std::string file = OtHeader(2);
  OtNode(file, 50.0f, 1);
  OtNode(file, 50.0f, 0);
  const OccupancyMap map = Imported(file, OctomapFormat::kFull);
  const auto leaves = LeavesOf(map.tree());
  ASSERT_EQ(leaves.size(), 1u);
  EXPECT_EQ(leaves[0].log_odds, LogOdds(map.options().sensor_model.clamp_max));
}

// ---- malformed input: refused, with what and where ----

TEST(OctomapReaderTest, NanOrInfiniteLogOddsIsRefused) {
  for (float bad : {std::numeric_limits<float>::quiet_NaN(), std::numeric_limits<float>::infinity(),
                    -std::numeric_limits<float>::infinity()}) {
    std::string file = OtHeader(2);
    OtNode(file, 0.5f, 1);
    OtNode(file, bad, 0);
    std::string message;
    EXPECT_EQ(Refusal(file, OctomapFormat::kFull, &message), "invalid_octomap");
    EXPECT_NE(message.find("NaN or infinite"), std::string::npos) << message;
    EXPECT_NE(message.find("byte " + std::to_string(OtHeader(2).size() + 5)), std::string::npos) << message;
  }
}

TEST(OctomapReaderTest, TreeSeventeenLevelsDeepIsRefused) {
  std::string message;
  EXPECT_EQ(Refusal(OtChain(18), OctomapFormat::kFull, &message), "invalid_octomap");
  EXPECT_NE(message.find("deeper than"), std::string::npos) << message;
  EXPECT_EQ(Refusal(BtChain(17), OctomapFormat::kBinary, &message), "invalid_octomap");
  EXPECT_NE(message.find("deeper than"), std::string::npos) << message;
}

TEST(OctomapReaderTest, HundredThousandNestedNodesDoNotOverflowTheStack) {
  EXPECT_EQ(Refusal(OtChain(100'000), OctomapFormat::kFull), "invalid_octomap");
  EXPECT_EQ(Refusal(BtChain(100'000), OctomapFormat::kBinary), "invalid_octomap");
}

TEST(OctomapReaderTest, EveryTruncationIsRefused) {
  auto written = StockRoom(7, 1, 20);
  for (const auto format : {OctomapFormat::kFull, OctomapFormat::kBinary}) {
    const std::string file = format == OctomapFormat::kFull ? StockFull(*written) : StockBinary(*written);
    const size_t data = file.find("\ndata\n") + 6;
    const size_t step = std::max<size_t>(1, file.size() / 500);
    for (size_t cut = 0; cut < file.size(); cut += (cut < data + 64 || cut + 64 > file.size() ? 1 : step)) {
      EXPECT_EQ(Refusal(file.substr(0, cut), format), "invalid_octomap") << "cut at " << cut;
    }
  }
}

TEST(OctomapReaderTest, ThreeBytesOfDataAreRefusedNotThreeHugeLeaves) {
  std::string message;
  EXPECT_EQ(Refusal(OtHeader(3) + std::string("\x01\x02\x03", 3), OctomapFormat::kFull, &message),
            "invalid_octomap");
  EXPECT_NE(message.find("truncated"), std::string::npos) << message;
}

TEST(OctomapReaderTest, TrailingBytesAreRefused) {
  auto written = StockRoom(3, 1, 50);
  std::string message;
  EXPECT_EQ(Refusal(StockFull(*written) + "x", OctomapFormat::kFull, &message), "invalid_octomap");
  EXPECT_NE(message.find("trailing"), std::string::npos) << message;
  EXPECT_EQ(Refusal(StockBinary(*written) + "xy", OctomapFormat::kBinary), "invalid_octomap");
  octomap::OcTree empty(kResolution);
  EXPECT_EQ(Refusal(StockFull(empty) + "z", OctomapFormat::kFull), "invalid_octomap");
}

TEST(OctomapReaderTest, NodeCountOtherThanTheHeaderSizeIsRefused) {
  std::string data;
  OtNode(data, 1.0f, 1);
  OtNode(data, 1.0f, 0);
  EXPECT_EQ(Refusal(OtHeader(3) + data, OctomapFormat::kFull), "invalid_octomap");
  EXPECT_EQ(Refusal(OtHeader(1) + data, OctomapFormat::kFull), "invalid_octomap");
  EXPECT_EQ(Refusal(OtHeader(2) + data, OctomapFormat::kFull), "");
}

TEST(OctomapReaderTest, BitFlipsNeverCrashAndMostAreRefused) {
  auto written = StockRoom(5, 1, 50);
  const std::string file = StockFull(*written);
  const size_t data = file.find("\ndata\n") + 6;
  std::mt19937 rng(11);
  int refused = 0;
  constexpr int kFlips = 300;
  for (int i = 0; i < kFlips; ++i) {
    std::string bad = file;
    const size_t at = data + rng() % (file.size() - data);
    bad[at] = static_cast<char>(bad[at] ^ (1u << (rng() % 8)));
    const std::string reason = Refusal(bad, OctomapFormat::kFull);
    EXPECT_TRUE(reason.empty() || reason == "invalid_octomap") << reason;
    refused += !reason.empty();
  }
  // A flip in a child byte changes the node count or the stream length; a flip in a value is a
  // valid (different) file.
  EXPECT_GT(refused, kFlips / 10);
}

TEST(OctomapReaderTest, HeaderMustBeExact) {
  std::string data;
  OtNode(data, 1.0f, 0);
  const std::string base = "# Octomap OcTree file\nid OcTree\nsize 1\nres 0.05\n";
  EXPECT_EQ(Refusal(base + "data\n" + data, OctomapFormat::kFull), "");
  EXPECT_EQ(
      Refusal("# Octomap OcTree file\nid ColorOcTree\nsize 1\nres 0.05\ndata\n" + data, OctomapFormat::kFull),
      "invalid_octomap");
  EXPECT_EQ(Refusal("# Octomap OcTree file\nid OcTree\nsize 1\nres 0\ndata\n" + data, OctomapFormat::kFull),
            "invalid_octomap");
  EXPECT_EQ(Refusal("# Octomap OcTree file\nid OcTree\nsize 1\nres nan\ndata\n" + data, OctomapFormat::kFull),
            "invalid_octomap");
  EXPECT_EQ(Refusal("# Octomap OcTree file\nid OcTree\nsize 1\nres inf\ndata\n" + data, OctomapFormat::kFull),
            "invalid_octomap");
  EXPECT_EQ(
      Refusal("# Octomap OcTree file\nid OcTree\nsize -1\nres 0.05\ndata\n" + data, OctomapFormat::kFull),
      "invalid_octomap");
  EXPECT_EQ(Refusal("# Octomap OcTree file\nid OcTree\nsize 1\nres 0.1\ndata\n" + data, OctomapFormat::kFull),
            "resolution_mismatch");
  EXPECT_EQ(Refusal("# Octomap OcTree file\nid OcTree\nres 0.05\ndata\n" + data, OctomapFormat::kFull),
            "invalid_octomap");
  EXPECT_EQ(Refusal(base + "colour yes\ndata\n" + data, OctomapFormat::kFull), "invalid_octomap");
  EXPECT_EQ(Refusal(base + "size 1\ndata\n" + data, OctomapFormat::kFull), "invalid_octomap");
  EXPECT_EQ(Refusal(base, OctomapFormat::kFull), "invalid_octomap");  // no "data"
  EXPECT_EQ(
      Refusal("# Octomap OcTree binary file\nid OcTree\nsize 1\nres 0.05\ndata\n", OctomapFormat::kFull),
      "invalid_octomap");
}

TEST(OctomapReaderTest, InnerBtNodeWithoutChildrenIsRefused) {
  std::string file = BtHeader(2);
  file += std::string("\x03\x00", 2);  // root: child 0 is an inner node
  file += std::string("\x00\x00", 2);  // ... with no children
  EXPECT_EQ(Refusal(file, OctomapFormat::kBinary), "invalid_octomap");
}

TEST(OctomapReaderTest, MoreNodesThanTheBudgetAreRefusedBeforeReading) {
  std::string message;
  // 4 billion declared nodes and no data: refused on the header alone.
  EXPECT_EQ(Refusal(OtHeader(4'000'000'000ull), OctomapFormat::kFull, &message), "map_too_large");
  EXPECT_NE(message.find("20000000"), std::string::npos) << message;
  EXPECT_EQ(Refusal(OtChain(10), OctomapFormat::kFull, nullptr, {9}), "map_too_large");
  EXPECT_EQ(Refusal(OtChain(10), OctomapFormat::kFull, nullptr, {10}), "");
  try {
    OccupancyMap map(Options());
    (void)map.ChangesToReplaceWith(OtChain(10), OctomapFormat::kFull, {9});
  } catch (const Error& e) {
    EXPECT_EQ(e.code(), ErrorCode::kUnprocessable);
  }
}

}  // namespace
}  // namespace mapfuse::core
