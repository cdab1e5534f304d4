// Versions over HTTP: history, diffs between any two versions, past versions materialised,
// restart restores the latest version byte for byte, and a SIGKILL loses no acknowledged version.
#include <octomap/OcTree.h>
#include <signal.h>

#include <algorithm>
#include <atomic>
#include <map>
#include <random>
#include <thread>

#include "e2e_fixture.h"

namespace mapfuse::e2e {
namespace {

constexpr double kResolution = 0.1;

core::OccupancyMap::Options Options() {
  core::OccupancyMap::Options o;
  o.resolution_m = kResolution;
  return o;
}

std::string Bt(const core::OccupancyMap& map) {
  std::ostringstream out;
  map.tree().writeBinaryConst(out);
  return out.str();
}

std::string Ot(const core::OccupancyMap& map) {
  std::ostringstream out;
  map.WriteFull(out);
  return out.str();
}

Eigen::Vector3f OriginOf(int i) { return Eigen::Vector3f(0.3f * (i % 5) - 0.6f, 0.2f * (i % 3) - 0.2f, 0.05f * (i % 2)); }

class VersionsTest : public MapfusedTest {
 protected:
  // Inserts `n` scans; locals_[v] is the map after version v, built in this process.
  void Build(int n) {
    id_ = CreateMap("history", kResolution);
    locals_.emplace_back(Options());
    for (int i = 0; i < n; ++i) {
      const core::Points3f scan = RoomScan(100 + i, OriginOf(i), 3000);
      ASSERT_EQ(InsertBinary(id_, scan, OriginOf(i)), static_cast<uint64_t>(i + 1));
      locals_.push_back(locals_.back().Clone());
      locals_.back().InsertPointCloud(scan, OriginOf(i));
    }
  }
  int64_t id_ = 0;
  std::vector<core::OccupancyMap> locals_;
};

TEST_F(VersionsTest, HistoryListsEveryVersionWithItsSource) {
  Build(3);
  json v = Json(http().Get(MapPath(id_, "/versions")));
  ASSERT_EQ(v["versions"].size(), 4u);
  EXPECT_EQ(v["versions"][0]["version"], 0);
  EXPECT_EQ(v["versions"][0]["source"]["kind"], "create");
  for (int i = 1; i <= 3; ++i) {
    EXPECT_EQ(v["versions"][i]["version"], i);
    EXPECT_EQ(v["versions"][i]["source"]["kind"], "scan");
    EXPECT_EQ(v["versions"][i]["source"]["points"], 3000);
    EXPECT_GT(v["versions"][i]["changed_leaves"].get<int>(), 0);
  }
  json range = Json(http().Get(MapPath(id_, "/versions?from=2&to=3")));
  EXPECT_EQ(range["versions"].size(), 2u);
}

TEST_F(VersionsTest, PastVersionsAreMaterialisedExactly) {
  Build(6);
  for (uint64_t v = 0; v <= 6; ++v) {
    const core::OccupancyMap fetched = Fetch(id_, kResolution, v);
    EXPECT_TRUE(fetched.DiffTo(locals_[v]).empty()) << "version " << v;
    // Queries at a version answer that version.
    json q = PostJson(MapPath(id_, "/query/points"), {{"points", {{0, 0, 0}}}, {"version", v}});
    EXPECT_EQ(q["version"], v);
  }
}

TEST_F(VersionsTest, DiffBetweenAnyTwoVersionsTurnsOneIntoTheOther) {
  Build(6);
  for (uint64_t from = 0; from <= 6; ++from) {
    for (uint64_t to = 0; to <= 6; ++to) {
      core::OccupancyMap map = locals_[from].Clone();
      map.Apply(FetchDiff(id_, from, to));
      ASSERT_EQ(Bt(map), Bt(locals_[to])) << from << " -> " << to;
      ASSERT_TRUE(map.DiffTo(locals_[to]).empty()) << from << " -> " << to;
    }
  }
  ExpectError(http().Get(MapPath(id_, "/diff?from=0&to=7")), 404, "version_not_found");
  ExpectError(http().Get(MapPath(id_, "/diff?from=0")), 400, "invalid_parameter");
}

TEST_F(VersionsTest, RestartRestoresTheLatestVersionByteForByte) {
  Build(5);
  const std::string bt_before = http().Get(MapPath(id_, "/octomap.bt")).body;
  const std::string ot_before = http().Get(MapPath(id_, "/octomap.ot")).body;
  EXPECT_EQ(server().Terminate(), 0);  // SIGTERM: graceful
  server().Restart();
  Reconnect();
  EXPECT_EQ(http().Get(MapPath(id_, "/octomap.bt")).body, bt_before);
  EXPECT_EQ(http().Get(MapPath(id_, "/octomap.ot")).body, ot_before);
  EXPECT_EQ(Ot(Fetch(id_, kResolution)), Ot(locals_.back()));
  EXPECT_EQ(Json(http().Get(MapPath(id_)))["version"], 5);
}

TEST_F(VersionsTest, SnapshotsKeepRestoreExact) {
  // A tiny snapshot cadence: most versions carry a snapshot, restore starts from the newest one.
  Start({"--snapshot-every-changed-leaves", "5000"});
  Build(6);
  json v = Json(http().Get(MapPath(id_, "/versions")));
  int snapshots = 0;
  for (const auto& version : v["versions"]) snapshots += version["snapshot"].get<bool>() ? 1 : 0;
  EXPECT_GE(snapshots, 2);
  server().Kill();
  server().Restart();
  Reconnect();
  EXPECT_EQ(Bt(Fetch(id_, kResolution)), Bt(locals_.back()));
  for (uint64_t version = 0; version <= 6; ++version) {
    EXPECT_TRUE(Fetch(id_, kResolution, version).DiffTo(locals_[version]).empty()) << version;
  }
}

// ---- long histories (issue 11): snapshots by rebuild work, diffs through them -------------------

constexpr int kLongHistory = 640;  ///< versions after the first large scan
constexpr int kSmallScanPoints = 24;

/// A long history of small scans over one large one: versions 1 (3000 points) .. kLongHistory + 1.
class LongHistoryTest : public MapfusedTest {
 protected:
  void SetUp() override { Start({"--sync", "normal"}); }

