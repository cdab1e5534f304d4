// Operations (issue 9): a map that fails to load is quarantined while the others serve; one server
// per database; a full disk answers 507 and changes nothing; online backup and restore; per-map leaf
// budgets; merge budgets; SIGTERM cancels a running merge with an answer to its client.
#include <signal.h>
#include <sys/wait.h>

#include <atomic>
#include <filesystem>
#include <stdexcept>
#include <thread>

#include "e2e_fixture.h"
#include "testing/exec_sql.h"
#include "mapfuse/core/error.h"
#include "mapfuse/storage/backup.h"

namespace mapfuse::e2e {
namespace {

using testing::ExecSql;

constexpr double kResolutionM = 0.05;
constexpr int kScanPoints = 4000;


/// Runs `mapfused <args>` to completion: its exit code and what it printed (stdout and stderr).
std::pair<int, std::string> RunMapfused(const std::vector<std::string>& args) {
  std::string command = MAPFUSE_MAPFUSED_PATH;
  for (const std::string& arg : args) command += " '" + arg + "'";  // test paths hold no quotes
  command += " 2>&1";
  std::FILE* pipe = ::popen(command.c_str(), "r");
  if (pipe == nullptr) return {-1, "popen failed"};
  std::string output;
  char buffer[4096];
  for (size_t n; (n = std::fread(buffer, 1, sizeof buffer, pipe)) > 0;) output.append(buffer, n);
  const int status = ::pclose(pipe);
  return {WIFEXITED(status) ? WEXITSTATUS(status) : -1, output};
}

class OperationsTest : public MapfusedTest {
 public:
  void SetUp() override {}  // each test starts its server with the flags it needs

