// Start fast (issue 11): mapfused listens before the stored maps are restored; /healthz says live,
// /readyz ready; until a map is restored every route on it answers 503 map_loading with
// Retry-After, never a 404 or an empty map. The restore is held at a gate file
// (--load-gate-file, a test hook), so each window is observed without depending on timing.

#include <chrono>
#include <filesystem>
#include <fstream>
#include <functional>
#include <map>
#include <stdexcept>
#include <thread>

#include "e2e_fixture.h"
#include "testing/exec_sql.h"
#include "testing/ws_client.h"

namespace mapfuse::e2e {
namespace {

using testing::ExecSql;

constexpr double kResolutionM = 0.05;
constexpr int kScanPoints = 3000;
constexpr int kScansPerMap = 3;
// Only a bound for a hang: every wait below ends on a state the server reports, not on a time.
constexpr auto kHangBound = std::chrono::seconds(60);

/// What a map answered before the restart, to compare with after.
struct Snapshot {
  std::string octomap;  // GET octomap.ot
  std::string points;   // POST query/points
  uint64_t version = 0;
  size_t versions = 0;  // GET versions
};

class StartupTest : public MapfusedTest {
 public:
  void SetUp() override { Start({}); }

 protected:
  std::filesystem::path Gate() const { return server_->dir() / "load.gate"; }
  /// Lets the background restore start its first `maps` maps (counted from the restart).
  void OpenGate(int maps) {
    const std::filesystem::path temporary = Gate().string() + ".tmp";
    {
      std::ofstream out(temporary, std::ios::trunc);
      out << maps << '\n';
    }
    std::filesystem::rename(temporary, Gate());  // the loader never reads half a number
  }
  /// Restarts with the restore held at the gate (nothing restored), waiting only for /healthz.
  void RestartGated(std::vector<std::string> extra = {}) {
    OpenGate(0);
    std::vector<std::string> args = {"--load-gate-file", Gate().string()};
    args.insert(args.end(), extra.begin(), extra.end());
    server().Restart(args, testing::StartWait::kListening);
    Reconnect();
  }

  int64_t MakeMap(const std::string& name, int seed) {
    const int64_t id = CreateMap(name, kResolutionM);
    for (int i = 0; i < kScansPerMap; ++i) {
      const Eigen::Vector3f origin(0.1f * static_cast<float>(i), 0.05f * static_cast<float>(seed % 3), 0.0f);
      InsertBinary(id, RoomScan(seed * 10 + i, origin, kScanPoints), origin);
    }
    return id;
  }

  static std::string PointsQuery() { return R"({"points":[[0,0,0],[1,1,0.5],[2.9,2.4,1.4],[-2.5,-2,0.2]]})"; }

  Snapshot Take(int64_t id) {
    Snapshot s;
    auto octomap = http().Get(MapPath(id, "/octomap.ot"));
    EXPECT_EQ(octomap.status, 200) << octomap.body.substr(0, 200);
    s.octomap = octomap.body;
    auto points = http().Post(MapPath(id, "/query/points"), PointsQuery());
    EXPECT_EQ(points.status, 200) << points.body.substr(0, 200);
    s.points = points.body;
    s.version = Json(http().Get(MapPath(id)))["version"].get<uint64_t>();
    s.versions = Json(http().Get(MapPath(id, "/versions")))["versions"].size();
    return s;
  }

  void ExpectSame(int64_t id, const Snapshot& before) {
    const Snapshot now = Take(id);
    EXPECT_EQ(now.octomap.size(), before.octomap.size()) << "map " << id;
    EXPECT_TRUE(now.octomap == before.octomap) << "map " << id << ": octomap.ot differs after the restart";
    EXPECT_EQ(now.points, before.points) << "map " << id;
    EXPECT_EQ(now.version, before.version) << "map " << id;
    EXPECT_EQ(now.versions, before.versions) << "map " << id;
  }

  json Readyz(int expected_status) {
    auto r = http().Get("/readyz");
    EXPECT_EQ(r.status, expected_status) << r.body;
    if (expected_status == 503) {
      EXPECT_EQ(r.Header("retry-after"), "1") << "a 503 readyz says when to ask again";
    }
    return Json(r);
  }