  /// Inserts the history; keeps the map built in this process at the versions in `keep`.
  void Build(const std::vector<uint64_t>& keep) {
    id_ = CreateMap("long", kResolution);
    core::OccupancyMap local(Options());
    auto insert = [&](const core::Points3f& scan, const Eigen::Vector3f& origin) {
      const uint64_t v = InsertBinary(id_, scan, origin);
      local.InsertPointCloud(scan, origin);
      if (std::find(keep.begin(), keep.end(), v) != keep.end()) kept_.emplace(v, local.Clone());
      return v;
    };
    ASSERT_EQ(insert(RoomScan(1, OriginOf(0), 3000), OriginOf(0)), 1u);
    for (int i = 1; i <= kLongHistory; ++i) {
      ASSERT_EQ(insert(RoomScan(1000 + i, OriginOf(i), kSmallScanPoints), OriginOf(i)), static_cast<uint64_t>(i + 1));
    }
  }
  uint64_t head() const { return kLongHistory + 1; }

  std::string DiffBody(uint64_t from, uint64_t to) {
    auto r = http().Get(MapPath(id_, "/diff?from=" + std::to_string(from) + "&to=" + std::to_string(to)));
    EXPECT_EQ(r.status, 200) << r.body.substr(0, 200);
    return r.body;
  }

