// Issue 9's crashes and unbounded work, each as a regression test against a real mapfused: the
// attack gets its status and stable error code, the server stays up, the map is unchanged, and
// after an import attack the database still loads on restart.
#include <cmath>
#include <cstring>
#include <limits>
#include <sstream>
#include <string>

#include "e2e_fixture.h"
#include "stream_fixture.h"
#include "testing/ws_client.h"

namespace mapfuse::e2e {
namespace {

constexpr double kResolution = 0.05;

class HardeningTest : public MapfusedTest {
 protected:
  // A map with a small scan in it (version 1).
  int64_t SmallMap(const std::string& name) {
    const int64_t id = CreateMap(name, kResolution);
    core::Points3f wall;
    for (float y = -0.5f; y <= 0.5f; y += 0.05f) wall.emplace_back(1.0f, y, 0.2f);
    InsertBinary(id, wall, Eigen::Vector3f::Zero());
    return id;
  }

  struct MapState {
    uint64_t version = 0;
    uint64_t leaves = 0;
    bool operator==(const MapState&) const = default;
  };
  MapState StateOf(int64_t id) {
    auto r = http().Get(MapPath(id));
    EXPECT_EQ(r.status, 200) << r.body.substr(0, 300);
    const json j = Json(r);
    return {j.value("version", uint64_t{0}),
            j.contains("stats") ? j["stats"].value("leaves", uint64_t{0}) : 0};
  }

