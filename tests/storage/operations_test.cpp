// Operations of the store (issue 9): the exclusive database lock, a full disk as a typed error that
// changes nothing, online backup and restore. Each test works in its own mkdtemp directory.
#include <gtest/gtest.h>
#include <sqlite3.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <functional>
#include <string>

#include "mapfuse/core/change_set.h"
#include "mapfuse/core/error.h"
#include "mapfuse/storage/backup.h"
#include "mapfuse/storage/store.h"
#include "testing/temp_dir.h"

namespace mapfuse::storage {
namespace {

using core::ErrorCode;

constexpr double kResolutionM = 0.05;
constexpr int64_t kTimeMs = 1'700'000'000'000;
constexpr const char* kSource = R"({"kind":"scan"})";

using testing::TempDir;

StoreOptions OptionsFor(const std::string& path, uint64_t max_db_bytes = 0) {
  StoreOptions options;
  options.path = path;
  options.sync = SyncMode::kNormal;
  options.max_db_bytes = max_db_bytes;
  return options;
}

/// `count` distinct full-depth new leaves; different seeds give different addresses. Incompressible
/// enough (spread addresses and values) that the stored size grows with `count`.
core::ChangeSet NewLeaves(uint64_t seed, size_t count) {
  core::ChangeSet set;
  uint64_t morton = seed * 1'000'003;
  for (size_t i = 0; i < count; ++i) {
    morton += 1 + (i * 2654435761u + seed) % 997;
    core::LeafChange change;
    change.address = core::NodeAddress{morton, core::kTreeDepth};
    change.after = {true, 0.01f * static_cast<float>((i * 7919 + seed) % 1000)};
    set.changes.push_back(change);
  }
  return set;
}

::testing::AssertionResult ThrowsError(const std::function<void()>& action, ErrorCode code,
                                       const std::string& reason) {
  try {
    action();
  } catch (const core::Error& error) {
    if (error.code() == code && error.reason() == reason) return ::testing::AssertionSuccess();
    return ::testing::AssertionFailure() << "threw '" << error.reason() << "' (" << error.what() << "; "
                                         << error.detail() << "), expected '" << reason << "'";
  } catch (const std::exception& error) {
    return ::testing::AssertionFailure() << "threw a non-core::Error: " << error.what();
  }
  return ::testing::AssertionFailure() << "did not throw";
}

std::string IntegrityOf(const std::string& path) {
  sqlite3* db = nullptr;
  sqlite3_open_v2(path.c_str(), &db, SQLITE_OPEN_READONLY, nullptr);
  sqlite3_stmt* stmt = nullptr;
  std::string out;
  if (sqlite3_prepare_v2(db, "PRAGMA integrity_check", -1, &stmt, nullptr) == SQLITE_OK &&
      sqlite3_step(stmt) == SQLITE_ROW) {
    out = reinterpret_cast<const char*>(sqlite3_column_text(stmt, 0));
  }
  sqlite3_finalize(stmt);
  sqlite3_close(db);
  return out;
}

// ---- the exclusive lock ------------------------------------------------------------------------

TEST(DatabaseLockTest, SecondStoreOnTheSameFileIsRefusedWithThePid) {
  TempDir dir;
  const std::string path = dir.File("maps.db");
  {
    Store first(OptionsFor(path));
    (void)first.CreateMap("m", kResolutionM, {});
    try {
      Store second(OptionsFor(path));
      ADD_FAILURE() << "a second Store opened the file";
    } catch (const core::Error& e) {
      EXPECT_EQ(e.reason(), "database_locked");
      EXPECT_EQ(e.code(), ErrorCode::kStorage);
      const std::string message = e.what();
      EXPECT_NE(message.find(path), std::string::npos) << message;
      EXPECT_NE(message.find("(pid " + std::to_string(getpid()) + ")"), std::string::npos) << message;
    }
    EXPECT_EQ(first.ListMaps().size(), 1u);  // the holder is unaffected
  }
  Store again(OptionsFor(path));  // released on close
  EXPECT_EQ(again.ListMaps().size(), 1u);
}

TEST(DatabaseLockTest, InMemoryAndUnlockedStoresTakeNoLock) {
  TempDir dir;
  const std::string path = dir.File("maps.db");
  Store a(OptionsFor(":memory:"));
  Store b(OptionsFor(":memory:"));
  StoreOptions unlocked = OptionsFor(path);
  unlocked.exclusive_lock = false;
  Store c(unlocked);
  Store d(unlocked);
  EXPECT_FALSE(std::filesystem::exists(path + ".lock"));
}

// ---- disk full ---------------------------------------------------------------------------------

TEST(DiskFullTest, FullDatabaseIsInsufficientStorageAndChangesNothing) {
  TempDir dir;
  const std::string path = dir.File("maps.db");
  int64_t kept = 0, filler = 0;
  uint64_t head = 0;
  {
    Store store(OptionsFor(path, 256 << 10));
    kept = store.CreateMap("kept", kResolutionM, {}).id;
    filler = store.CreateMap("filler", kResolutionM, {}).id;
    bool full = false;
    for (uint64_t v = 1; v < 1000 && !full; ++v) {
      try {
        store.CommitVersion(filler, v, kTimeMs, kSource, NewLeaves(v, 2000), nullptr);
        head = v;
      } catch (const core::Error& e) {
        ASSERT_EQ(e.reason(), "insufficient_storage") << e.what() << " " << e.detail();
        EXPECT_EQ(e.code(), ErrorCode::kInsufficientStorage);
        full = true;
      }
    }
    ASSERT_TRUE(full) << "the cap was never reached";
    // Nothing of the refused version was stored, the rest is intact.
    EXPECT_EQ(store.GetMap(filler).version, head);
    EXPECT_EQ(store.ListVersions(filler).size(), head + 1);
    EXPECT_EQ(store.LoadChanges(filler, head - 1, head).at(0), NewLeaves(head, 2000));
    EXPECT_TRUE(ThrowsError([&] { (void)store.CreateMap("more", kResolutionM, {}); },
                            ErrorCode::kInsufficientStorage, "insufficient_storage") ||
                store.ListMaps().size() == 3);

    // Space returns: the next write succeeds on the same Store.
    store.DeleteMap(filler);
    store.CommitVersion(kept, 1, kTimeMs, kSource, NewLeaves(7, 2000), nullptr);
    EXPECT_EQ(store.GetMap(kept).version, 1u);
  }
  EXPECT_EQ(IntegrityOf(path), "ok");
}

// ---- backup and restore ------------------------------------------------------------------------

TEST(BackupTest, BackupOfAnOpenDatabaseRestoresEveryVersion) {
  TempDir dir;
  const std::string path = dir.File("maps.db");
  const std::string backup = dir.File("backup.db");
  Store store(OptionsFor(path));
  const int64_t id = store.CreateMap("m", kResolutionM, {}).id;
  for (uint64_t v = 1; v <= 5; ++v) store.CommitVersion(id, v, kTimeMs, kSource, NewLeaves(v, 300), nullptr);

  const BackupReport report = BackupDatabase(path, backup);  // while `store` holds the lock
  EXPECT_EQ(report.maps, 1u);
  EXPECT_GE(report.schema_version, 2);
  EXPECT_FALSE(std::filesystem::exists(backup + "-wal"));  // one self-contained file
  EXPECT_EQ(IntegrityOf(backup), "ok");
  store.CommitVersion(id, 6, kTimeMs, kSource, NewLeaves(6, 300), nullptr);

  EXPECT_TRUE(
      ThrowsError([&] { (void)RestoreDatabase(backup, path); }, ErrorCode::kStorage, "database_locked"));
  EXPECT_TRUE(
      ThrowsError([&] { (void)BackupDatabase(path, backup); }, ErrorCode::kInvalidArgument, "backup_exists"));
  EXPECT_TRUE(ThrowsError([&] { (void)BackupDatabase(dir.File("none.db"), dir.File("b2.db")); },
                          ErrorCode::kNotFound, "database_not_found"));
}

TEST(BackupTest, RestoreReplacesTheDatabaseEvenWithAStaleWal) {
  TempDir dir;
  const std::string path = dir.File("maps.db");
  const std::string backup = dir.File("backup.db");
  int64_t id = 0;
  {
    Store store(OptionsFor(path));
    id = store.CreateMap("m", kResolutionM, {}).id;
    for (uint64_t v = 1; v <= 3; ++v)
      store.CommitVersion(id, v, kTimeMs, kSource, NewLeaves(v, 300), nullptr);
    (void)BackupDatabase(path, backup);
  }
  // A writer that dies without closing (as under kill -9) leaves its versions in the -wal file.
  const pid_t child = fork();
  ASSERT_GE(child, 0);
  if (child == 0) {
    try {
      Store store(OptionsFor(path));
      for (uint64_t v = 4; v <= 8; ++v)
        store.CommitVersion(id, v, kTimeMs, kSource, NewLeaves(v, 300), nullptr);
      _exit(0);  // with `store` open: no checkpoint, the WAL stays
    } catch (...) {
      _exit(2);
    }
  }
  int status = 0;
  ASSERT_EQ(waitpid(child, &status, 0), child);
  ASSERT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0);
  ASSERT_TRUE(std::filesystem::exists(path + "-wal"));
  const BackupReport restored = RestoreDatabase(backup, path);
  EXPECT_EQ(restored.maps, 1u);
  Store store(OptionsFor(path));
  EXPECT_EQ(store.GetMap(id).version, 3u);
  EXPECT_EQ(store.LoadChanges(id, 0, 3).at(2), NewLeaves(3, 300));
  store.CommitVersion(id, 4, kTimeMs, kSource, NewLeaves(40, 300), nullptr);  // writable again
  EXPECT_EQ(store.GetMap(id).version, 4u);
}

TEST(BackupTest, RestoreRefusesAFileThatIsNotAMapfuseDatabase) {
  TempDir dir;
  const std::string junk = dir.File("junk.db");
  std::ofstream(junk) << std::string(8192, 'x');
  EXPECT_TRUE(ThrowsError([&] { (void)RestoreDatabase(junk, dir.File("maps.db")); }, ErrorCode::kStorage,
                          "storage_error"));
  EXPECT_FALSE(std::filesystem::exists(dir.File("maps.db")));
}

}  // namespace
}  // namespace mapfuse::storage
