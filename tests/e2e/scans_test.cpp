// Inserting scans over HTTP in every form, checked against stock OctoMap on the same input.
#include <octomap/OcTree.h>
#include <pcl/io/pcd_io.h>
#include <pcl/point_types.h>

#include <cstdio>
#include <fstream>

#include "e2e_fixture.h"

namespace mapfuse::e2e {
namespace {

octomap::OcTree StockTree(double resolution) {
  octomap::OcTree tree(resolution);  // OctoMap's default sensor model, as the maps here
  return tree;
}

// Every leaf of `map` equals the stock tree's (key, depth, log-odds), and the tree sizes agree.
void ExpectSameAsStock(const core::OccupancyMap& map, const octomap::OcTree& stock) {
  const auto& ours = map.tree();
  ASSERT_EQ(ours.size(), stock.size());
  ASSERT_EQ(ours.getNumLeafNodes(), stock.getNumLeafNodes());
  auto a = ours.begin_leafs(), ae = ours.end_leafs();
  auto b = stock.begin_leafs(), be = stock.end_leafs();
  size_t n = 0;
  for (; a != ae && b != be; ++a, ++b, ++n) {
    ASSERT_EQ(a.getKey(), b.getKey()) << "leaf " << n;
    ASSERT_EQ(a.getDepth(), b.getDepth()) << "leaf " << n;
    ASSERT_EQ(a->getLogOdds(), b->getLogOdds()) << "leaf " << n;
  }
  EXPECT_TRUE(a == ae && b == be);
}

octomap::Pointcloud ToOctomap(const core::Points3f& points) {
  octomap::Pointcloud cloud;
  for (const auto& p : points) cloud.push_back(p.x(), p.y(), p.z());
  return cloud;
}

TEST_F(MapfusedTest, JsonScanClearsFreeSpaceAndMarksEndPoints) {
  const int64_t id = CreateMap("lab", 0.1);
  json r = PostJson(MapPath(id, "/scans"), {{"origin", {0, 0, 0}}, {"points", {{1.05, 0.05, 0.05}}}});
  EXPECT_EQ(r["version"], 1);
  EXPECT_EQ(r["points"], 1);
  json q = PostJson(MapPath(id, "/query/points"), {{"points", {{1.05, 0.05, 0.05}, {0.55, 0.05, 0.05}, {3, 3, 3}}}});
  EXPECT_EQ(q["version"], 1);
  EXPECT_EQ(q["results"][0]["state"], "occupied");
  EXPECT_NEAR(q["results"][0]["probability"].get<double>(), 0.7, 1e-6);
  EXPECT_EQ(q["results"][1]["state"], "free");
  EXPECT_NEAR(q["results"][1]["probability"].get<double>(), 0.4, 1e-6);
  EXPECT_EQ(q["results"][2]["state"], "unknown");
  EXPECT_DOUBLE_EQ(q["results"][2]["probability"].get<double>(), 0.5);
}

TEST_F(MapfusedTest, MaxRangeClipsRaysAndSkipsFarEndPoints) {
  const int64_t id = CreateMap("lab", 0.1);
  PostJson(MapPath(id, "/scans"), {{"origin", {0, 0, 0}}, {"points", {{5.05, 0.05, 0.05}}}, {"max_range_m", 2.0}});
  json q = PostJson(MapPath(id, "/query/points"), {{"points", {{5.05, 0.05, 0.05}, {1.55, 0.05, 0.05}, {2.55, 0.05, 0.05}}}});
  EXPECT_EQ(q["results"][0]["state"], "unknown");
  EXPECT_EQ(q["results"][1]["state"], "free");
  EXPECT_EQ(q["results"][2]["state"], "unknown");
}

TEST_F(MapfusedTest, BinaryScansMatchStockInsertPointCloud) {
  const double resolution = 0.05;
  const int64_t id = CreateMap("room", resolution);
  octomap::OcTree stock = StockTree(resolution);
  for (int i = 0; i < 5; ++i) {
    const Eigen::Vector3f origin(0.2f * i - 0.4f, 0.1f * i, 0.0f);
    const core::Points3f scan = RoomScan(i, origin, 20000);
    EXPECT_EQ(InsertBinary(id, scan, origin), static_cast<uint64_t>(i + 1));
    stock.insertPointCloud(ToOctomap(scan), octomap::point3d(origin.x(), origin.y(), origin.z()), -1, false, true);
  }
  ExpectSameAsStock(Fetch(id, resolution), stock);
}

TEST_F(MapfusedTest, RealOfficePcdMatchesStock) {
  const auto path = MAPFUSE_REQUIRE_DATA("pcl-office/office1.pcd");
  const double resolution = 0.05;
  const int64_t id = CreateMap("office", resolution);
  auto r = http().Post(MapPath(id, "/scans?origin=0,0,0"), ReadFile(path), "application/x-pcd");
  ASSERT_EQ(r.status, 200) << r.body;
  json answer = Json(r);
  EXPECT_EQ(answer["points"], 254456);        // SOURCE.md: 254456 valid of 307200
  EXPECT_EQ(answer["skipped_points"], 307200 - 254456);  // the NaN (no depth) pixels
  pcl::PointCloud<pcl::PointXYZ> cloud;
  ASSERT_EQ(pcl::io::loadPCDFile(path.string(), cloud), 0);
  octomap::Pointcloud points;
  for (const auto& p : cloud.points)
    if (std::isfinite(p.x)) points.push_back(p.x, p.y, p.z);
  octomap::OcTree stock = StockTree(resolution);
  stock.insertPointCloud(points, octomap::point3d(0, 0, 0), -1, false, true);
  ExpectSameAsStock(Fetch(id, resolution), stock);
  // The same cloud as PCL writes it in the two other encodings (our PCD reader, not PCL's, reads
  // uploads): the same map.
  pcl::PointCloud<pcl::PointXYZRGB> full;
  ASSERT_EQ(pcl::io::loadPCDFile(path.string(), full), 0);
  for (const bool binary : {false, true}) {
    SCOPED_TRACE(binary ? "binary" : "ascii");
    const std::string file = (::testing::TempDir() + "/office1-") + (binary ? "binary" : "ascii") + ".pcd";
    ASSERT_EQ(pcl::io::savePCDFile(file, full, binary), 0);
    const int64_t again = CreateMap(binary ? "office-binary" : "office-ascii", resolution);
    r = http().Post(MapPath(again, "/scans?origin=0,0,0"), ReadFile(file), "application/x-pcd");
    ASSERT_EQ(r.status, 200) << r.body.substr(0, 300);
    EXPECT_EQ(Json(r)["points"], 254456);
    // PCL's ASCII writer keeps 8 digits: compare with what PCL itself reads back from this file.
    pcl::PointCloud<pcl::PointXYZ> written;
    ASSERT_EQ(pcl::io::loadPCDFile(file, written), 0);
    octomap::Pointcloud written_points;
    for (const auto& p : written.points)
      if (std::isfinite(p.x)) written_points.push_back(p.x, p.y, p.z);
    octomap::OcTree written_stock = StockTree(resolution);
    written_stock.insertPointCloud(written_points, octomap::point3d(0, 0, 0), -1, false, true);
    ExpectSameAsStock(Fetch(again, resolution), written_stock);
    std::remove(file.c_str());
  }
}

TEST_F(MapfusedTest, RealScanDatMatchesStock) {
  const auto path = MAPFUSE_REQUIRE_DATA("octomap-samples/scan.dat.bz2");
  std::FILE* pipe = ::popen(("bzcat '" + path.string() + "'").c_str(), "r");
  ASSERT_NE(pipe, nullptr);
  core::Points3f scan;
  float x, y, z;
  while (std::fscanf(pipe, "%f %f %f", &x, &y, &z) == 3) scan.emplace_back(x, y, z);
  ::pclose(pipe);
  ASSERT_EQ(scan.size(), 88206u);
  const double resolution = 0.1;
  const int64_t id = CreateMap("scan", resolution);
  InsertBinary(id, scan, Eigen::Vector3f::Zero());
  octomap::OcTree stock = StockTree(resolution);
  stock.insertPointCloud(ToOctomap(scan), octomap::point3d(0, 0, 0), -1, false, true);
  ExpectSameAsStock(Fetch(id, resolution), stock);
}

TEST_F(MapfusedTest, PlyCloudIsAccepted) {
  const auto path = MAPFUSE_REQUIRE_DATA("meshes-box/cube_pcl.ply");
  const int64_t id = CreateMap("cube", 0.1);
  // The cube's 24 vertices at (+-1, +-1, +-1), seen from its centre.
  auto r = http().Post(MapPath(id, "/scans?origin=0.05,0.05,0.05"), ReadFile(path), "application/x-ply");
  ASSERT_EQ(r.status, 200) << r.body;
  EXPECT_EQ(Json(r)["points"], 24);
  json q = PostJson(MapPath(id, "/query/points"), {{"points", {{1.0, 1.0, 1.0}, {0.5, 0.5, 0.5}}}});
  EXPECT_EQ(q["results"][0]["state"], "occupied");
  EXPECT_EQ(q["results"][1]["state"], "free");
}

TEST_F(MapfusedTest, ScanThatChangesNothingKeepsTheVersion) {
  const int64_t id = CreateMap("lab", 0.1);
  PostJson(MapPath(id, "/scans"), {{"origin", {0, 0, 0}}, {"points", {{1.05, 0.05, 0.05}}}});
  json empty = PostJson(MapPath(id, "/scans"), {{"origin", {0, 0, 0}}, {"points", json::array()}});
  EXPECT_EQ(empty["version"], 1);
  EXPECT_EQ(empty["changed_leaves"], 0);
}

// ---- malformed input ----

class RejectedScans : public MapfusedTest {
 protected:
  void SetUp() override {
    MapfusedTest::SetUp();
    id_ = CreateMap("lab", 0.1);
    PostJson(MapPath(id_, "/scans"), {{"origin", {0, 0, 0}}, {"points", {{1.05, 0.05, 0.05}}}});
    before_ = http().Get(MapPath(id_, "/octomap.ot")).body;
  }
  // A rejected request changes nothing: same version, same tree.
  void TearDown() override {
    EXPECT_EQ(Json(http().Get(MapPath(id_)))["version"], 1);
    EXPECT_EQ(http().Get(MapPath(id_, "/octomap.ot")).body, before_);
    EXPECT_EQ(Json(http().Get(MapPath(id_, "/versions")))["versions"].size(), 2u);
  }
  int64_t id_ = 0;
  std::string before_;
};

TEST_F(RejectedScans, JsonErrors) {
  const std::string scans = MapPath(id_, "/scans");
  ExpectError(http().Post(scans, R"({"origin":[0,0,0],"points":[[1,2]]})"), 400, "invalid_field");
  ExpectError(http().Post(scans, R"({"origin":[0,0],"points":[]})"), 400, "invalid_field");
  ExpectError(http().Post(scans, R"({"points":[[1,2,3]]})"), 400, "invalid_field");
  ExpectError(http().Post(scans, R"({"origin":[0,0,0],"points":[[1,"a",3]]})"), 400, "invalid_field");
  ExpectError(http().Post(scans, R"({"origin":[0,0,0],"points":[[1,2,3]],"max_range_m":-1})"), 400, "invalid_field");
  ExpectError(http().Post(scans, R"({"origin":[0,0,0],"points":[[1,2,3]],"extra":1})"), 400, "unknown_field");
  ExpectError(http().Post(scans, R"({"origin":[0,0,0],"points":[[1e6,0,0]]})"), 400, "out_of_bounds");
  ExpectError(http().Post(scans, R"({"origin":[0,0,0],"points":[[1,2,3]],)"), 400, "invalid_json");
  ExpectError(http().Post(scans, R"({"origin":[0,0,0],"points":[[NaN,2,3]]})"), 400, "invalid_json");
}

TEST_F(RejectedScans, BinaryErrors) {
  const std::string scans = MapPath(id_, "/scans?origin=0,0,0");
  ExpectError(http().Post(scans, std::string(13, '\0'), "application/octet-stream"), 400, "invalid_binary");
  core::Points3f nan_points = {{1, 0, 0}, {std::nanf(""), 0, 0}};
  ExpectError(http().Post(scans, Floats(nan_points), "application/octet-stream"), 400, "invalid_points");
  core::Points3f inf_points = {{INFINITY, 0, 0}};
  ExpectError(http().Post(scans, Floats(inf_points), "application/octet-stream"), 400, "invalid_points");
  ExpectError(http().Post(MapPath(id_, "/scans"), Floats({{1, 0, 0}}), "application/octet-stream"), 400,
              "invalid_parameter");
  ExpectError(http().Post(MapPath(id_, "/scans?origin=0,nan,0"), Floats({{1, 0, 0}}), "application/octet-stream"),
              400, "invalid_parameter");
  ExpectError(http().Post(scans, "abc", "image/jpeg"), 415, "unsupported_media_type");
}

TEST_F(RejectedScans, UnreadableCloudFiles) {
  const std::string scans = MapPath(id_, "/scans?origin=0,0,0");
  ExpectError(http().Post(scans, "", "application/x-pcd"), 400, "invalid_cloud");
  ExpectError(http().Post(scans, "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nPOINTS 5\nDATA binary\n\x01", "application/x-pcd"),
              400, "invalid_cloud");
  ExpectError(http().Post(scans, "ply\nformat binary_little_endian 1.0\nelement vertex 1000\nend_header\n", "application/x-ply"),
              400, "invalid_cloud");
}

}  // namespace
}  // namespace mapfuse::e2e
