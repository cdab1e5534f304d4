// Tests of mapfuse::storage::Store. Each test works in its own mkdtemp directory; raw sqlite3 is used
// only to inspect or damage a database while no Store has it open.
#include "mapfuse/storage/store.h"

#include <gtest/gtest.h>
#include <signal.h>
#include <sqlite3.h>
#include <sys/wait.h>
#include <unistd.h>
#include <zstd.h>

#include <atomic>
#include <cerrno>
#include <cstdlib>
#include <filesystem>
#include <functional>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include "mapfuse/core/change_set.h"
#include "mapfuse/core/error.h"
#include "testing/temp_dir.h"

namespace mapfuse::storage {
namespace {

using core::ErrorCode;

constexpr double kResolutionM = 0.05;
constexpr int64_t kUnknownMapId = 42;
constexpr int64_t kTimeMs = 1'700'000'000'000;
constexpr const char* kScanSource = R"({"kind":"scan","robot":"r1"})";
constexpr const char* kCreateSource = R"({"kind":"create"})";

// ---- helpers ----------------------------------------------------------------------------------

using testing::TempDir;

StoreOptions OptionsFor(const std::string& path, SyncMode sync = SyncMode::kFull) {
  StoreOptions options;
  options.path = path;
  options.sync = sync;
  return options;
}

/// Direct access to a database file, for inspecting or damaging it behind the Store's back.
class RawDb {
 public:
  explicit RawDb(const std::string& path) {
    if (sqlite3_open(path.c_str(), &db_) != SQLITE_OK) throw std::runtime_error("sqlite3_open failed");
  }
  ~RawDb() { sqlite3_close(db_); }
  RawDb(const RawDb&) = delete;
  RawDb& operator=(const RawDb&) = delete;

  void Exec(const std::string& sql) {
    char* message = nullptr;
    if (sqlite3_exec(db_, sql.c_str(), nullptr, nullptr, &message) != SQLITE_OK) {
      std::string text = message != nullptr ? message : "?";
      sqlite3_free(message);
      throw std::runtime_error(sql + ": " + text);
    }
  }
  std::string QueryText(const std::string& sql) {
    sqlite3_stmt* stmt = nullptr;
    if (sqlite3_prepare_v2(db_, sql.c_str(), -1, &stmt, nullptr) != SQLITE_OK) {
      throw std::runtime_error(sql + ": " + sqlite3_errmsg(db_));
    }
    std::string result;
    if (sqlite3_step(stmt) == SQLITE_ROW && sqlite3_column_text(stmt, 0) != nullptr) {
      result = reinterpret_cast<const char*>(sqlite3_column_text(stmt, 0));
    }
    sqlite3_finalize(stmt);
    return result;
  }
  int64_t QueryInt(const std::string& sql) { return std::stoll(QueryText(sql)); }

 private:
  sqlite3* db_ = nullptr;
};

/// Passes when `action` throws core::Error with this code and reason.
::testing::AssertionResult ThrowsError(const std::function<void()>& action, ErrorCode code, const std::string& reason) {
  try {
    action();
  } catch (const core::Error& error) {
    if (error.code() == code && error.reason() == reason) return ::testing::AssertionSuccess();
    return ::testing::AssertionFailure() << "threw code " << static_cast<int>(error.code()) << " reason '"
                                         << error.reason() << "' (" << error.what() << "; " << error.detail()
                                         << "), expected code " << static_cast<int>(code) << " reason '" << reason
                                         << "'";
  } catch (const std::exception& error) {
    return ::testing::AssertionFailure() << "threw a non-core::Error: " << error.what();
  }
  return ::testing::AssertionFailure() << "did not throw";
}

/// A deterministic, valid change set (sorted, unique, full-depth addresses, no no-ops) that differs
/// for every `seed`: a mix of new leaves, updated leaves and removed leaves.
core::ChangeSet MakeChanges(uint64_t seed, size_t count) {
  core::ChangeSet set;
  set.changes.reserve(count);
  uint64_t morton = (seed * 7919) % (uint64_t{1} << 40);
  for (size_t i = 0; i < count; ++i) {
    morton += 1 + (i * 13 + seed) % 5;
    core::LeafChange change;
    change.address = core::NodeAddress{morton, core::kTreeDepth};
    const float before = -0.1f - static_cast<float>((i + seed) % 4);
    const float after = 0.5f + static_cast<float>((i * 3 + seed) % 7) * 0.25f;
    switch ((i + seed) % 3) {
      case 0:  // a new leaf
        change.after = {true, after};
        break;
      case 1:  // an updated leaf
        change.before = {true, before};
        change.after = {true, after};
        break;
      default:  // a removed leaf
        change.before = {true, before};
        break;
    }
    set.changes.push_back(change);
  }
  return set;
}

/// A full-map change set from empty (every `before` absent), as a snapshot is.
core::ChangeSet MakeSnapshot(uint64_t seed, size_t count) {
  core::ChangeSet set = MakeChanges(seed, count);
  for (auto& change : set.changes) {
    change.before = {};
    if (!change.after.is_leaf) change.after = {true, 1.0f};
  }
  return set;
}

class StoreTest : public ::testing::Test {
 protected:
  [[nodiscard]] std::string DbPath() const { return dir_.File("maps.db"); }
  std::unique_ptr<Store> Open() { return std::make_unique<Store>(OptionsFor(DbPath())); }