  void ExpectAlive() { EXPECT_EQ(http().Get("/healthz").status, 200) << server().stderr_text(); }
};

std::string OtHeader(uint64_t size) {
  std::ostringstream s;
  s << "# Octomap OcTree file\nid OcTree\nsize " << size << "\nres " << kResolution << "\ndata\n";
  return s.str();
}
void OtNode(std::string& out, float log_odds, uint8_t children) {
  char bytes[4];
  std::memcpy(bytes, &log_odds, 4);
  out.append(bytes, 4);
  out.push_back(static_cast<char>(children));
}
std::string OtChain(uint64_t nodes) {
  std::string file = OtHeader(nodes);
  for (uint64_t i = 0; i < nodes; ++i) OtNode(file, 1.0f, i + 1 < nodes ? 1 : 0);
  return file;
}
std::string BtChain(uint64_t inner) {
  std::ostringstream s;
  s << "# Octomap OcTree binary file\nid OcTree\nsize " << inner + 1 << "\nres " << kResolution << "\ndata\n";
  std::string file = s.str();
  for (uint64_t i = 0; i < inner; ++i) {
    file.push_back(static_cast<char>(i + 1 < inner ? 0x03 : 0x02));
    file.push_back(0);
  }
  return file;
}
std::string OtWithValue(float value) {
  std::string file = OtHeader(2);
  OtNode(file, 0.5f, 1);
  OtNode(file, value, 0);
  return file;
}

// Points `distance_m` from the origin in every direction (a 48 KB scan at 4 000 points).
core::Points3f FarScan(int n, float distance_m) {
  core::Points3f points;
  for (int i = 0; i < n; ++i) {
    const float a = 6.2831853f * static_cast<float>(i) / static_cast<float>(n);
    const float b = 0.6f * std::sin(0.37f * static_cast<float>(i));
    points.emplace_back(distance_m * std::cos(a) * std::cos(b), distance_m * std::sin(a) * std::cos(b),
                        distance_m * std::sin(b));
  }
  return points;
}

// Points near the eight corners of the representable volume: each ray crosses some 96 000 voxels.
core::Points3f DiagonalScan(int n) {
  core::Points3f points;
  for (int i = 0; i < n; ++i) {
    const float sx = i & 1 ? 1.0f : -1.0f, sy = i & 2 ? 1.0f : -1.0f, sz = i & 4 ? 1.0f : -1.0f;
    const float d = 1600.0f - 0.01f * static_cast<float>(i);
    points.emplace_back(sx * d, sy * 1600.0f, sz * 1600.0f);
  }
  return points;
}

TEST_F(HardeningTest, SegmentAcrossTheWholeMapAnswersInsteadOfCrashing) {
  const int64_t id = SmallMap("segments");
  const MapState before = StateOf(id);
  const json answer =
      PostJson(MapPath(id, "/query/segments"),
               json::parse(R"({"segments":[{"from":[-1600,-1600,-1600],"to":[1600,1600,1600]}]})"));
  ASSERT_EQ(answer["results"].size(), 1u);
  const json& s = answer["results"][0];
  EXPECT_GT(s["occupied"].get<uint64_t>() + s["free"].get<uint64_t>() + s["unknown"].get<uint64_t>(),
            100'000u);
  ExpectAlive();
  EXPECT_EQ(StateOf(id), before);
}

TEST_F(HardeningTest, SegmentsOverTheRequestVoxelBudgetAre413) {
  const int64_t id = SmallMap("segment-budget");
  json segments = json::array();
  for (int i = 0; i < 1100; ++i)
    segments.push_back({{"from", {-1600, -1600, -1600}}, {"to", {1600, 1600, 1600}}});
  auto r = http().Post(MapPath(id, "/query/segments"), json{{"segments", segments}}.dump());
  ExpectError(r, 413, "query_too_expensive");
  ExpectAlive();
}

TEST_F(HardeningTest, CorruptOctomapImportsAreRefusedAndTheDatabaseStillLoads) {
  const int64_t id = SmallMap("imports");
  const MapState before = StateOf(id);
  const std::string good_ot = [&] {
    auto r = http().Get(MapPath(id, "/octomap.ot"));
    EXPECT_EQ(r.status, 200);
    return r.body;
  }();
  const size_t data = good_ot.find("\ndata\n") + 6;
  std::string flipped = good_ot;
  flipped[data + 4] = static_cast<char>(flipped[data + 4] ^ 0x80);  // the root's child bits
  struct Attack {
    const char* name;
    std::string body;
    int status;
    const char* code;
  };
  const Attack attacks[] = {
      {"nan", OtWithValue(std::numeric_limits<float>::quiet_NaN()), 400, "invalid_octomap"},
      {"inf", OtWithValue(std::numeric_limits<float>::infinity()), 400, "invalid_octomap"},
      {"17 levels .ot", OtChain(18), 400, "invalid_octomap"},
      {"17 levels .bt", BtChain(17), 400, "invalid_octomap"},
      {"100 000 nested .ot", OtChain(100'000), 400, "invalid_octomap"},
      {"100 000 nested .bt", BtChain(100'000), 400, "invalid_octomap"},
      {"half truncated", good_ot.substr(0, data + (good_ot.size() - data) / 2), 400, "invalid_octomap"},
      {"3 data bytes", good_ot.substr(0, data + 3), 400, "invalid_octomap"},
      {"bit flip", flipped, 400, "invalid_octomap"},
      {"trailing bytes", good_ot + "junk", 400, "invalid_octomap"},
      {"4 G nodes declared", OtHeader(4'000'000'000ull), 422, "map_too_large"},
      {"resolution", "# Octomap OcTree file\nid OcTree\nsize 1\nres 0.1\ndata\n" + std::string(5, '\0'), 400,
       "resolution_mismatch"},
  };
  for (const Attack& a : attacks) {
    SCOPED_TRACE(a.name);
    ExpectError(http().Post(MapPath(id, "/octomap"), a.body, "application/octet-stream"), a.status, a.code);
    ExpectAlive();
    EXPECT_EQ(StateOf(id), before);
  }
  server().Restart();
  Reconnect();
  EXPECT_EQ(StateOf(id), before) << server().stderr_text();
  // A valid file still imports (the map's own export: nothing changes).
  auto r = http().Post(MapPath(id, "/octomap"), good_ot, "application/octet-stream");
  EXPECT_EQ(r.status, 200) << r.body;
  EXPECT_EQ(StateOf(id), before);
}

TEST_F(HardeningTest, ValidImportSurvivesARestart) {
  const int64_t source = SmallMap("source");
  const int64_t target = CreateMap("target", kResolution);
  const std::string bt = http().Get(MapPath(source, "/octomap.bt")).body;
  auto r = http().Post(MapPath(target, "/octomap"), bt, "application/octet-stream");
  ASSERT_EQ(r.status, 200) << r.body;
  const MapState imported = StateOf(target);
  EXPECT_GT(imported.leaves, 0u);
  server().Restart();
  Reconnect();
  EXPECT_EQ(StateOf(target), imported) << server().stderr_text();
}

TEST_F(HardeningTest, JsonGridOfFarApartPointsIs413WithTheLimit) {
  // Issue 9: grid?format=json of a 4-point map used 3.7 GB per request.
  const int64_t id = CreateMap("grid", kResolution);
  const core::Points3f corners = {{-100, -100, 0}, {100, 100, 0}, {-100, 100, 0}, {100, -100, 0}};
  for (const auto& p : corners) InsertBinary(id, {p}, p);  // origin at the point: one leaf each
  const MapState before = StateOf(id);
  auto r = http().Get(MapPath(id, "/grid?format=json"));
  ExpectError(r, 413, "grid_too_large");
  EXPECT_NE(r.body.find("4000000"), std::string::npos) << r.body;
  // 4 000 x 4 000 cells are fine as an image.
  EXPECT_EQ(http().Get(MapPath(id, "/grid?format=pgm")).status, 200);
  ExpectAlive();
  EXPECT_EQ(StateOf(id), before);
  const json info = Json(http().Get("/v1/info"));
  EXPECT_EQ(info["limits"]["max_json_grid_cells"], 4'000'000);
}

TEST_F(HardeningTest, ScanThatWouldCreateMillionsOfLeavesIs422AndChangesNothing) {
  // Issue 9: a 48 KB scan (4 000 points far from the origin) created 13.2 M leaves.
  const int64_t id = SmallMap("leaves");
  const MapState before = StateOf(id);
  auto r = http().Post(MapPath(id, "/scans?origin=0,0,0"), Floats(FarScan(4000, 250.0f)),
                       "application/octet-stream");
  ExpectError(r, 422, "too_many_new_leaves");
  ExpectAlive();
  EXPECT_EQ(StateOf(id), before);
  // With a range limit the same scan only clears a small ball: accepted.
  r = http().Post(MapPath(id, "/scans?origin=0,0,0&max_range_m=1.5"), Floats(FarScan(4000, 250.0f)),
                  "application/octet-stream");
  EXPECT_EQ(r.status, 200) << r.body;
}

TEST_F(HardeningTest, ScanWhoseRaysCrossTooManyVoxelsIs413AndChangesNothing) {
  const int64_t id = SmallMap("rays");
  const MapState before = StateOf(id);
  // 8 000 rays to the corners at 5 cm: some 770 M voxel steps, over the 100 M default.
  auto r =
      http().Post(MapPath(id, "/scans?origin=0,0,0"), Floats(DiagonalScan(8000)), "application/octet-stream");
  ExpectError(r, 413, "scan_too_expensive");
  ExpectAlive();
  EXPECT_EQ(StateOf(id), before);
  EXPECT_EQ(Json(http().Get("/v1/info"))["limits"]["max_scan_ray_voxels"], 100'000'000);
}

TEST_F(HardeningTest, StreamedFrameOverTheFusionBudgetIsRefusedAndLaterFramesFuse) {
  server().Restart({"--max-scan-updated-voxels", "100000"});
  Reconnect();
  const int64_t id = SmallMap("stream");
  const MapState before = StateOf(id);
  testing::WsClient ws(server().port(), MapPath(id, "/stream"));
  ws.SendText(json{
      {"op", "hello"},
      {"protocol", 1},
      {"robot", "r"},
      {"pose_source", "client"},
      {"sensors", json::array({{{"id", 0}, {"type", "cloud"}, {"T_base_sensor", {0, 0, 0, 0, 0, 0, 1}}}})},
      {"commit", {{"every_frames", 1}}}}
                  .dump());
  ReceiveOp(ws, "welcome");
  const core::Pose3 T = core::Pose3::Identity();
  ws.SendBinary(Frame(kCloud, 1, 1, 0, CloudPayload(FarScan(2000, 30.0f)), &T));
  const json error = ReceiveOp(ws, "error");
  EXPECT_EQ(error.value("code", ""), "too_many_new_leaves") << error.dump();
  EXPECT_EQ(error.value("seq", uint64_t{0}), 1u) << error.dump();
  EXPECT_EQ(StateOf(id), before);
  core::Points3f wall;
  for (float y = -0.5f; y <= 0.5f; y += 0.05f) wall.emplace_back(2.0f, y, 0.3f);
  ws.SendBinary(Frame(kCloud, 2, 2, 0, CloudPayload(wall), &T));
  const json ack = ReceiveOp(ws, "ack");
  EXPECT_EQ(ack.value("seq", uint64_t{0}), 2u) << ack.dump();
  EXPECT_GT(StateOf(id).version, before.version);
  ExpectAlive();
}

}  // namespace
}  // namespace mapfuse::e2e