 protected:
  uint64_t Scan(int64_t id, int seed, int points = kScanPoints) {
    const Eigen::Vector3f origin(0.1f * static_cast<float>(seed % 5), 0.05f * static_cast<float>(seed % 3),
                                 0.0f);
    return InsertBinary(id, RoomScan(seed, origin, points), origin);
  }
  std::string Octomap(int64_t id) {
    auto r = http().Get(MapPath(id, "/octomap.ot"));
    EXPECT_EQ(r.status, 200) << r.body.substr(0, 200);
    return r.body;
  }
  uint64_t VersionOf(int64_t id) { return Json(http().Get(MapPath(id)))["version"].get<uint64_t>(); }
  size_t VersionCount(int64_t id) { return Json(http().Get(MapPath(id, "/versions")))["versions"].size(); }
  json MapEntry(int64_t id) {
    const json list = Json(http().Get("/v1/maps"));
    for (const json& m : list["maps"]) {
      if (m["id"] == id) return m;
    }
    return json();
  }
  int64_t UploadCube(int64_t id, double scale) {
    auto r =
        http().Post(MapPath(id, "/initial-guess?scale=" + std::to_string(scale) + "&translation=-2,-2,-1.5"),
                    UnitCubeOff(), "application/octet-stream");
    EXPECT_EQ(r.status, 201) << r.body.substr(0, 300);
    return Json(r).value("id", int64_t{0});
  }
};

// ---- start whatever happens ------------------------------------------------------------------

TEST_F(OperationsTest, MapWithACorruptChangeSetIsQuarantinedWhileOthersServe) {
  // Snapshots rare (a small map otherwise gets one at nearly every version, and the restore would
  // read the newest snapshot instead of the corrupt change set): the restore replays the chain.
  Start({"--snapshot-history-ratio", "1000"});
  const int64_t bad = CreateMap("bad", kResolutionM);
  const int64_t good = CreateMap("good", kResolutionM);
  for (int i = 0; i < 3; ++i) {
    Scan(bad, i);
    Scan(good, 10 + i);
  }
  const std::string good_before = Octomap(good);
  ASSERT_EQ(server().Terminate(), 0);
  ExecSql(server().db_path(), "UPDATE versions SET diff = x'deadbeef' WHERE map_id = " + std::to_string(bad) +
                                  " AND version = 2");
  server().Restart();
  Reconnect();

  // Listed, with its state and why.
  const json entry = MapEntry(bad);
  ASSERT_TRUE(entry.is_object()) << http().Get("/v1/maps").body;
  EXPECT_EQ(entry["state"], "unavailable");
  EXPECT_EQ(entry["name"], "bad");
  EXPECT_EQ(entry["error"]["code"], "storage_error");
  EXPECT_NE(entry["error"]["message"].get<std::string>().find("corrupt"), std::string::npos) << entry.dump();
  EXPECT_EQ(MapEntry(good)["state"], "ready");
  const json direct = Json(http().Get(MapPath(bad)));
  EXPECT_EQ(direct["state"], "unavailable");
  EXPECT_EQ(direct["error"]["code"], "storage_error");

  // Every other route on it: 503 map_unavailable.
  ExpectError(http().Get(MapPath(bad, "/octomap.ot")), 503, "map_unavailable");
  ExpectError(http().Get(MapPath(bad, "/voxels")), 503, "map_unavailable");
  ExpectError(http().Get(MapPath(bad, "/versions")), 503, "map_unavailable");
  ExpectError(http().Get(MapPath(bad, "/diff?from=0&to=1")), 503, "map_unavailable");
  ExpectError(http().Get(MapPath(bad, "/sessions")), 503, "map_unavailable");
  ExpectError(http().Get(MapPath(bad, "/initial-guess")), 503, "map_unavailable");
  ExpectError(http().Post(MapPath(bad, "/query/points"), R"({"points":[[0,0,0]]})"), 503, "map_unavailable");
  ExpectError(http().Patch(MapPath(bad), R"({"name":"renamed"})"), 503, "map_unavailable");
  ExpectError(http().Put(MapPath(bad, "/merge"), R"({"strategy":"online","initial_guess":1})"), 503,
              "map_unavailable");
  const core::Points3f points = RoomScan(99, Eigen::Vector3f::Zero(), 100);
  ExpectError(http().Post(MapPath(bad, "/scans?origin=0,0,0"), Floats(points), "application/octet-stream"),
              503, "map_unavailable");

  // The other map serves as before, reads and writes.
  EXPECT_EQ(Octomap(good), good_before);
  EXPECT_EQ(Scan(good, 20), 4u);

  // An operator drops the broken map; its id is gone, the rest stays.
  EXPECT_EQ(http().Delete(MapPath(bad)).status, 204);
  ExpectError(http().Get(MapPath(bad)), 404, "map_not_found");
  EXPECT_EQ(Json(http().Get("/v1/maps"))["maps"].size(), 1u);
  server().Restart();
  Reconnect();
  EXPECT_EQ(MapEntry(good)["state"], "ready");
  EXPECT_EQ(VersionOf(good), 4u);
  EXPECT_EQ(server().stderr_text().find("cannot be loaded"), server().stderr_text().rfind("cannot be loaded"))
      << "the map was reported at one start only";
}

TEST_F(OperationsTest, SecondServerOnTheSameDatabaseRefusesToStart) {
  Start({});
  const int64_t id = CreateMap("m", kResolutionM);
  Scan(id, 1);
  try {
    testing::ServerProcess second({"--db", server().db_path().string()});
    ADD_FAILURE() << "a second mapfused started on the same database";
  } catch (const std::runtime_error& e) {
    const std::string text = e.what();
    EXPECT_NE(text.find("exited with status 1"), std::string::npos) << text;
    EXPECT_NE(text.find("is in use by another mapfused (pid " + std::to_string(server().pid()) + ")"),
              std::string::npos)
        << text;
    EXPECT_NE(text.find(server().db_path().string()), std::string::npos) << text;
  }
  // The first one serves on, writes included.
  EXPECT_EQ(Scan(id, 2), 2u);
  // Once it is gone (even by kill -9) the database is free again.
  server().Kill();
  server().Restart();
  Reconnect();
  EXPECT_EQ(VersionOf(id), 2u);
}

// ---- disk full -------------------------------------------------------------------------------

TEST_F(OperationsTest, FullDiskAnswers507ChangesNothingAndRecoversWhenSpaceReturns) {
  // --db-max-bytes caps the database as a full disk would (SQLITE_FULL from the same code path). The
  // cap leaves the filler most of the room, so that dropping it frees enough for kept's next version
  // with its snapshot (a small map gets one at nearly every version: docs/architecture.md).
  Start({"--db-max-bytes", "2MiB", "--sync", "normal"});
  const int64_t kept = CreateMap("kept", kResolutionM);
  const int64_t filler = CreateMap("filler", kResolutionM);
  Scan(kept, 1);
  // Fill the database until a write is refused.
  testing::HttpResponse refused;
  uint64_t filler_version = 0;
  std::string filler_before;
  for (int i = 0; i < 400 && refused.status == 0; ++i) {
    filler_before = Octomap(filler);
    filler_version = VersionOf(filler);
    const Eigen::Vector3f origin(0.07f * static_cast<float>(i % 11), 0.0f, 0.0f);
    auto r = http().Post(MapPath(filler, "/scans?origin=" + std::to_string(origin.x()) + ",0,0"),
                         Floats(RoomScan(1000 + i, origin, 6000)), "application/octet-stream");
    if (r.status != 200) refused = r;
  }
  ExpectError(refused, 507, "insufficient_storage");
  // Nothing changed: same version, same history, same map.
  EXPECT_EQ(VersionOf(filler), filler_version);
  EXPECT_EQ(VersionCount(filler), filler_version + 1);
  EXPECT_EQ(Octomap(filler), filler_before);
  // Reads serve while the disk is full; new maps are refused the same way or fit.
  EXPECT_EQ(VersionOf(kept), 1u);

  // Space returns (the operator drops a map): the next write succeeds, no restart needed.
  EXPECT_EQ(http().Delete(MapPath(filler)).status, 204);
  EXPECT_EQ(Scan(kept, 2), 2u);
  EXPECT_EQ(VersionCount(kept), 3u);
  server().Restart({"--db-max-bytes", "2MiB", "--sync", "normal"});
  Reconnect();
  EXPECT_EQ(VersionOf(kept), 2u);
}

// ---- backup and restore ----------------------------------------------------------------------

TEST_F(OperationsTest, OnlineBackupWhileWritingRestoresAConsistentCopy) {
  Start({"--sync", "normal"});
  const int64_t id = CreateMap("robot lab", kResolutionM);
  Scan(id, 1);
  const std::filesystem::path backup = server().dir() / "backup.db";

  std::atomic<bool> stop{false};
  std::atomic<uint64_t> acknowledged{1};
  std::thread writer([&] {
    testing::HttpClient client(server().port());
    for (int i = 2; !stop.load(); ++i) {
      const Eigen::Vector3f origin(0.05f * static_cast<float>(i % 7), 0.0f, 0.0f);
      std::string body(static_cast<size_t>(kScanPoints) * 12, '\0');
      const auto points = RoomScan(i, origin, kScanPoints);
      std::memcpy(body.data(), points.data(), body.size());
      auto r = client.Post(MapPath(id, "/scans?origin=" + std::to_string(origin.x()) + ",0,0"), body,
                           "application/octet-stream");
      if (r.status != 200) {
        ADD_FAILURE() << r.body;
        return;
      }
      acknowledged = json::parse(r.body)["version"].get<uint64_t>();
    }
  });
  while (acknowledged.load() < 5) std::this_thread::sleep_for(std::chrono::milliseconds(10));
  const auto [backup_status, backup_output] =
      RunMapfused({"backup", "--db", server().db_path().string(), "--to", backup.string()});
  while (acknowledged.load() < 10) std::this_thread::sleep_for(std::chrono::milliseconds(10));
  stop = true;
  writer.join();
  EXPECT_EQ(backup_status, 0) << backup_output;
  EXPECT_NE(backup_output.find("1 maps"), std::string::npos) << backup_output;
  ASSERT_TRUE(std::filesystem::exists(backup));
  EXPECT_FALSE(std::filesystem::exists(backup.string() + ".partial"));
  // A backup never overwrites.
  const auto [again_status, again_output] =
      RunMapfused({"backup", "--db", server().db_path().string(), "--to", backup.string()});
  EXPECT_EQ(again_status, 1);
  EXPECT_NE(again_output.find("backup_exists"), std::string::npos) << again_output;

  // The copy is one consistent state: a head version with every version below it.
  uint64_t backed_up = 0;
  {
    storage::StoreOptions options;
    options.path = backup.string();
    storage::Store copy(options);
    backed_up = copy.GetMap(id).version;
    EXPECT_EQ(copy.ListVersions(id).size(), backed_up + 1);
    EXPECT_EQ(copy.LoadChanges(id, 0, backed_up).size(), backed_up);
  }
  ASSERT_GE(backed_up, 5u);
  ASSERT_LT(backed_up, acknowledged.load());
  const std::string at_backup =
      http().Get(MapPath(id, "/octomap.ot?version=" + std::to_string(backed_up))).body;

  // Restore refuses while the server has the database.
  const auto [locked_status, locked_output] =
      RunMapfused({"restore", "--from", backup.string(), "--db", server().db_path().string()});
  EXPECT_EQ(locked_status, 1);
  EXPECT_NE(locked_output.find("database_locked"), std::string::npos) << locked_output;
  // Stop (here the hard way: a -wal with later versions stays beside the database), restore, start:
  // the map is back at the backed-up version, byte for byte.
  server().Kill();
  const auto [restore_status, restore_output] =
      RunMapfused({"restore", "--from", backup.string(), "--db", server().db_path().string()});
  EXPECT_EQ(restore_status, 0) << restore_output;
  server().Restart();
  Reconnect();
  EXPECT_EQ(VersionOf(id), backed_up);
  EXPECT_EQ(VersionCount(id), backed_up + 1);
  EXPECT_EQ(Octomap(id), at_backup);
  EXPECT_EQ(Scan(id, 500), backed_up + 1);  // and it takes writes again
}

TEST_F(OperationsTest, RestoreByCopyingTheFileBackAfterACrash) {
  // The documented manual restore (docs/operations.md): stop, remove the -wal/-shm, copy, start.
  Start({"--sync", "normal"});
  const int64_t id = CreateMap("m", kResolutionM);
  Scan(id, 1);
  Scan(id, 2);
  const std::filesystem::path backup = server().dir() / "copy.db";
  (void)storage::BackupDatabase(server().db_path().string(), backup.string());
  const std::string at_backup = Octomap(id);
  Scan(id, 3);
  server().Kill();  // leaves a -wal with version 3 beside the database
  std::filesystem::remove(server().db_path().string() + "-wal");
  std::filesystem::remove(server().db_path().string() + "-shm");
  std::filesystem::copy_file(backup, server().db_path(), std::filesystem::copy_options::overwrite_existing);
  server().Restart();
  Reconnect();
  EXPECT_EQ(VersionOf(id), 2u);
  EXPECT_EQ(Octomap(id), at_backup);
}

// ---- budgets ---------------------------------------------------------------------------------

TEST_F(OperationsTest, ChangeOverTheMapLeafBudgetIs422AndStoresNothing) {
  constexpr int kBudget = 20000;
  Start({"--max-map-leaves", std::to_string(kBudget)});
  const int64_t id = CreateMap("small", kResolutionM);
  EXPECT_EQ(Scan(id, 1, 20), 1u);  // a few rays: well under the budget
  const std::string before = Octomap(id);
  const json stats_before = Json(http().Get(MapPath(id)))["stats"];
  ASSERT_LT(stats_before["leaves"].get<uint64_t>(), static_cast<uint64_t>(kBudget));

  const core::Points3f big = RoomScan(2, Eigen::Vector3f::Zero(), 20000);
  auto r = http().Post(MapPath(id, "/scans?origin=0,0,0"), Floats(big), "application/octet-stream");
  ExpectError(r, 422, "map_too_large");
  EXPECT_NE(Json(r)["error"]["message"].get<std::string>().find(std::to_string(kBudget)), std::string::npos);
  EXPECT_EQ(VersionOf(id), 1u);
  EXPECT_EQ(VersionCount(id), 2u);
  EXPECT_EQ(Octomap(id), before);
  EXPECT_EQ(Json(http().Get(MapPath(id)))["stats"], stats_before);
  // Small changes still land, and the count survives a restart.
  EXPECT_EQ(Scan(id, 3, 20), 2u);
  server().Restart();
  Reconnect();
  ExpectError(http().Post(MapPath(id, "/scans?origin=0,0,0"), Floats(big), "application/octet-stream"), 422,
              "map_too_large");
  EXPECT_EQ(VersionOf(id), 2u);
}

TEST_F(OperationsTest, MergeOverItsBudgetIsRefusedBeforeAnyWork) {
  Start({"--max-merge-voxel-visits", "5000000"});
  const int64_t id = CreateMap("m", kResolutionM);
  for (int i = 0; i < 3; ++i) Scan(id, i);
  const int64_t ig = UploadCube(id, 4.0);
  const std::string before = Octomap(id);
  json sequence = json::array();
  for (int i = 0; i < 32; ++i) sequence.push_back("sl");
  auto r = http().Put(MapPath(id, "/merge"),
                      json{{"strategy", "iterative"}, {"initial_guess", ig}, {"sequence", sequence}}.dump());
  ExpectError(r, 422, "merge_too_expensive");
  EXPECT_NE(Json(r)["error"]["message"].get<std::string>().find("5000000"), std::string::npos);
  EXPECT_EQ(VersionOf(id), 3u);
  EXPECT_EQ(Octomap(id), before);
  // One step of the same log fits.
  auto small =
      http().Put(MapPath(id, "/merge"),
                 json{{"strategy", "iterative"}, {"initial_guess", ig}, {"sequence", {"sl"}}}.dump());
  EXPECT_EQ(small.status, 200) << small.body.substr(0, 300);
}

// ---- shutdown --------------------------------------------------------------------------------

TEST_F(OperationsTest, SigtermCancelsARunningMergeWhichAnswers503AndChangesNothing) {
  Start({"--sync", "normal", "--max-merge-voxel-visits", "1000000000000", "--shutdown-timeout-s", "10"});
  const int64_t id = CreateMap("big log", kResolutionM);
  for (int i = 0; i < 12; ++i) Scan(id, i, 20000);  // about 18 M voxel visits per "sl" step
  const int64_t ig = UploadCube(id, 4.0);
  const uint64_t version = VersionOf(id);
  const std::string before = Octomap(id);

  // 32 one-cloud insertions of the whole log: far longer than the wait below.
  json sequence = json::array();
  for (int i = 0; i < 32; ++i) sequence.push_back("sl");
  testing::HttpResponse answer;
  std::thread merge([&] {
    testing::HttpClient client(server().port(), 120);
    answer =
        client.Put(MapPath(id, "/merge"),
                   json{{"strategy", "iterative"}, {"initial_guess", ig}, {"sequence", sequence}}.dump());
  });
  std::this_thread::sleep_for(std::chrono::seconds(2));  // the merge is running
  EXPECT_EQ(server().Terminate(), 0);                    // SIGTERM; waits for the exit
  merge.join();
  ExpectError(answer, 503, "shutting_down");

  server().Restart();
  Reconnect();
  EXPECT_EQ(VersionOf(id), version);
  EXPECT_EQ(Octomap(id), before);
}

}  // namespace
}  // namespace mapfuse::e2e