  TempDir dir_;
};

// ---- maps -------------------------------------------------------------------------------------

TEST_F(StoreTest, CreateMapStartsAtVersionZero) {
  auto store = Open();
  core::SensorModel model;
  model.prob_hit = 0.8;
  model.clamp_max = 0.95;
  const MapRecord map = store->CreateMap("lab", kResolutionM, model);
  EXPECT_GT(map.id, 0);
  EXPECT_EQ(map.name, "lab");
  EXPECT_EQ(map.resolution_m, kResolutionM);
  EXPECT_EQ(map.sensor_model, model);
  EXPECT_EQ(map.version, 0u);
  EXPECT_GT(map.created_ms, 0);
  EXPECT_EQ(map.updated_ms, map.created_ms);

  const MapRecord loaded = store->GetMap(map.id);
  EXPECT_EQ(loaded.id, map.id);
  EXPECT_EQ(loaded.name, map.name);
  EXPECT_EQ(loaded.resolution_m, map.resolution_m);
  EXPECT_EQ(loaded.sensor_model, model);
  EXPECT_EQ(loaded.version, 0u);
  EXPECT_EQ(loaded.created_ms, map.created_ms);
  EXPECT_EQ(store->ChangedLeavesSinceSnapshot(map.id), 0u);
  EXPECT_TRUE(store->LoadChanges(map.id, 0, 0).empty());
}

TEST_F(StoreTest, SessionGridIsKeptReplacedAndCheckedWhenRead) {
  const std::string path = DbPath();
  int64_t id = 0;
  core::Grid2d grid;
  grid.width = 3;
  grid.height = 2;
  grid.resolution_m = 0.05;
  grid.origin_m = Eigen::Vector2d(-1.25, 2.5);
  grid.cells = {-1, 0, 100, 65, 12, -1};
  {
    auto store = Open();
    id = store->CreateMap("lab", kResolutionM, core::SensorModel{}).id;
    EXPECT_TRUE(ThrowsError([&] { store->SaveSessionGrid(id, "s-none", grid, 4); }, ErrorCode::kNotFound, "session_not_found"));
    SessionRecord session;
    session.id = "s-1";
    session.robot = "r";
    session.pose_source = "rbpf";
    session.started_ms = 1;
    store->SaveSession(id, session);
    EXPECT_FALSE(store->LoadSessionGrid(id, "s-1"));
    store->SaveSessionGrid(id, "s-1", grid, 4);
    core::Grid2d bigger = grid;
    bigger.width = 2;
    bigger.height = 4;
    bigger.cells = {0, 0, 0, 0, 100, 100, 100, -1};
    store->SaveSessionGrid(id, "s-1", bigger, 9);  // replaces
    core::Grid2d wrong = grid;
    wrong.cells.pop_back();
    EXPECT_TRUE(ThrowsError([&] { store->SaveSessionGrid(id, "s-1", wrong, 1); }, ErrorCode::kInvalidArgument, "invalid_grid"));
  }
  {
    auto store = Open();  // after a restart
    const std::optional<StoredGrid> back = store->LoadSessionGrid(id, "s-1");
    ASSERT_TRUE(back);
    EXPECT_EQ(back->scans, 9u);
    EXPECT_GT(back->saved_ms, 0);
    EXPECT_EQ(back->grid.width, 2u);
    EXPECT_EQ(back->grid.height, 4u);
    EXPECT_EQ(back->grid.cells, (std::vector<int8_t>{0, 0, 0, 0, 100, 100, 100, -1}));
    EXPECT_EQ(back->grid.origin_m, Eigen::Vector2d(-1.25, 2.5));
    EXPECT_EQ(back->grid.resolution_m, 0.05);
  }
  {
    // A damaged row: a size that does not match its cells is storage_corrupt, not a crash.
    RawDb raw(path);
    raw.Exec("UPDATE session_grids SET width = 1000000, height = 1000000");
  }
  {
    auto store = Open();
    EXPECT_TRUE(ThrowsError([&] { (void)store->LoadSessionGrid(id, "s-1"); }, ErrorCode::kStorage, "storage_corrupt"));
    store->DeleteMap(id);  // the grid goes with its map
  }
  RawDb raw(path);
  EXPECT_EQ(raw.QueryText("SELECT count(*) FROM session_grids"), "0");
}

TEST_F(StoreTest, ListMapsReturnsEveryMapInIdOrder) {
  auto store = Open();
  EXPECT_TRUE(store->ListMaps().empty());
  const int64_t a = store->CreateMap("a", kResolutionM, {}).id;
  const int64_t b = store->CreateMap("b", 0.1, {}).id;
  const int64_t c = store->CreateMap("c", 0.2, {}).id;
  const auto maps = store->ListMaps();
  ASSERT_EQ(maps.size(), 3u);
  EXPECT_EQ(maps[0].id, a);
  EXPECT_EQ(maps[1].id, b);
  EXPECT_EQ(maps[2].id, c);
  EXPECT_EQ(maps[1].name, "b");
  EXPECT_EQ(maps[2].resolution_m, 0.2);
}

TEST_F(StoreTest, FindMapReturnsNulloptForUnknownId) {
  auto store = Open();
  EXPECT_FALSE(store->FindMap(kUnknownMapId).has_value());
  const int64_t id = store->CreateMap("a", kResolutionM, {}).id;
  ASSERT_TRUE(store->FindMap(id).has_value());
  EXPECT_EQ(store->FindMap(id)->name, "a");
}

TEST_F(StoreTest, RenameMapChangesOnlyTheName) {
  auto store = Open();
  const MapRecord map = store->CreateMap("old", kResolutionM, {});
  store->CommitVersion(map.id, 1, kTimeMs, kScanSource, MakeChanges(1, 10), nullptr);
  const MapRecord renamed = store->RenameMap(map.id, "new name ✓");
  EXPECT_EQ(renamed.name, "new name ✓");
  EXPECT_EQ(renamed.id, map.id);
  EXPECT_EQ(renamed.version, 1u);
  EXPECT_EQ(renamed.created_ms, map.created_ms);
  EXPECT_GE(renamed.updated_ms, map.updated_ms);
  EXPECT_EQ(store->GetMap(map.id).name, "new name ✓");
  EXPECT_EQ(store->ListVersions(map.id).size(), 2u);
}

TEST_F(StoreTest, DeleteMapRemovesItsVersionsAndSnapshots) {
  int64_t doomed = 0;
  int64_t kept = 0;
  {
    auto store = Open();
    doomed = store->CreateMap("doomed", kResolutionM, {}).id;
    kept = store->CreateMap("kept", kResolutionM, {}).id;
    const auto snapshot = MakeSnapshot(1, 20);
    for (uint64_t v = 1; v <= 3; ++v) {
      store->CommitVersion(doomed, v, kTimeMs, kScanSource, MakeChanges(v, 10), v == 2 ? &snapshot : nullptr);
      store->CommitVersion(kept, v, kTimeMs, kScanSource, MakeChanges(v, 10), v == 2 ? &snapshot : nullptr);
    }
    store->DeleteMap(doomed);
    EXPECT_FALSE(store->FindMap(doomed).has_value());
    EXPECT_TRUE(ThrowsError([&] { (void)store->ListVersions(doomed); }, ErrorCode::kNotFound, "map_not_found"));
    ASSERT_EQ(store->ListMaps().size(), 1u);
    EXPECT_EQ(store->GetMap(kept).version, 3u);
  }
  RawDb raw(DbPath());
  const std::string id = std::to_string(doomed);
  EXPECT_EQ(raw.QueryInt("SELECT COUNT(*) FROM versions WHERE map_id = " + id), 0);
  EXPECT_EQ(raw.QueryInt("SELECT COUNT(*) FROM snapshots WHERE map_id = " + id), 0);
  EXPECT_EQ(raw.QueryInt("SELECT COUNT(*) FROM versions WHERE map_id = " + std::to_string(kept)), 4);
  EXPECT_EQ(raw.QueryInt("SELECT COUNT(*) FROM snapshots WHERE map_id = " + std::to_string(kept)), 1);
}

TEST_F(StoreTest, DeletedIdIsNeverReused) {
  auto store = Open();
  store->CreateMap("a", kResolutionM, {});
  const int64_t last = store->CreateMap("b", kResolutionM, {}).id;
  store->DeleteMap(last);
  EXPECT_GT(store->CreateMap("c", kResolutionM, {}).id, last);
}

TEST_F(StoreTest, UnknownMapIdThrowsMapNotFound) {
  auto store = Open();
  const auto changes = MakeChanges(1, 3);
  try {
    (void)store->GetMap(kUnknownMapId);
    ADD_FAILURE() << "GetMap did not throw";
  } catch (const core::Error& error) {
    EXPECT_EQ(error.code(), ErrorCode::kNotFound);
    EXPECT_EQ(error.reason(), "map_not_found");
    EXPECT_STREQ(error.what(), "map 42 not found");
  }
  const std::vector<std::function<void()>> calls = {
      [&] { (void)store->RenameMap(kUnknownMapId, "x"); },
      [&] { store->DeleteMap(kUnknownMapId); },
      [&] { store->CommitVersion(kUnknownMapId, 1, kTimeMs, kScanSource, changes, nullptr); },
      [&] { (void)store->ListVersions(kUnknownMapId); },
      [&] { (void)store->LoadChanges(kUnknownMapId, 0, 0); },
      [&] { (void)store->LoadSnapshotAtOrBefore(kUnknownMapId, 0); },
      [&] { (void)store->ChangedLeavesSinceSnapshot(kUnknownMapId); },
  };
  for (size_t i = 0; i < calls.size(); ++i) {
    EXPECT_TRUE(ThrowsError(calls[i], ErrorCode::kNotFound, "map_not_found")) << "call #" << i;
  }
}

TEST_F(StoreTest, EmptyNameIsRejected) {
  auto store = Open();
  EXPECT_TRUE(
      ThrowsError([&] { store->CreateMap("", kResolutionM, {}); }, ErrorCode::kInvalidArgument, "invalid_name"));
  EXPECT_TRUE(store->ListMaps().empty());
  const int64_t id = store->CreateMap("a", kResolutionM, {}).id;
  EXPECT_TRUE(ThrowsError([&] { store->RenameMap(id, ""); }, ErrorCode::kInvalidArgument, "invalid_name"));
  EXPECT_EQ(store->GetMap(id).name, "a");
}

TEST_F(StoreTest, InMemoryDatabaseWorks) {
  Store store(OptionsFor(":memory:"));
  const int64_t id = store.CreateMap("m", kResolutionM, {}).id;
  store.CommitVersion(id, 1, kTimeMs, kScanSource, MakeChanges(1, 5), nullptr);
  EXPECT_EQ(store.LoadChanges(id, 0, 1).at(0), MakeChanges(1, 5));
}

TEST_F(StoreTest, DatabaseFileUsesWal) {
  { auto store = Open(); }
  RawDb raw(DbPath());
  EXPECT_EQ(raw.QueryText("PRAGMA journal_mode"), "wal");  // persistent in the file header
}

// ---- versions ---------------------------------------------------------------------------------

TEST_F(StoreTest, CommittedVersionsSurviveReopen) {
  constexpr uint64_t kVersions = 6;
  int64_t id = 0;
  {
    auto store = Open();
    id = store->CreateMap("persist", kResolutionM, {}).id;
    for (uint64_t v = 1; v <= kVersions; ++v) {
      store->CommitVersion(id, v, kTimeMs + static_cast<int64_t>(v), kScanSource, MakeChanges(v, 100 * v), nullptr);
    }
  }
  auto store = Open();
  EXPECT_EQ(store->GetMap(id).version, kVersions);
  const auto changes = store->LoadChanges(id, 0, kVersions);
  ASSERT_EQ(changes.size(), kVersions);
  for (uint64_t v = 1; v <= kVersions; ++v) {
    EXPECT_EQ(core::Encode(changes[v - 1]), core::Encode(MakeChanges(v, 100 * v))) << "version " << v;
  }
  // And the store keeps going from where it was.
  store->CommitVersion(id, kVersions + 1, kTimeMs, kScanSource, MakeChanges(99, 3), nullptr);
  EXPECT_EQ(store->GetMap(id).version, kVersions + 1);
}

TEST_F(StoreTest, ListVersionsIncludesCreationAndMetadata) {
  auto store = Open();
  const MapRecord map = store->CreateMap("m", kResolutionM, {});
  const auto snapshot = MakeSnapshot(7, 50);
  store->CommitVersion(map.id, 1, kTimeMs + 1, kScanSource, MakeChanges(1, 10), nullptr);
  store->CommitVersion(map.id, 2, kTimeMs + 2, R"({"kind":"merge"})", MakeChanges(2, 20), &snapshot);

  const auto versions = store->ListVersions(map.id);
  ASSERT_EQ(versions.size(), 3u);
  EXPECT_EQ(versions[0].version, 0u);
  EXPECT_EQ(versions[0].time_ms, map.created_ms);
  EXPECT_EQ(versions[0].changed_leaves, 0u);
  EXPECT_EQ(versions[0].source, kCreateSource);
  EXPECT_FALSE(versions[0].has_snapshot);

  EXPECT_EQ(versions[1].version, 1u);
  EXPECT_EQ(versions[1].time_ms, kTimeMs + 1);
  EXPECT_EQ(versions[1].changed_leaves, 10u);
  EXPECT_EQ(versions[1].source, kScanSource);
  EXPECT_FALSE(versions[1].has_snapshot);
  EXPECT_EQ(versions[1].diff_bytes, Store::CompressChanges(MakeChanges(1, 10)).size());

  EXPECT_EQ(versions[2].version, 2u);
  EXPECT_EQ(versions[2].changed_leaves, 20u);
  EXPECT_EQ(versions[2].source, R"({"kind":"merge"})");
  EXPECT_TRUE(versions[2].has_snapshot);
  EXPECT_GT(versions[2].diff_bytes, 0u);
}

TEST_F(StoreTest, ListVersionsHonoursInclusiveRange) {
  auto store = Open();
  const int64_t id = store->CreateMap("m", kResolutionM, {}).id;
  for (uint64_t v = 1; v <= 5; ++v) store->CommitVersion(id, v, kTimeMs, kScanSource, MakeChanges(v, 2), nullptr);

  const auto middle = store->ListVersions(id, 2, 4);
  ASSERT_EQ(middle.size(), 3u);
  EXPECT_EQ(middle.front().version, 2u);
  EXPECT_EQ(middle.back().version, 4u);
  EXPECT_EQ(store->ListVersions(id, 3, 3).size(), 1u);
  EXPECT_EQ(store->ListVersions(id, 4).size(), 2u);
  EXPECT_TRUE(store->ListVersions(id, 6).empty());
  EXPECT_TRUE(store->ListVersions(id, 4, 2).empty());
}

TEST_F(StoreTest, VersionConflictWritesNothing) {
  auto store = Open();
  const int64_t id = store->CreateMap("m", kResolutionM, {}).id;
  store->CommitVersion(id, 1, kTimeMs, kScanSource, MakeChanges(1, 10), nullptr);
  const MapRecord before = store->GetMap(id);
  const auto snapshot = MakeSnapshot(3, 10);

  for (const uint64_t stale : {uint64_t{0}, uint64_t{1}, uint64_t{3}, uint64_t{100}}) {
    EXPECT_TRUE(
        ThrowsError([&] { store->CommitVersion(id, stale, kTimeMs, kScanSource, MakeChanges(9, 5), &snapshot); },
                    ErrorCode::kConflict, "version_conflict"))
        << "version " << stale;
  }
  const MapRecord after = store->GetMap(id);
  EXPECT_EQ(after.version, 1u);
  EXPECT_EQ(after.updated_ms, before.updated_ms);
  EXPECT_EQ(store->ListVersions(id).size(), 2u);
  EXPECT_EQ(store->LoadSnapshotAtOrBefore(id, 100).version, 0u);
  EXPECT_EQ(store->LoadChanges(id, 0, 1).at(0), MakeChanges(1, 10));
  // The next correct version still commits.
  store->CommitVersion(id, 2, kTimeMs, kScanSource, MakeChanges(2, 10), nullptr);
  EXPECT_EQ(store->GetMap(id).version, 2u);
}

TEST_F(StoreTest, FailedCommitRollsBackEarlierWrites) {
  int64_t id = 0;
  {
    auto store = Open();
    id = store->CreateMap("m", kResolutionM, {}).id;
    store->CommitVersion(id, 1, kTimeMs, kScanSource, MakeChanges(1, 10), nullptr);
  }
  {
    // An orphan snapshot row for version 2 makes the commit fail at its last insert, after the
    // version row went in. (Foreign keys are off on this raw connection.)
    RawDb raw(DbPath());
    raw.Exec("INSERT INTO snapshots (map_id, version, leaf_count, data) VALUES (" + std::to_string(id) +
             ", 2, 0, x'00')");
  }
  auto store = Open();
  const auto snapshot = MakeSnapshot(2, 10);
  try {
    store->CommitVersion(id, 2, kTimeMs, kScanSource, MakeChanges(2, 10), &snapshot);
    ADD_FAILURE() << "commit over a clashing snapshot row did not throw";
  } catch (const core::Error& error) {
    EXPECT_EQ(error.code(), ErrorCode::kStorage);
    EXPECT_EQ(error.reason(), "storage_error");
    EXPECT_NE(error.detail().find("sqlite extended code"), std::string::npos) << error.detail();
    EXPECT_NE(error.detail().find("constraint"), std::string::npos) << error.detail();
  }
  EXPECT_EQ(store->GetMap(id).version, 1u);
  EXPECT_EQ(store->ListVersions(id).size(), 2u);
  // The connection is usable afterwards: a commit without the clashing snapshot succeeds.
  store->CommitVersion(id, 2, kTimeMs, kScanSource, MakeChanges(2, 10), nullptr);
  EXPECT_EQ(store->GetMap(id).version, 2u);
}

TEST_F(StoreTest, SnapshotCadenceBookkeeping) {
  auto store = Open();
  const int64_t id = store->CreateMap("m", kResolutionM, {}).id;
  store->CommitVersion(id, 1, kTimeMs, kScanSource, MakeChanges(1, 10), nullptr);
  store->CommitVersion(id, 2, kTimeMs, kScanSource, MakeChanges(2, 20), nullptr);
  EXPECT_EQ(store->ChangedLeavesSinceSnapshot(id), 30u);

  const auto snapshot3 = MakeSnapshot(3, 40);
  store->CommitVersion(id, 3, kTimeMs, kScanSource, MakeChanges(3, 5), &snapshot3);
  EXPECT_EQ(store->ChangedLeavesSinceSnapshot(id), 0u);  // the snapshot includes version 3

  store->CommitVersion(id, 4, kTimeMs, kScanSource, MakeChanges(4, 7), nullptr);
  store->CommitVersion(id, 5, kTimeMs, kScanSource, MakeChanges(5, 8), nullptr);
  EXPECT_EQ(store->ChangedLeavesSinceSnapshot(id), 15u);

  const auto snapshot6 = MakeSnapshot(6, 60);
  store->CommitVersion(id, 6, kTimeMs, kScanSource, MakeChanges(6, 1), &snapshot6);
  store->CommitVersion(id, 7, kTimeMs, kScanSource, MakeChanges(7, 2), nullptr);
  EXPECT_EQ(store->ChangedLeavesSinceSnapshot(id), 2u);

  // Another map's history does not leak in.
  const int64_t other = store->CreateMap("other", kResolutionM, {}).id;
  store->CommitVersion(other, 1, kTimeMs, kScanSource, MakeChanges(1, 11), nullptr);
  EXPECT_EQ(store->ChangedLeavesSinceSnapshot(other), 11u);
  EXPECT_EQ(store->ChangedLeavesSinceSnapshot(id), 2u);
}

TEST_F(StoreTest, LoadSnapshotAtOrBeforeFindsTheNewestAtOrBelow) {
  auto store = Open();
  const int64_t id = store->CreateMap("m", kResolutionM, {}).id;
  const auto snapshot2 = MakeSnapshot(2, 30);
  const auto snapshot4 = MakeSnapshot(4, 50);
  for (uint64_t v = 1; v <= 5; ++v) {
    const core::ChangeSet* snapshot = v == 2 ? &snapshot2 : v == 4 ? &snapshot4 : nullptr;
    store->CommitVersion(id, v, kTimeMs, kScanSource, MakeChanges(v, 10), snapshot);
  }
  const Snapshot none = store->LoadSnapshotAtOrBefore(id, 1);
  EXPECT_EQ(none.version, 0u);
  EXPECT_TRUE(none.leaves.empty());
  EXPECT_EQ(store->LoadSnapshotAtOrBefore(id, 0).version, 0u);

  const Snapshot at2 = store->LoadSnapshotAtOrBefore(id, 2);
  EXPECT_EQ(at2.version, 2u);
  EXPECT_EQ(at2.leaves, snapshot2);
  EXPECT_EQ(store->LoadSnapshotAtOrBefore(id, 3).version, 2u);
  const Snapshot at5 = store->LoadSnapshotAtOrBefore(id, 5);
  EXPECT_EQ(at5.version, 4u);
  EXPECT_EQ(at5.leaves, snapshot4);
  EXPECT_EQ(store->LoadSnapshotAtOrBefore(id, UINT64_MAX).version, 4u);
}

TEST_F(StoreTest, LoadChangesReturnsHalfOpenRangeInOrder) {
  constexpr uint64_t kHead = 8;
  auto store = Open();
  const int64_t id = store->CreateMap("m", kResolutionM, {}).id;
  for (uint64_t v = 1; v <= kHead; ++v)
    store->CommitVersion(id, v, kTimeMs, kScanSource, MakeChanges(v, v * 3), nullptr);

  const auto all = store->LoadChanges(id, 0, kHead);
  ASSERT_EQ(all.size(), kHead);
  for (uint64_t v = 1; v <= kHead; ++v) EXPECT_EQ(all[v - 1], MakeChanges(v, v * 3)) << "version " << v;

  const auto middle = store->LoadChanges(id, 3, 6);  // versions 4, 5, 6
  ASSERT_EQ(middle.size(), 3u);
  EXPECT_EQ(middle[0], MakeChanges(4, 12));
  EXPECT_EQ(middle[2], MakeChanges(6, 18));
  EXPECT_EQ(store->LoadChanges(id, kHead - 1, kHead).size(), 1u);
  EXPECT_TRUE(store->LoadChanges(id, 5, 5).empty());
  EXPECT_TRUE(store->LoadChanges(id, kHead, kHead).empty());
}

TEST_F(StoreTest, EmptyChangeSetIsAValidVersion) {
  auto store = Open();
  const int64_t id = store->CreateMap("m", kResolutionM, {}).id;
  store->CommitVersion(id, 1, kTimeMs, kScanSource, core::ChangeSet{}, nullptr);
  EXPECT_TRUE(store->LoadChanges(id, 0, 1).at(0).empty());
  EXPECT_EQ(store->ListVersions(id).at(1).changed_leaves, 0u);
}

// ---- malformed requests and damaged data ------------------------------------------------------

TEST_F(StoreTest, LoadChangesRejectsBadRanges) {
  auto store = Open();
  const int64_t id = store->CreateMap("m", kResolutionM, {}).id;
  for (uint64_t v = 1; v <= 3; ++v) store->CommitVersion(id, v, kTimeMs, kScanSource, MakeChanges(v, 2), nullptr);

  EXPECT_TRUE(ThrowsError([&] { (void)store->LoadChanges(id, 0, 4); }, ErrorCode::kNotFound, "version_not_found"));
  EXPECT_TRUE(ThrowsError([&] { (void)store->LoadChanges(id, 3, 2); }, ErrorCode::kNotFound, "version_not_found"));
  EXPECT_TRUE(ThrowsError([&] { (void)store->LoadChanges(id, 4, 4); }, ErrorCode::kNotFound, "version_not_found"));
  EXPECT_TRUE(
      ThrowsError([&] { (void)store->LoadChanges(id, 0, UINT64_MAX); }, ErrorCode::kNotFound, "version_not_found"));
}

TEST_F(StoreTest, MissingVersionRowIsVersionNotFound) {
  int64_t id = 0;
  {
    auto store = Open();
    id = store->CreateMap("m", kResolutionM, {}).id;
    for (uint64_t v = 1; v <= 3; ++v) store->CommitVersion(id, v, kTimeMs, kScanSource, MakeChanges(v, 2), nullptr);
  }
  RawDb(DbPath()).Exec("DELETE FROM versions WHERE version = 2");
  auto store = Open();
  EXPECT_EQ(store->LoadChanges(id, 2, 3).size(), 1u);
  EXPECT_TRUE(ThrowsError([&] { (void)store->LoadChanges(id, 0, 3); }, ErrorCode::kNotFound, "version_not_found"));
}

std::string Hex(const std::string& bytes) {
  static constexpr char kDigits[] = "0123456789abcdef";
  std::string out;
  for (const char c : bytes) {
    out.push_back(kDigits[static_cast<unsigned char>(c) >> 4]);
    out.push_back(kDigits[static_cast<unsigned char>(c) & 15]);
  }
  return out;
}

TEST_F(StoreTest, CorruptStoredBlobIsAStorageError) {
  int64_t id = 0;
  {
    auto store = Open();
    id = store->CreateMap("m", kResolutionM, {}).id;
    const auto snapshot = MakeSnapshot(3, 10);
    for (uint64_t v = 1; v <= 3; ++v) {
      store->CommitVersion(id, v, kTimeMs, kScanSource, MakeChanges(v, 20), v == 3 ? &snapshot : nullptr);
    }
  }
  {
    RawDb raw(DbPath());
    raw.Exec("UPDATE versions SET diff = x'deadbeef' WHERE version = 2");  // not zstd at all
    // Valid zstd around bytes that are not an encoded change set.
    raw.Exec("UPDATE versions SET diff = x'" + Hex(Store::Compress("not a change set")) + "' WHERE version = 3");
    raw.Exec("UPDATE snapshots SET data = x'" + Hex(Store::Compress("MFD1")) + "'");
  }
  auto store = Open();
  EXPECT_EQ(store->LoadChanges(id, 0, 1).at(0), MakeChanges(1, 20));
  EXPECT_TRUE(ThrowsError([&] { (void)store->LoadChanges(id, 1, 2); }, ErrorCode::kStorage, "storage_error"));
  EXPECT_TRUE(ThrowsError([&] { (void)store->LoadChanges(id, 2, 3); }, ErrorCode::kStorage, "storage_error"));
  EXPECT_TRUE(ThrowsError([&] { (void)store->LoadSnapshotAtOrBefore(id, 3); }, ErrorCode::kStorage, "storage_error"));
}

// ---- the measurement log and initial guesses (schema 2) --------------------------------------------

core::RecordedScan Scan(uint64_t seed) {
  core::RecordedScan scan;
  scan.origin_map = Eigen::Vector3f(0.1f * static_cast<float>(seed), -0.5f, 1.25f);
  scan.max_range_m = seed % 2 == 0 ? -1.0 : 4.5;
  for (uint64_t i = 0; i < 50 + seed; ++i) scan.endpoints.push_back((seed << 20) + 3 * i + 1);
  return scan;
}

void ExpectSameScan(const core::RecordedScan& a, const core::RecordedScan& b) {
  EXPECT_EQ(a.origin_map, b.origin_map);
  EXPECT_EQ(a.max_range_m, b.max_range_m);
  EXPECT_EQ(a.endpoints, b.endpoints);
}

TEST_F(StoreTest, MeasurementsAreLoggedInOrderWithTheirVersion) {
  auto store = Open();
  const int64_t id = store->CreateMap("m", kResolutionM, {}).id;
  const int64_t other = store->CreateMap("other", kResolutionM, {}).id;
  // 150 scans over three versions (more than one read chunk), one appended under version 2.
  std::vector<core::RecordedScan> all;
  std::vector<core::RecordedScan> batch;
  for (uint64_t i = 0; i < 100; ++i) batch.push_back(Scan(i));
  store->CommitVersion(id, 1, kTimeMs, kScanSource, MakeChanges(1, 10), nullptr, &batch);
  all.insert(all.end(), batch.begin(), batch.end());
  batch.clear();
  for (uint64_t i = 100; i < 149; ++i) batch.push_back(Scan(i));
  store->CommitVersion(id, 2, kTimeMs, kScanSource, MakeChanges(2, 10), nullptr, &batch);
  all.insert(all.end(), batch.begin(), batch.end());
  store->AppendMeasurements(id, 2, {Scan(149)});
  all.push_back(Scan(149));
  store->CommitVersion(other, 1, kTimeMs, kScanSource, MakeChanges(3, 10), nullptr, &batch);

  std::vector<core::RecordedScan> read;
  store->ForEachMeasurement(id, 2, [&](const core::RecordedScan& s) { read.push_back(s); });
  ASSERT_EQ(read.size(), all.size());
  for (size_t i = 0; i < all.size(); ++i) ExpectSameScan(read[i], all[i]);
  size_t up_to_1 = 0;
  store->ForEachMeasurement(id, 1, [&](const core::RecordedScan&) { ++up_to_1; });
  EXPECT_EQ(up_to_1, 100u);
  const Store::MeasurementCount count = store->CountMeasurements(id);
  EXPECT_EQ(count.scans, 150u);
  uint64_t endpoints = 0;
  for (const auto& s : all) endpoints += s.endpoints.size();
  EXPECT_EQ(count.endpoints, endpoints);
  EXPECT_GT(count.bytes, 0u);

  // A refused commit logs nothing; a future version cannot take measurements.
  EXPECT_TRUE(ThrowsError([&] { store->CommitVersion(id, 7, kTimeMs, kScanSource, MakeChanges(4, 5), nullptr, &batch); },
                          ErrorCode::kConflict, "version_conflict"));
  EXPECT_TRUE(ThrowsError([&] { store->AppendMeasurements(id, 3, {Scan(1)}); }, ErrorCode::kConflict,
                          "version_conflict"));
  EXPECT_EQ(store->CountMeasurements(id).scans, 150u);

  // They survive a reopen, and go with their map.
  store.reset();
  store = Open();
  EXPECT_EQ(store->CountMeasurements(id).scans, 150u);
  store->DeleteMap(id);
  EXPECT_EQ(RawDb(DbPath()).QueryInt("SELECT COUNT(*) FROM measurements WHERE map_id = " + std::to_string(id)), 0);
  EXPECT_EQ(store->CountMeasurements(other).scans, batch.size());
  EXPECT_TRUE(ThrowsError([&] { (void)store->CountMeasurements(id); }, ErrorCode::kNotFound, "map_not_found"));
}

TEST_F(StoreTest, CorruptMeasurementIsAnError) {
  auto store = Open();
  const int64_t id = store->CreateMap("m", kResolutionM, {}).id;
  const std::vector<core::RecordedScan> scans = {Scan(1)};
  store->CommitVersion(id, 1, kTimeMs, kScanSource, MakeChanges(1, 10), nullptr, &scans);
  RawDb(DbPath()).Exec("UPDATE measurements SET data = x'00112233'");
  EXPECT_TRUE(ThrowsError([&] { store->ForEachMeasurement(id, 1, [](const core::RecordedScan&) {}); },
                          ErrorCode::kStorage, "storage_error"));
}

TEST_F(StoreTest, InitialGuessesBelongToTheirMap) {
  auto store = Open();
  const int64_t id = store->CreateMap("m", kResolutionM, {}).id;
  const int64_t other = store->CreateMap("other", kResolutionM, {}).id;
  InitialGuessRecord record;
  record.map_id = id;
  record.name = "room";
  record.kind = "mesh";
  record.format = "off";
  record.scale_to_m = 0.001;
  record.transform_json = "[1,0,0,0,0,1,0,0,0,0,1,0,0,0,0,1]";
  record.info_json = R"({"triangles":12})";
  const std::string file(100000, 'x');
  const InitialGuessRecord a = store->AddInitialGuess(record, file);
  const InitialGuessRecord b = store->AddInitialGuess(record, "OFF");
  EXPECT_GT(a.id, 0);
  EXPECT_GT(b.id, a.id);
  EXPECT_LT(a.data_bytes, file.size());  // stored compressed
  EXPECT_EQ(store->LoadInitialGuessFile(id, a.id), file);
  EXPECT_EQ(store->GetInitialGuess(id, b.id).name, "room");
  EXPECT_EQ(store->ListInitialGuesses(id).size(), 2u);
  EXPECT_TRUE(store->ListInitialGuesses(other).empty());
  // Another map's id is not found from this one.
  EXPECT_TRUE(ThrowsError([&] { (void)store->GetInitialGuess(other, a.id); }, ErrorCode::kNotFound,
                          "initial_guess_not_found"));
  EXPECT_TRUE(ThrowsError([&] { store->DeleteInitialGuess(other, a.id); }, ErrorCode::kNotFound,
                          "initial_guess_not_found"));
  const InitialGuessRecord moved = store->UpdateInitialGuessPlacement(id, a.id, "[2]", R"({"aligned":true})");
  EXPECT_EQ(moved.transform_json, "[2]");
  EXPECT_EQ(moved.info_json, R"({"aligned":true})");
  store->DeleteInitialGuess(id, a.id);
  EXPECT_TRUE(ThrowsError([&] { (void)store->LoadInitialGuessFile(id, a.id); }, ErrorCode::kNotFound,
                          "initial_guess_not_found"));
  // A deleted map takes its models along; ids are not reused.
  store->DeleteMap(id);
  EXPECT_EQ(RawDb(DbPath()).QueryInt("SELECT COUNT(*) FROM initial_guesses"), 0);
  record.map_id = other;
  EXPECT_GT(store->AddInitialGuess(record, "OFF").id, b.id);
  record.map_id = id;
  EXPECT_TRUE(ThrowsError([&] { (void)store->AddInitialGuess(record, "OFF"); }, ErrorCode::kNotFound, "map_not_found"));
}

TEST_F(StoreTest, SchemaOneDatabaseIsUpgradedKeepingItsMaps) {
  int64_t id = 0;
  {
    auto store = Open();
    id = store->CreateMap("old", kResolutionM, {}).id;
    store->CommitVersion(id, 1, kTimeMs, kScanSource, MakeChanges(1, 10), nullptr);
  }
  {
    // What a schema-1 database is: the same without the tables migration 2 adds.
    RawDb raw(DbPath());
    raw.Exec(
        "DROP TABLE session_grids; DROP TABLE map_retention; DROP TABLE trajectory_nodes; DROP TABLE stream_sessions; "
        "DROP TABLE measurements; "
        "DROP TABLE initial_guesses; "
        "DROP TABLE tokens; DROP TABLE version_index; PRAGMA user_version = 1;");
  }
  auto store = Open();
  // 1 -> 2 -> 3 (tokens) -> 4 (trajectories) -> 5 (history index) -> 6 (session grids)
  EXPECT_EQ(store->SchemaVersion(), 6);
  EXPECT_EQ(store->GetMap(id).version, 1u);
  EXPECT_EQ(store->LoadChanges(id, 0, 1).at(0), MakeChanges(1, 10));
  EXPECT_EQ(store->CountMeasurements(id).scans, 0u);  // scans fused before the upgrade were not recorded
  const std::vector<core::RecordedScan> scans = {Scan(2)};
  store->CommitVersion(id, 2, kTimeMs, kScanSource, MakeChanges(2, 10), nullptr, &scans);
  EXPECT_EQ(store->CountMeasurements(id).scans, 1u);
}

// ---- schema -----------------------------------------------------------------------------------

TEST_F(StoreTest, NewDatabaseIsMigratedAndReopensAtTheSameVersion) {
  int schema = 0;
  {
    auto store = Open();
    schema = store->SchemaVersion();
    EXPECT_GE(schema, 1);
  }
  EXPECT_EQ(RawDb(DbPath()).QueryInt("PRAGMA user_version"), schema);
  auto store = Open();
  EXPECT_EQ(store->SchemaVersion(), schema);
}

TEST_F(StoreTest, RefusesSchemaNewerThanTheCode) {
  int newer = 0;
  {
    auto store = Open();
    store->CreateMap("m", kResolutionM, {});
    newer = store->SchemaVersion() + 1;
  }
  RawDb(DbPath()).Exec("PRAGMA user_version = " + std::to_string(newer));
  EXPECT_TRUE(ThrowsError([&] { Store store(OptionsFor(DbPath())); }, ErrorCode::kStorage, "schema_too_new"));
  RawDb raw(DbPath());
  EXPECT_EQ(raw.QueryInt("PRAGMA user_version"), newer);  // left untouched
  EXPECT_EQ(raw.QueryInt("SELECT COUNT(*) FROM maps"), 1);
}

TEST_F(StoreTest, RefusesAFileThatIsNotADatabase) {
  {
    std::FILE* file = std::fopen(DbPath().c_str(), "wb");
    ASSERT_NE(file, nullptr);
    const std::string junk(4096, 'x');
    std::fwrite(junk.data(), 1, junk.size(), file);
    std::fclose(file);
  }
  EXPECT_TRUE(ThrowsError([&] { Store store(OptionsFor(DbPath())); }, ErrorCode::kStorage, "storage_error"));
}

TEST_F(StoreTest, RefusesAnUnopenablePath) {
  const std::string path = dir_.File("no/such/dir/maps.db");
  EXPECT_TRUE(ThrowsError([&] { Store store(OptionsFor(path)); }, ErrorCode::kStorage, "storage_error"));
}

// ---- threads ----------------------------------------------------------------------------------

TEST_F(StoreTest, ConcurrentWritersToOneMapNeverSkipOrRepeatAVersion) {
  constexpr int kThreads = 4;
  constexpr uint64_t kTarget = 60;
  auto store = Open();
  const int64_t id = store->CreateMap("shared", kResolutionM, {}).id;
  const int64_t other = store->CreateMap("other", kResolutionM, {}).id;
  std::atomic<int> conflicts{0};
  std::atomic<bool> done{false};
  std::vector<std::thread> threads;
  for (int t = 0; t < kThreads; ++t) {
    threads.emplace_back([&] {
      for (;;) {
        const uint64_t head = store->GetMap(id).version;
        if (head >= kTarget) return;
        try {
          store->CommitVersion(id, head + 1, kTimeMs, kScanSource, MakeChanges(head + 1, 30), nullptr);
        } catch (const core::Error& error) {
          if (error.code() != ErrorCode::kConflict) {
            ADD_FAILURE() << error.what() << " " << error.detail();
            return;
          }
          ++conflicts;
        }
      }
    });
  }
  std::thread reader([&] {
    uint64_t writes = 0;
    while (!done) {
      (void)store->ListMaps();
      const auto versions = store->ListVersions(id);
      EXPECT_EQ(versions.back().version + 1, versions.size());
      ++writes;
      store->CommitVersion(other, writes, kTimeMs, kScanSource, MakeChanges(writes, 5), nullptr);
    }
  });
  for (auto& thread : threads) thread.join();
  done = true;
  reader.join();

  EXPECT_EQ(store->GetMap(id).version, kTarget);
  const auto changes = store->LoadChanges(id, 0, kTarget);
  ASSERT_EQ(changes.size(), kTarget);
  for (uint64_t v = 1; v <= kTarget; ++v) EXPECT_EQ(changes[v - 1], MakeChanges(v, 30)) << "version " << v;
  RecordProperty("conflicts", conflicts.load());
}

// ---- compression ------------------------------------------------------------------------------

TEST(CompressTest, RoundTripsAnySize) {
  constexpr size_t kSmallBytes = size_t{1} << 20;
  constexpr size_t kLargeBytes = size_t{20} << 20;  // beyond Decompress's initial buffer, so it grows
  std::mt19937 rng(7);
  for (const size_t size : {size_t{0}, size_t{1}, size_t{1000}, kSmallBytes, kLargeBytes}) {
    std::string raw(size, '\0');
    for (size_t i = 0; i < size; ++i) raw[i] = static_cast<char>(i % 251 < 128 ? rng() : i % 7);
    const std::string compressed = Store::Compress(raw);
    EXPECT_EQ(Store::Decompress(compressed), raw) << "size " << size;
    if (size <= kSmallBytes) {
      EXPECT_EQ(Store::Decompress(Store::Compress(raw, 19)), raw) << "size " << size << " level 19";
    }
  }
}

TEST(CompressTest, DecodesFramesWithoutDeclaredSize) {
  const std::string raw = core::Encode(MakeChanges(5, 5000));
  // Streaming writers (zstd's CLI reading a pipe, other clients) may omit the content size.
  std::unique_ptr<ZSTD_CCtx, decltype(&ZSTD_freeCCtx)> context(ZSTD_createCCtx(), &ZSTD_freeCCtx);
  ZSTD_CCtx_setParameter(context.get(), ZSTD_c_contentSizeFlag, 0);
  std::string compressed(ZSTD_compressBound(raw.size()), '\0');
  const size_t size = ZSTD_compress2(context.get(), compressed.data(), compressed.size(), raw.data(), raw.size());
  ASSERT_FALSE(ZSTD_isError(size));
  compressed.resize(size);
  ASSERT_EQ(ZSTD_getFrameContentSize(compressed.data(), compressed.size()), ZSTD_CONTENTSIZE_UNKNOWN);
  EXPECT_EQ(Store::Decompress(compressed), raw);
}

TEST(CompressTest, ChangesCompressAsTheirEncodingWithTheSizeDeclared) {
  // 300 000 changes: several of EncodeChunks' 1 MiB pieces.
  for (const size_t count : {size_t{0}, size_t{1}, size_t{5000}, size_t{300'000}}) {
    const core::ChangeSet changes = MakeChanges(9, count);
    const std::string raw = core::Encode(changes);
    const std::string compressed = Store::CompressChanges(changes);
    EXPECT_EQ(ZSTD_getFrameContentSize(compressed.data(), compressed.size()), raw.size()) << count;
    EXPECT_EQ(Store::Decompress(compressed), raw) << count;
    EXPECT_EQ(Store::Decompress(Store::CompressChanges(changes, 19)), raw) << count << " level 19";
  }
}

TEST(CompressTest, DecodesConcatenatedFrames) {
  EXPECT_EQ(Store::Decompress(Store::Compress("first ") + Store::Compress("second")), "first second");
}

TEST(CompressTest, EnforcesTheOutputLimit) {
  const std::string raw(100'000, 'a');
  const std::string compressed = Store::Compress(raw);
  EXPECT_EQ(Store::Decompress(compressed, raw.size()), raw);  // exactly at the limit is fine
  EXPECT_TRUE(ThrowsError([&] { (void)Store::Decompress(compressed, raw.size() - 1); }, ErrorCode::kInvalidArgument,
                          "invalid_diff"));
  // Concatenated frames: each declares a size under the limit, together they exceed it.
  const std::string twice = compressed + compressed;
  EXPECT_TRUE(ThrowsError([&] { (void)Store::Decompress(twice, raw.size() + 10); }, ErrorCode::kInvalidArgument,
                          "invalid_diff"));
}

TEST(CompressTest, CorruptInputThrowsInvalidDiff) {
  const std::string raw = core::Encode(MakeChanges(3, 2000));
  const std::string good = Store::Compress(raw);
  std::string flipped = good;
  flipped[flipped.size() / 2] = static_cast<char>(flipped[flipped.size() / 2] ^ 0x40);
  const std::vector<std::pair<std::string, std::string>> cases = {
      {"empty", ""},
      {"garbage", "definitely not zstd"},
      {"truncated", good.substr(0, good.size() / 2)},
      {"header only", good.substr(0, 6)},
      {"flipped byte", flipped},
      {"trailing junk", good + "junk"},
  };
  for (const auto& [name, input] : cases) {
    EXPECT_TRUE(ThrowsError([&] { (void)Store::Decompress(input); }, ErrorCode::kInvalidArgument, "invalid_diff"))
        << name;
  }
}

// ---- crash safety -----------------------------------------------------------------------------

constexpr uint64_t kSnapshotEvery = 5;

size_t LeavesOf(uint64_t version) { return 200 + (version * 617) % 3000; }
core::ChangeSet ChangesOf(uint64_t version) { return MakeChanges(version, LeavesOf(version)); }
core::ChangeSet SnapshotOf(uint64_t version) { return MakeSnapshot(version + 1000, 4000); }

/// The child: commits versions from the current head on, writing each version number to `ack_fd`
/// only after CommitVersion returned. Never returns into gtest.
[[noreturn]] void RunWriter(const std::string& path, SyncMode sync, int64_t map_id, int ack_fd) {
  try {
    Store store(OptionsFor(path, sync));
    for (uint64_t version = store.GetMap(map_id).version + 1;; ++version) {
      const core::ChangeSet snapshot = SnapshotOf(version);
      store.CommitVersion(map_id, version, kTimeMs + static_cast<int64_t>(version), kScanSource, ChangesOf(version),
                          version % kSnapshotEvery == 0 ? &snapshot : nullptr);
      if (write(ack_fd, &version, sizeof version) != sizeof version) _exit(3);
    }
  } catch (...) {
    _exit(2);
  }
}

/// Kills and reaps the child if a failed assertion leaves the test before it did.
class ChildGuard {
 public:
  explicit ChildGuard(pid_t pid) : pid_(pid) {}
  ~ChildGuard() {
    if (pid_ <= 0) return;
    kill(pid_, SIGKILL);
    waitpid(pid_, nullptr, 0);
  }
  ChildGuard(const ChildGuard&) = delete;
  ChildGuard& operator=(const ChildGuard&) = delete;
  /// Kills the child and returns its wait status.
  int KillAndWait() {
    kill(pid_, SIGKILL);
    int status = 0;
    const pid_t reaped = waitpid(pid_, &status, 0);
    pid_ = 0;
    return reaped > 0 ? status : -1;
  }

 private:
  pid_t pid_;
};

class CrashTest : public ::testing::TestWithParam<SyncMode> {};

TEST_P(CrashTest, KilledWriterLeavesOnlyWholeAcknowledgedVersions) {
  constexpr int kRounds = 5;
  TempDir dir;
  const std::string path = dir.File("crash.db");
  int64_t map_id = 0;
  {
    Store store(OptionsFor(path, GetParam()));
    map_id = store.CreateMap("crash", kResolutionM, {}).id;
  }
  const auto seed = std::random_device{}();
  SCOPED_TRACE("seed " + std::to_string(seed));
  std::mt19937 rng(seed);
  uint64_t acknowledged = 0;
  int in_flight_survived = 0;  // rounds where the kill came after the commit but before its ack

  for (int round = 0; round < kRounds; ++round) {
    SCOPED_TRACE("round " + std::to_string(round));
    int fds[2];
    ASSERT_EQ(pipe(fds), 0);
    const pid_t child = fork();
    ASSERT_GE(child, 0);
    if (child == 0) {
      close(fds[0]);
      RunWriter(path, GetParam(), map_id, fds[1]);
    }
    close(fds[1]);
    ChildGuard guard(child);

    // Let it acknowledge a few versions, then kill it at an arbitrary point of its next commit.
    const int acks_before_kill = std::uniform_int_distribution<int>(1, 15)(rng);
    for (int i = 0; i < acks_before_kill; ++i) {
      uint64_t version = 0;
      ASSERT_EQ(read(fds[0], &version, sizeof version), static_cast<ssize_t>(sizeof version)) << "writer died early";
      EXPECT_EQ(version, acknowledged + 1);
      acknowledged = version;
    }
    usleep(std::uniform_int_distribution<useconds_t>(0, 5000)(rng));
    const int status = guard.KillAndWait();
    // Versions acknowledged between the last read and the kill are still in the pipe.
    for (uint64_t version = 0; read(fds[0], &version, sizeof version) == sizeof version;) acknowledged = version;
    close(fds[0]);
    ASSERT_TRUE(WIFSIGNALED(status) && WTERMSIG(status) == SIGKILL) << "writer exited with status " << status;

    Store store(OptionsFor(path, GetParam()));
    const uint64_t head = store.GetMap(map_id).version;
    // Everything acknowledged is there; at most the one version in flight when killed is extra.
    ASSERT_GE(head, acknowledged);
    ASSERT_LE(head, acknowledged + 1);
    const auto versions = store.ListVersions(map_id);
    ASSERT_EQ(versions.size(), head + 1) << "versions beyond the head or holes below it";
    const auto changes = store.LoadChanges(map_id, 0, head);
    ASSERT_EQ(changes.size(), head);
    for (uint64_t v = 1; v <= head; ++v) {
      ASSERT_EQ(changes[v - 1], ChangesOf(v)) << "version " << v;
      ASSERT_EQ(versions[v].changed_leaves, LeavesOf(v));
      ASSERT_EQ(versions[v].has_snapshot, v % kSnapshotEvery == 0) << "version " << v;
    }
    const Snapshot snapshot = store.LoadSnapshotAtOrBefore(map_id, head);
    ASSERT_EQ(snapshot.version, head - head % kSnapshotEvery);
    if (snapshot.version > 0) {
      ASSERT_EQ(snapshot.leaves, SnapshotOf(snapshot.version));
    }
    if (head == acknowledged + 1) ++in_flight_survived;
    acknowledged = head;  // the next writer continues from the head
  }
  RawDb raw(path);
  EXPECT_EQ(raw.QueryText("PRAGMA integrity_check"), "ok");
  EXPECT_EQ(raw.QueryText("PRAGMA foreign_key_check"), "");
  RecordProperty("versions_committed", static_cast<int>(acknowledged));
  RecordProperty("in_flight_commits_survived", in_flight_survived);
}

INSTANTIATE_TEST_SUITE_P(SyncModes, CrashTest, ::testing::Values(SyncMode::kNormal, SyncMode::kFull),
                         [](const auto& info) { return info.param == SyncMode::kFull ? "Full" : "Normal"; });

}  // namespace
}  // namespace mapfuse::storage