  int64_t id_ = 0;
  std::map<uint64_t, core::OccupancyMap> kept_;
};

TEST_F(LongHistoryTest, SnapshotsFollowTheRebuildWorkNotEveryVersion) {
  Build({});
  json v = Json(http().Get(MapPath(id_, "/versions")));
  ASSERT_EQ(v["versions"].size(), head() + 1);
  std::vector<uint64_t> snapshots;
  for (const auto& version : v["versions"]) {
    if (version["snapshot"].get<bool>()) snapshots.push_back(version["version"].get<uint64_t>());
  }
  // The first scan makes the map: its change set is all of it, a snapshot is due at once. Then
  // small scans: one every few dozen versions, never far apart, never at every version.
  ASSERT_FALSE(snapshots.empty());
  EXPECT_EQ(snapshots.front(), 1u);
  EXPECT_GE(snapshots.size(), 4u);
  EXPECT_LE(snapshots.size(), head() / 8);
  // Under the rule before schema 5 (2 M changed leaves), this history had none but version 0's.
}

TEST_F(LongHistoryTest, DiffsBetweenArbitraryPairsEqualTheExportsDifference) {
  const std::vector<uint64_t> versions = {0, 1, 2, 3, 97, 320, 321, 555, 600, kLongHistory, kLongHistory + 1};
  Build(versions);
  std::map<uint64_t, core::OccupancyMap> exported;
  for (const uint64_t v : versions) {
    exported.emplace(v, Fetch(id_, kResolution, v));
    if (v > 0) {
      EXPECT_EQ(Bt(exported.at(v)), Bt(kept_.at(v))) << "version " << v;  // the past version, byte for byte
    }
  }
  const std::vector<std::pair<uint64_t, uint64_t>> pairs = {
      {1, kLongHistory + 1}, {kLongHistory + 1, 1}, {2, 600},   {600, 2},   {3, 555}, {0, 555},
      {555, 0},              {320, 321},            {321, 320}, {97, 600},  {600, 97}, {1, 2},
      {0, kLongHistory},     {kLongHistory, 3},     {320, 320}, {2, kLongHistory + 1}};
  for (const auto& [from, to] : pairs) {
    const core::ChangeSet served = FetchDiff(id_, from, to);
    ASSERT_EQ(served, exported.at(from).DiffTo(exported.at(to))) << from << " -> " << to;
    core::OccupancyMap map = exported.at(from).Clone();
    map.Apply(served);
    ASSERT_EQ(Bt(map), Bt(exported.at(to))) << from << " -> " << to;
  }
}

TEST_F(LongHistoryTest, RestartAndSigkillServeTheSameBytes) {
  Build({});
  const std::vector<std::pair<uint64_t, uint64_t>> pairs = {{1, head()}, {head(), 2}, {5, 400}, {0, 333}, {300, 301}};
  std::vector<std::string> before;
  for (const auto& [from, to] : pairs) before.push_back(DiffBody(from, to));
  const std::string past_before = http().Get(MapPath(id_, "/octomap.bt?version=250")).body;
  const std::string latest_before = http().Get(MapPath(id_, "/octomap.bt")).body;
  for (const bool kill : {false, true}) {
    if (kill) {
      server().Kill();
    } else {
      EXPECT_EQ(server().Terminate(), 0);
    }
    server().Restart();
    Reconnect();
    for (size_t i = 0; i < pairs.size(); ++i) {
      EXPECT_EQ(DiffBody(pairs[i].first, pairs[i].second), before[i]) << pairs[i].first << " -> " << pairs[i].second;
    }
    EXPECT_EQ(http().Get(MapPath(id_, "/octomap.bt?version=250")).body, past_before);
    EXPECT_EQ(http().Get(MapPath(id_, "/octomap.bt")).body, latest_before);
  }
  // The history goes on after the restarts: new versions land on the same index.
  EXPECT_EQ(InsertBinary(id_, RoomScan(77, OriginOf(3), kSmallScanPoints), OriginOf(3)), head() + 1);
  const core::OccupancyMap a = Fetch(id_, kResolution, 4), b = Fetch(id_, kResolution, head() + 1);
  EXPECT_EQ(FetchDiff(id_, 4, head() + 1), a.DiffTo(b));
}

TEST_F(MapfusedTest, SigkillWhileInsertingLosesNoAcknowledgedVersion) {
  const int64_t id = CreateMap("crash", kResolution);
  std::atomic<uint64_t> acknowledged{0};
  std::atomic<bool> stop{false};
  std::thread writer([&] {
    testing::HttpClient client(server().port(), 10);
    for (int i = 0; !stop; ++i) {
      const core::Points3f scan = RoomScan(500 + i, OriginOf(i), 4000);
      std::ostringstream target;
      target.precision(9);
      target << "/v1/maps/" << id << "/scans?origin=" << OriginOf(i).x() << "," << OriginOf(i).y() << ","
             << OriginOf(i).z();
      try {
        auto r = client.Post(target.str(), Floats(scan), "application/octet-stream");
        if (r.status != 200) break;
        acknowledged = json::parse(r.body)["version"].get<uint64_t>();
      } catch (const std::exception&) {
        break;  // the server died under us
      }
    }
  });
  while (acknowledged < 8) std::this_thread::sleep_for(std::chrono::milliseconds(5));
  server().Kill();
  stop = true;
  writer.join();
  const uint64_t acked = acknowledged;
  server().Restart();
  Reconnect();
  const uint64_t head = Json(http().Get(MapPath(id)))["version"].get<uint64_t>();
  EXPECT_GE(head, acked);      // every acknowledged version is there
  EXPECT_LE(head, acked + 1);  // at most the one in flight, and then whole
  // The stored map is exactly the first `head` scans, no half-written version.
  core::OccupancyMap expected(Options());
  for (uint64_t i = 0; i < head; ++i) expected.InsertPointCloud(RoomScan(500 + static_cast<int>(i), OriginOf(static_cast<int>(i)), 4000), OriginOf(static_cast<int>(i)));
  EXPECT_EQ(Bt(Fetch(id, kResolution)), Bt(expected));
  json versions = Json(http().Get(MapPath(id, "/versions")));
  EXPECT_EQ(versions["versions"].size(), head + 1);
}

TEST_F(MapfusedTest, ReadersAreServedWhileALargeInsertRuns) {
  const int64_t id = CreateMap("busy", 0.05);
  std::atomic<bool> done{false};
  std::thread writer([&] {
    testing::HttpClient client(server().port(), 120);
    for (int i = 0; i < 4; ++i) {
      const core::Points3f scan = RoomScan(900 + i, OriginOf(i), 60000);
      std::ostringstream target;
      target.precision(9);
      target << "/v1/maps/" << id << "/scans?origin=" << OriginOf(i).x() << "," << OriginOf(i).y() << ","
             << OriginOf(i).z();
      EXPECT_EQ(client.Post(target.str(), Floats(scan), "application/octet-stream").status, 200);
    }
    done = true;
  });
  int answered = 0;
  uint64_t last_version = 0;
  while (!done) {
    json q = PostJson(MapPath(id, "/query/points"), {{"points", {{0.01, 0.01, 0.01}}}});
    ASSERT_GE(q["version"].get<uint64_t>(), last_version);  // versions never go back
    last_version = q["version"].get<uint64_t>();
    ++answered;
  }
  writer.join();
  EXPECT_GE(answered, 10);  // queries were answered during the inserts, not after them
  EXPECT_EQ(Json(http().Get(MapPath(id)))["version"], 4);
}

}  // namespace
}  // namespace mapfuse::e2e