  /// Polls /readyz until `done` holds for its body (the state the test waits for is one the gate
  /// lets the server reach); fails after kHangBound only if the server never gets there.
  json WaitForReadyz(const std::function<bool(const json&)>& done) {
    const auto deadline = std::chrono::steady_clock::now() + kHangBound;
    json last;
    while (std::chrono::steady_clock::now() < deadline) {
      last = Json(http().Get("/readyz"));
      if (done(last)) return last;
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
    ADD_FAILURE() << "the server never reached the awaited state; last /readyz: " << last.dump();
    return last;
  }

  json MapEntry(int64_t id) {
    const json list = Json(http().Get("/v1/maps"));  // kept: the loop below reads into it
    for (const json& m : list["maps"]) {
      if (m["id"] == id) return m;
    }
    return json();
  }

  /// Expects 503 map_loading with Retry-After: the map is stored, only not restored yet.
  void ExpectLoading(const testing::HttpResponse& r, const std::string& what) {
    SCOPED_TRACE(what);
    ExpectError(r, 503, "map_loading");
    EXPECT_EQ(r.Header("retry-after"), "1");
  }

  double Metric(const std::string& series) {
    const std::string text = http().Get("/metrics").body;
    const size_t at = text.find("\n" + series + " ");
    if (at == std::string::npos) return -1;
    return std::stod(text.substr(at + series.size() + 2));
  }
};


// ---- the restore window ---------------------------------------------------------------------

TEST_F(StartupTest, ListensAtOnceAndServesEachMapOnceRestoredWithTheSameAnswers) {
  const int64_t a = MakeMap("alpha", 1);
  const int64_t b = MakeMap("bravo", 2);
  const int64_t c = MakeMap("charlie", 3);
  const std::map<int64_t, Snapshot> before = {{a, Take(a)}, {b, Take(b)}, {c, Take(c)}};
  ASSERT_EQ(server().Terminate(), 0);

  RestartGated();
  // Live at once; not ready: nothing restored, the first map in line (the lowest id) is next.
  EXPECT_EQ(http().Get("/healthz").status, 200);
  json ready = Readyz(503);
  EXPECT_EQ(ready["ready"], false);
  EXPECT_EQ(ready["maps"]["total"], 3);
  EXPECT_EQ(ready["maps"]["ready"], 0);
  EXPECT_EQ(ready["maps"]["loading"], 3);
  EXPECT_EQ(ready["maps"]["unavailable"], 0);
  EXPECT_EQ(ready["loading_map"], a);
  EXPECT_EQ(ready["error"]["code"], "not_ready");

  // The list still names every map, each marked loading, with its stored version.
  for (const auto& [id, snapshot] : before) {
    const json entry = MapEntry(id);
    ASSERT_TRUE(entry.is_object()) << "map " << id << " missing from the list";
    EXPECT_EQ(entry["state"], "loading");
    EXPECT_EQ(entry["version"], snapshot.version);
    EXPECT_FALSE(entry.contains("stats"));
  }
  EXPECT_EQ(MapEntry(a)["name"], "alpha");
  const json direct = Json(http().Get(MapPath(b)));
  EXPECT_EQ(direct["state"], "loading");
  EXPECT_EQ(direct["name"], "bravo");

  // Every route touching a map not restored: 503 map_loading, never 404 or an empty map.
  ExpectLoading(http().Get(MapPath(b, "/octomap.ot")), "octomap.ot");
  ExpectLoading(http().Get(MapPath(b, "/octomap.bt")), "octomap.bt");
  ExpectLoading(http().Get(MapPath(b, "/cloud.pcd")), "cloud.pcd");
  ExpectLoading(http().Get(MapPath(b, "/voxels")), "voxels");
  ExpectLoading(http().Get(MapPath(b, "/grid?z=0.5")), "grid");
  ExpectLoading(http().Get(MapPath(b, "/versions")), "versions");
  ExpectLoading(http().Get(MapPath(b, "/diff?from=0&to=1")), "diff");
  ExpectLoading(http().Get(MapPath(b, "/sessions")), "sessions");
  ExpectLoading(http().Get(MapPath(b, "/initial-guess")), "initial-guess");
  ExpectLoading(http().Post(MapPath(b, "/query/points"), PointsQuery()), "query/points");
  ExpectLoading(
      http().Post(MapPath(b, "/query/rays"), R"({"rays":[{"origin":[0,0,0],"direction":[1,0,0]}]})"),
      "query/rays");
  ExpectLoading(http().Post(MapPath(b, "/query/segments"), R"({"segments":[[[0,0,0],[1,0,0]]]})"),
                "query/segments");
  ExpectLoading(http().Patch(MapPath(b), R"({"name":"renamed"})"), "rename");
  ExpectLoading(http().Put(MapPath(b, "/merge"), R"({"strategy":"online","initial_guess":1})"), "merge");
  ExpectLoading(http().Put(MapPath(b, "/sessions/s1/trajectory"), R"({"nodes":[]})"), "refusion");
  ExpectLoading(http().Get(MapPath(b, "/events")), "events");
  const core::Points3f scan = RoomScan(99, Eigen::Vector3f::Zero(), 100);
  ExpectLoading(http().Post(MapPath(b, "/scans?origin=0,0,0"), Floats(scan), "application/octet-stream"),
                "scans");
  try {
    testing::WsClient ws(server().port(), MapPath(b, "/stream"));
    ADD_FAILURE() << "the stream upgrade was accepted on a map not restored";
  } catch (const std::runtime_error& e) {
    const std::string what = e.what();
    EXPECT_NE(what.find("503"), std::string::npos) << what;
    EXPECT_NE(what.find("map_loading"), std::string::npos) << what;
  }
  // An unknown map is still plainly unknown.
  ExpectError(http().Get(MapPath(c + 100, "/octomap.ot")), 404, "map_not_found");

  // A map created during the restore serves at once (and is counted ready).
  const int64_t d = CreateMap("delta", kResolutionM);
  EXPECT_GT(d, c);
  EXPECT_EQ(InsertBinary(d, scan, Eigen::Vector3f::Zero()), 1u);
  // ...and a route of a served map that reads one not restored says so too.
  ExpectLoading(http().Get(MapPath(d, "/compare?reference=" + std::to_string(b))), "compare");
  ready = Readyz(503);
  EXPECT_EQ(ready["maps"]["total"], 4);
  EXPECT_EQ(ready["maps"]["ready"], 1);
  EXPECT_EQ(ready["maps"]["loading"], 3);
  EXPECT_EQ(Metric("mapfuse_maps_by_state{state=\"loading\"}"), 3);
  EXPECT_EQ(Metric("mapfuse_maps_by_state{state=\"ready\"}"), 1);
  EXPECT_EQ(Metric("mapfuse_ready"), 0);

  // A request for a map not restored moves it to the front: bravo's did, now charlie's.
  EXPECT_EQ(Readyz(503)["loading_map"], b);
  ExpectLoading(http().Get(MapPath(c, "/voxels")), "voxels of charlie");
  EXPECT_EQ(Readyz(503)["loading_map"], c);
  OpenGate(1);
  ready = WaitForReadyz([](const json& r) { return r["maps"]["ready"] == 2; });
  EXPECT_EQ(ready["ready"], false);
  EXPECT_EQ(ready["loading_map"], b);  // the one asked for before
  EXPECT_EQ(MapEntry(c)["state"], "ready");
  ExpectSame(c, before.at(c));
  ExpectLoading(http().Get(MapPath(a, "/octomap.ot")), "alpha still held");

  // Deleting a map still queued: at once, and it is gone for good.
  EXPECT_EQ(http().Delete(MapPath(b)).status, 204);
  ExpectError(http().Get(MapPath(b)), 404, "map_not_found");
  EXPECT_FALSE(MapEntry(b).is_object());
  ready = Readyz(503);
  EXPECT_EQ(ready["maps"]["total"], 3);
  EXPECT_EQ(ready["maps"]["loading"], 1);
  EXPECT_EQ(ready["loading_map"], a);

  OpenGate(100);
  ready = WaitForReadyz([](const json& r) { return r["ready"] == true; });
  EXPECT_EQ(Readyz(200)["maps"], json({{"total", 3}, {"ready", 3}, {"loading", 0}, {"unavailable", 0}}));
  EXPECT_FALSE(ready.contains("loading_map"));
  EXPECT_EQ(Metric("mapfuse_ready"), 1);
  EXPECT_EQ(Metric("mapfuse_maps_by_state{state=\"loading\"}"), 0);
  ExpectSame(a, before.at(a));
  ExpectSame(c, before.at(c));
  EXPECT_EQ(MapEntry(a)["state"], "ready");
  // Restored maps take writes again.
  EXPECT_EQ(InsertBinary(a, scan, Eigen::Vector3f::Zero()), before.at(a).version + 1);

  // The delete held: bravo stays gone after another start (without the gate).
  server().Restart(std::vector<std::string>{});
  Reconnect();
  ExpectError(http().Get(MapPath(b)), 404, "map_not_found");
  EXPECT_EQ(Json(http().Get("/v1/maps"))["maps"].size(), 3u);
  ExpectSame(c, before.at(c));
}

TEST_F(StartupTest, ReadyzIsPublicWithAuthOn) {
  MakeMap("alpha", 1);
  ASSERT_EQ(server().Terminate(), 0);
  RestartGated({"--auth", "on"});
  EXPECT_EQ(http().Get("/healthz").status, 200);
  const json ready = Readyz(503);
  EXPECT_EQ(ready["maps"]["total"], 1);
  // What a public route tells: counts and an id, no names.
  EXPECT_EQ(ready.dump().find("alpha"), std::string::npos) << ready.dump();
  EXPECT_EQ(http().Get("/v1/maps").status, 401);
  OpenGate(1);
  WaitForReadyz([](const json& r) { return r["ready"] == true; });
  Readyz(200);
}

TEST_F(StartupTest, ACorruptMapIsQuarantinedByTheBackgroundRestoreWhileTheOthersServe) {
  const int64_t bad = MakeMap("bad", 1);
  const int64_t good = MakeMap("good", 2);
  const Snapshot good_before = Take(good);
  ASSERT_EQ(server().Terminate(), 0);
  // Every stored change set and snapshot of it, whatever the snapshot policy stored.
  ExecSql(server().db_path(), "UPDATE versions SET diff = x'deadbeef' WHERE map_id = " + std::to_string(bad));
  ExecSql(server().db_path(),
          "UPDATE snapshots SET data = x'deadbeef' WHERE version > 0 AND map_id = " + std::to_string(bad));

  RestartGated();
  ExpectLoading(http().Get(MapPath(bad, "/octomap.ot")), "not tried yet");
  OpenGate(2);
  const json ready = WaitForReadyz([](const json& r) { return r["ready"] == true; });
  // Ready: the restore is over; the map that failed is counted, not waited for.
  EXPECT_EQ(ready["maps"], json({{"total", 2}, {"ready", 1}, {"loading", 0}, {"unavailable", 1}}));
  ExpectError(http().Get(MapPath(bad, "/octomap.ot")), 503, "map_unavailable");
  EXPECT_EQ(MapEntry(bad)["state"], "unavailable");
  EXPECT_EQ(MapEntry(bad)["error"]["code"], "storage_error");
  ExpectSame(good, good_before);
  EXPECT_EQ(Metric("mapfuse_maps_by_state{state=\"unavailable\"}"), 1);
  EXPECT_NE(server().stderr_text().find("cannot be loaded and is unavailable"), std::string::npos);
}

// ---- stopping during the restore --------------------------------------------------------------

TEST_F(StartupTest, SigtermDuringTheRestoreExitsCleanlyAndTheNextStartRestoresEverything) {
  const int64_t a = MakeMap("alpha", 1);
  const int64_t b = MakeMap("bravo", 2);
  const Snapshot a_before = Take(a), b_before = Take(b);
  ASSERT_EQ(server().Terminate(), 0);

  // Held before the first map.
  RestartGated();
  EXPECT_EQ(Readyz(503)["maps"]["ready"], 0);
  EXPECT_EQ(server().Terminate(), 0);  // exit code 0: a clean shutdown, the loader joined

  // Held between the two maps.
  RestartGated();
  OpenGate(1);
  WaitForReadyz([](const json& r) { return r["maps"]["ready"] == 1; });
  ExpectSame(a, a_before);
  EXPECT_EQ(server().Terminate(), 0);

  server().Restart(std::vector<std::string>{});  // without the gate
  Reconnect();
  ExpectSame(a, a_before);
  ExpectSame(b, b_before);
}

TEST_F(StartupTest, KillDuringTheRestoreThenRestartGivesByteIdenticalMaps) {
  const int64_t a = MakeMap("alpha", 1);
  const int64_t b = MakeMap("bravo", 2);
  const int64_t c = MakeMap("charlie", 3);
  const std::map<int64_t, Snapshot> before = {{a, Take(a)}, {b, Take(b)}, {c, Take(c)}};
  ASSERT_EQ(server().Terminate(), 0);

  RestartGated();
  OpenGate(1);
  WaitForReadyz([](const json& r) { return r["maps"]["ready"] == 1; });
  // A write to the restored map, then kill -9 with the others still loading.
  const Eigen::Vector3f origin(0.2f, 0.1f, 0.0f);
  const uint64_t written = InsertBinary(a, RoomScan(77, origin, kScanPoints), origin);
  EXPECT_EQ(written, before.at(a).version + 1);
  const Snapshot a_written = Take(a);
  EXPECT_EQ(server().Kill(), 128 + 9);

  server().Restart(std::vector<std::string>{});  // without the gate
  Reconnect();
  ExpectSame(a, a_written);
  ExpectSame(b, before.at(b));
  ExpectSame(c, before.at(c));
}

// ---- the old order, on request ------------------------------------------------------------------

TEST_F(StartupTest, BeforeListeningRestoresEveryMapBeforeTheServerListens) {
  const int64_t a = MakeMap("alpha", 1);
  const Snapshot a_before = Take(a);
  ASSERT_EQ(server().Terminate(), 0);
  // The gate is a hook of the background restore only: here it must not hold anything.
  OpenGate(0);
  server().Restart({"--map-loading", "before-listening", "--load-gate-file", Gate().string()},
                   testing::StartWait::kListening);
  Reconnect();
  EXPECT_EQ(Readyz(200)["maps"]["ready"], 1);
  ExpectSame(a, a_before);
}

}  // namespace
}  // namespace mapfuse::e2e
