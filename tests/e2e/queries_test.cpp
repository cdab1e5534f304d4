// Queries and exports over HTTP: points (JSON and binary), rays, segments, voxels, 2D grids, .bt /
// .ot / .pcd exports read back by the stock libraries, and octomap import of real data.
#include <octomap/OcTree.h>
#include <pcl/io/pcd_io.h>
#include <pcl/point_types.h>
#include <unistd.h>

#include <fstream>
#include <random>

#include "e2e_fixture.h"

namespace mapfuse::e2e {
namespace {

struct BinaryAnswer {
  uint64_t version = 0;
  std::vector<uint8_t> states;
  std::vector<float> probabilities;
};

BinaryAnswer DecodePointAnswer(const std::string& body) {
  BinaryAnswer a;
  EXPECT_GE(body.size(), 24u);
  EXPECT_EQ(body.substr(0, 4), "MFQ1");
  uint64_t count = 0;
  std::memcpy(&a.version, body.data() + 8, 8);
  std::memcpy(&count, body.data() + 16, 8);
  EXPECT_EQ(body.size(), 24 + count * 5);
  a.states.assign(body.begin() + 24, body.begin() + 24 + static_cast<long>(count));
  a.probabilities.resize(count);
  std::memcpy(a.probabilities.data(), body.data() + 24 + count, count * 4);
  return a;
}

// A wall at x = 2 seen from the origin, 10 cm voxels.
int64_t WallMap(MapfusedTest& t, int64_t id) {
  json points = json::array();
  for (double y = -1.0; y <= 1.0; y += 0.05)
    for (double z = -0.5; z <= 0.5; z += 0.05) points.push_back({2.02, y, z});
  auto r = t.http().Post("/v1/maps/" + std::to_string(id) + "/scans", json{{"origin", {0, 0, 0}}, {"points", points}}.dump());
  EXPECT_EQ(r.status, 200);
  return id;
}

TEST_F(MapfusedTest, ImportedGeb079AnswersLikeLiboctomapSearch) {
  const auto path = MAPFUSE_REQUIRE_DATA("octomap-samples/geb079.bt");
  const int64_t id = CreateMap("geb079", 0.08);
  auto r = http().Post(MapPath(id, "/octomap"), ReadFile(path), "application/octet-stream");
  ASSERT_EQ(r.status, 200) << r.body;
  EXPECT_EQ(Json(r)["version"], 1);
  EXPECT_EQ(Json(http().Get(MapPath(id)))["stats"]["nodes"], 532566);  // SOURCE.md

  octomap::OcTree stock(0.08);
  ASSERT_TRUE(stock.readBinary(path.string()));
  double x0, y0, z0, x1, y1, z1;
  stock.getMetricMin(x0, y0, z0);
  stock.getMetricMax(x1, y1, z1);
  std::mt19937 rng(2024);
  std::uniform_real_distribution<float> ux(x0, x1), uy(y0, y1), uz(z0, z1);
  constexpr size_t kPoints = 100000;
  core::Points3f points;
  for (size_t i = 0; i < kPoints; ++i) points.emplace_back(ux(rng), uy(rng), uz(rng));
  auto answer = http().Post(MapPath(id, "/query/points"), Floats(points), "application/octet-stream");
  ASSERT_EQ(answer.status, 200);
  const BinaryAnswer a = DecodePointAnswer(answer.body);
  EXPECT_EQ(a.version, 1u);
  size_t occupied = 0, free = 0, unknown = 0;
  for (size_t i = 0; i < kPoints; ++i) {
    const auto* node = stock.search(points[i].x(), points[i].y(), points[i].z());
    if (node == nullptr) {
      ASSERT_EQ(a.states[i], 0) << i;
      ++unknown;
    } else {
      ASSERT_EQ(a.states[i], stock.isNodeOccupied(node) ? 2 : 1) << i;
      ASSERT_FLOAT_EQ(a.probabilities[i], static_cast<float>(node->getOccupancy())) << i;
      (stock.isNodeOccupied(node) ? occupied : free)++;
    }
  }
  // The sample hits all three states, so the comparison means something.
  EXPECT_GT(occupied, 100u);
  EXPECT_GT(free, 1000u);
  EXPECT_GT(unknown, 1000u);

  // The export is the same tree for stock liboctomap.
  auto bt = http().Get(MapPath(id, "/octomap.bt"));
  std::istringstream in(bt.body);
  octomap::OcTree back(0.08);
  ASSERT_TRUE(back.readBinary(in));
  EXPECT_EQ(back.size(), stock.size());
  std::ostringstream a_bytes, b_bytes;
  back.writeBinaryConst(a_bytes);
  stock.writeBinaryConst(b_bytes);
  EXPECT_EQ(a_bytes.str(), b_bytes.str());
}

TEST_F(MapfusedTest, ExportsReadBackWithStockLibraries) {
  const int64_t id = WallMap(*this, CreateMap("wall", 0.1));
  core::OccupancyMap local = Fetch(id, 0.1);  // via .ot
  auto bt = http().Get(MapPath(id, "/octomap.bt"));
  ASSERT_EQ(bt.status, 200);
  EXPECT_EQ(bt.Header("x-mapfuse-version"), "1");
  std::istringstream in(bt.body);
  octomap::OcTree from_bt(0.1);
  ASSERT_TRUE(from_bt.readBinary(in));
  size_t occupied_voxels = 0;
  for (auto it = from_bt.begin_leafs(); it != from_bt.end_leafs(); ++it) {
    if (from_bt.isNodeOccupied(*it)) occupied_voxels += static_cast<size_t>(std::pow(8, 16 - it.getDepth()));
    EXPECT_EQ(from_bt.isNodeOccupied(*it), local.QueryPoint(Eigen::Vector3d(it.getX(), it.getY(), it.getZ())).state ==
                                               core::VoxelState::kOccupied);
  }
  EXPECT_GT(occupied_voxels, 100u);

  auto pcd = http().Get(MapPath(id, "/cloud.pcd"));
  ASSERT_EQ(pcd.status, 200);
  const auto file = std::filesystem::temp_directory_path() / ("mapfuse-e2e-" + std::to_string(::getpid()) + ".pcd");
  std::ofstream(file, std::ios::binary) << pcd.body;
  pcl::PointCloud<pcl::PointXYZ> cloud;
  ASSERT_EQ(pcl::io::loadPCDFile(file.string(), cloud), 0);
  std::filesystem::remove(file);
  EXPECT_EQ(cloud.size(), occupied_voxels);
  for (const auto& p : cloud.points) {
    ASSERT_EQ(local.QueryPoint(Eigen::Vector3d(p.x, p.y, p.z)).state, core::VoxelState::kOccupied);
  }
}

TEST_F(MapfusedTest, RaysFindTheFirstOccupiedVoxel) {
  const int64_t id = WallMap(*this, CreateMap("wall", 0.1));
  json r = PostJson(MapPath(id, "/query/rays"),
                    {{"rays",
                      {{{"origin", {0.05, 0.05, 0.05}}, {"direction", {1, 0, 0}}, {"max_range_m", 10}},
                       {{"origin", {0.05, 0.05, 0.05}}, {"direction", {-1, 0, 0}}, {"max_range_m", 1}},
                       {{"origin", {0.05, 0.05, 0.05}}, {"direction", {0, 0, 1}}, {"max_range_m", 5}}}},
                     {"ignore_unknown", false}});
  ASSERT_EQ(r["results"].size(), 3u);
  EXPECT_TRUE(r["results"][0]["hit"]);
  EXPECT_NEAR(r["results"][0]["point"][0].get<double>(), 2.05, 1e-6);
  EXPECT_NEAR(r["results"][0]["distance_m"].get<double>(), 2.0, 1e-6);
  EXPECT_EQ(r["results"][0]["stopped"], "occupied");
  EXPECT_FALSE(r["results"][1]["hit"]);
  EXPECT_EQ(r["results"][1]["stopped"], "unknown");  // nothing was seen behind the sensor
}

TEST_F(MapfusedTest, SegmentsCountWallCrossings) {
  const int64_t id = WallMap(*this, CreateMap("wall", 0.1));
  json r = PostJson(MapPath(id, "/query/segments"),
                    {{"segments", {{{"from", {0.05, 0.05, 0.05}}, {"to", {3.05, 0.05, 0.05}}}}}});
  const json& s = r["results"][0];
  EXPECT_EQ(s["occupied"], 1);
  EXPECT_EQ(s["occupied_runs"], 1);
  EXPECT_NEAR(s["occupied_length_m"].get<double>(), 0.1, 1e-9);
  EXPECT_EQ(s["free"], 20);
  EXPECT_EQ(s["unknown"], 10);
  EXPECT_NEAR(s["length_m"].get<double>(), 3.0, 1e-9);
}

TEST_F(MapfusedTest, VoxelsInABox) {
  const int64_t id = WallMap(*this, CreateMap("wall", 0.1));
  json all = Json(http().Get(MapPath(id, "/voxels?bbox=1.9,-2,-2,2.2,2,2&state=occupied")));
  EXPECT_FALSE(all["truncated"]);
  ASSERT_GT(all["count"].get<int>(), 100);
  for (const auto& v : all["voxels"]) {
    EXPECT_EQ(v["state"], "occupied");
    EXPECT_NEAR(v["center"][0].get<double>(), 2.05, 1e-6);
  }
  json limited = Json(http().Get(MapPath(id, "/voxels?bbox=1.9,-2,-2,2.2,2,2&limit=5")));
  EXPECT_EQ(limited["count"], 5);
  EXPECT_TRUE(limited["truncated"]);
  json none = Json(http().Get(MapPath(id, "/voxels?bbox=10,10,10,11,11,11")));
  EXPECT_EQ(none["count"], 0);
  ExpectError(http().Get(MapPath(id, "/voxels?bbox=1,2,3")), 400, "invalid_parameter");
  ExpectError(http().Get(MapPath(id, "/voxels?bbox=2,2,2,1,1,1")), 400, "invalid_parameter");
  ExpectError(http().Get(MapPath(id, "/voxels?state=maybe")), 400, "invalid_parameter");
}

TEST_F(MapfusedTest, GridInMapServerConventions) {
  const int64_t id = WallMap(*this, CreateMap("wall", 0.1));
  json g = Json(http().Get(MapPath(id, "/grid?z_min=-0.2&z_max=0.2&format=json")));
  const int w = g["width"], h = g["height"];
  ASSERT_GT(w, 0);
  const double ox = g["origin"][0], oy = g["origin"][1];
  auto cell = [&](double x, double y) {
    const int col = static_cast<int>(std::floor((x - ox) / 0.1)), row = static_cast<int>(std::floor((y - oy) / 0.1));
    return g["data"][row * w + col].get<int>();
  };
  EXPECT_EQ(cell(2.05, 0.05), 100);
  EXPECT_EQ(cell(1.05, 0.05), 0);

  auto pgm = http().Get(MapPath(id, "/grid?z_min=-0.2&z_max=0.2&format=pgm"));
  const std::string header = "P5\n" + std::to_string(w) + " " + std::to_string(h) + "\n255\n";
  ASSERT_EQ(pgm.body.substr(0, header.size()), header);
  ASSERT_EQ(pgm.body.size(), header.size() + static_cast<size_t>(w * h));
  // Top row of the image is the highest y.
  const int col = static_cast<int>(std::floor((2.05 - ox) / 0.1)), row = static_cast<int>(std::floor((0.05 - oy) / 0.1));
  EXPECT_EQ(static_cast<unsigned char>(pgm.body[header.size() + (h - 1 - row) * w + col]), 0);
  EXPECT_EQ(static_cast<unsigned char>(pgm.body[header.size() + (h - 1 - row) * w + col - 10]), 254);

  auto yaml = http().Get(MapPath(id, "/grid?format=yaml"));
  EXPECT_NE(yaml.body.find("resolution: 0.1"), std::string::npos);
  EXPECT_NE(yaml.body.find("negate: 0"), std::string::npos);
  EXPECT_NE(yaml.body.find("origin: ["), std::string::npos);

  auto png = http().Get(MapPath(id, "/grid?z_min=-0.2&z_max=0.2&format=png"));
  ASSERT_GT(png.body.size(), 24u);
  EXPECT_EQ(png.body.substr(1, 3), "PNG");
  auto be32 = [&](size_t at) {
    return (static_cast<unsigned char>(png.body[at]) << 24) | (static_cast<unsigned char>(png.body[at + 1]) << 16) |
           (static_cast<unsigned char>(png.body[at + 2]) << 8) | static_cast<unsigned char>(png.body[at + 3]);
  };
  EXPECT_EQ(be32(16), w);
  EXPECT_EQ(be32(20), h);
  ExpectError(http().Get(MapPath(id, "/grid?format=gif")), 400, "invalid_parameter");
  ExpectError(http().Get(MapPath(id, "/grid?z_min=1&z_max=0")), 400, "invalid_parameter");

  // values=percent: the column's most occupied leaf's probability. One scan: hits at prob_hit 0.7,
  // the cells its rays crossed at prob_miss 0.4; the same cells known as in the trinary grid.
  json p = Json(http().Get(MapPath(id, "/grid?z_min=-0.2&z_max=0.2&format=json&values=percent")));
  ASSERT_EQ(p["width"], w);
  ASSERT_EQ(p["height"], h);
  const json trinary = g["data"];
  g = p;
  EXPECT_EQ(cell(2.05, 0.05), 70);
  EXPECT_EQ(cell(1.05, 0.05), 40);
  for (size_t i = 0; i < trinary.size(); ++i) {
    const int t = trinary[i], v = p["data"][i];
    ASSERT_EQ(t == -1, v == -1) << i;
    if (t != -1) ASSERT_EQ(t == 100, v > 50) << i;
  }
  ExpectError(http().Get(MapPath(id, "/grid?format=png&values=percent")), 400, "invalid_parameter");
  ExpectError(http().Get(MapPath(id, "/grid?values=odds")), 400, "invalid_parameter");
}

// ---- malformed input ----

TEST_F(MapfusedTest, QueriesRejectBadInput) {
  const int64_t id = WallMap(*this, CreateMap("wall", 0.1));
  ExpectError(http().Post(MapPath(id, "/query/points"), R"({"points":[[1,2,3]],"version":9})"), 404,
              "version_not_found");
  ExpectError(http().Post(MapPath(id, "/query/points"), R"({"points":[[1,2]]})"), 400, "invalid_field");
  ExpectError(http().Post(MapPath(id, "/query/points"), R"({"pts":[]})"), 400, "unknown_field");
  ExpectError(http().Post(MapPath(id, "/query/points"), std::string(7, 'x'), "application/octet-stream"), 400,
              "invalid_binary");
  ExpectError(http().Post(MapPath(id, "/query/rays"), R"({"rays":[{"origin":[0,0,0],"direction":[0,0,0]}]})"), 400,
              "invalid_field");
  ExpectError(http().Post(MapPath(id, "/query/rays"),
                          R"({"rays":[{"origin":[0,0,0],"direction":[1,0,0],"max_range_m":0}]})"),
              400, "invalid_field");
  ExpectError(http().Post(MapPath(id, "/query/rays"), R"({"rays":{}})"), 400, "invalid_field");
  ExpectError(http().Post(MapPath(id, "/query/segments"), R"({"segments":[{"from":[0,0,0]}]})"), 400, "invalid_field");
  ExpectError(http().Post(MapPath(id, "/query/segments"), R"({"segments":[{"from":[0,0,0],"to":[1e9,0,0]}]})"), 400,
              "out_of_bounds");
  ExpectError(http().Post(MapPath(id, "/octomap"), "garbage", "application/octet-stream"), 400, "invalid_octomap");
  ExpectError(http().Post(MapPath(id, "/octomap"), "# Octomap OcTree binary file\nid OcTree\nsize 99\nres 0.1\ndata\n\x03",
                          "application/octet-stream"),
              400, "invalid_octomap");
  EXPECT_EQ(Json(http().Get(MapPath(id)))["version"], 1);  // unchanged
}

TEST_F(MapfusedTest, ImportWithOtherResolutionIsRefused) {
  const auto path = MAPFUSE_REQUIRE_DATA("octomap-samples/geb079.bt");
  const int64_t id = CreateMap("five-cm", 0.05);
  ExpectError(http().Post(MapPath(id, "/octomap"), ReadFile(path), "application/octet-stream"), 400,
              "resolution_mismatch");
  EXPECT_EQ(Json(http().Get(MapPath(id)))["version"], 0);
}

}  // namespace
}  // namespace mapfuse::e2e
