// Backup and restore through sqlite3_backup: the copy is page by page inside SQLite, so it sees the
// write-ahead log of a live database (a plain file copy of a WAL database misses what is only in
// the -wal file, or catches it half checkpointed). One step over all pages is one read transaction
// on the source: a consistent state even while the server commits versions meanwhile.
#include "mapfuse/storage/backup.h"

#include <fcntl.h>
#include <sqlite3.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <filesystem>
#include <utility>

#include "db_lock.h"
#include "mapfuse/core/error.h"
#include "migrations.h"
#include "sqlite.h"

namespace mapfuse::storage {
namespace {

constexpr int kBusyTimeoutMs = 5000;
constexpr int kBusyRetries = 100;  // x 50 ms: a checkpoint or recovery of the source in progress

/// An owning sqlite3 handle opened with `flags`; throws core::Error naming `path`.
class Handle {
 public:
  Handle(const std::string& path, int flags) {
    const int rc = sqlite3_open_v2(path.c_str(), &db_, flags | SQLITE_OPEN_NOMUTEX, nullptr);
    if (rc != SQLITE_OK) {
      std::string detail =
          std::string(db_ != nullptr ? sqlite3_errmsg(db_) : sqlite3_errstr(rc)) + " (" + path + ")";
      sqlite3_close_v2(db_);
      db_ = nullptr;
      throw core::Error(core::ErrorCode::kStorage, "storage_error", "cannot open the database '" + path + "'",
                        std::move(detail));
    }
    sqlite3_extended_result_codes(db_, 1);
    sqlite3_busy_timeout(db_, kBusyTimeoutMs);
  }
  ~Handle() { sqlite3_close_v2(db_); }
  Handle(const Handle&) = delete;
  Handle& operator=(const Handle&) = delete;

  [[nodiscard]] sqlite3* get() const { return db_; }

  void Exec(const std::string& sql) {
    const int rc = sqlite3_exec(db_, sql.c_str(), nullptr, nullptr, nullptr);
    if (rc != SQLITE_OK) sqlite::ThrowError(db_, rc, sql);
  }

  /// The first column of the first row as text ("" when there is none).
  std::string QueryText(const std::string& sql) {
    sqlite3_stmt* stmt = nullptr;
    int rc = sqlite3_prepare_v2(db_, sql.c_str(), -1, &stmt, nullptr);
    if (rc != SQLITE_OK) sqlite::ThrowError(db_, rc, sql);
    std::string out;
    rc = sqlite3_step(stmt);
    if (rc == SQLITE_ROW && sqlite3_column_text(stmt, 0) != nullptr) {
      out = reinterpret_cast<const char*>(sqlite3_column_text(stmt, 0));
    }
    sqlite3_finalize(stmt);
    if (rc != SQLITE_ROW && rc != SQLITE_DONE) sqlite::ThrowError(db_, rc, sql);
    return out;
  }

 private:
  sqlite3* db_ = nullptr;
};

/// Copies every page of `from` into `to` in one step (one read transaction on `from`).
void CopyPages(Handle& from, Handle& to) {
  sqlite3_backup* backup = sqlite3_backup_init(to.get(), "main", from.get(), "main");
  if (backup == nullptr)
    sqlite::ThrowError(to.get(), sqlite3_extended_errcode(to.get()), "backup could not start");
  int rc = SQLITE_OK;
  for (int attempt = 0; attempt < kBusyRetries; ++attempt) {
    rc = sqlite3_backup_step(backup, -1);
    if (rc != SQLITE_BUSY && rc != SQLITE_LOCKED) break;
    sqlite3_sleep(50);
  }
  const int finish = sqlite3_backup_finish(backup);  // reports the step's error on the destination
  if (rc != SQLITE_DONE) {
    // A failure reading the source leaves its code on the source handle, one writing the copy on
    // the destination's (e.g. SQLITE_FULL).
    const bool source = sqlite3_errcode(from.get()) != SQLITE_OK && finish == SQLITE_OK;
    sqlite::ThrowError(source ? from.get() : to.get(), rc, "the backup copy failed");
  }
}

/// Checks that `db` is a whole mapfuse database and describes it.
BackupReport Describe(Handle& db, const std::string& path) {
  const std::string check = db.QueryText("PRAGMA quick_check");
  if (check != "ok") {
    throw core::Error(core::ErrorCode::kStorage, "storage_error",
                      "the copy '" + path + "' failed its integrity check", check);
  }
  BackupReport report;
  report.schema_version = std::stoi(db.QueryText("PRAGMA user_version"));
  if (report.schema_version <= 0 ||
      db.QueryText("SELECT name FROM sqlite_master WHERE name = 'maps'").empty()) {
    throw core::Error(core::ErrorCode::kStorage, "storage_error", "'" + path + "' is not a mapfuse database",
                      "user_version " + std::to_string(report.schema_version));
  }
  report.maps = std::stoull(db.QueryText("SELECT COUNT(*) FROM maps"));
  report.bytes =
      std::stoull(db.QueryText("PRAGMA page_count")) * std::stoull(db.QueryText("PRAGMA page_size"));
  return report;
}

/// fsync of a file or directory; throws kStorage naming it.
void SyncPath(const std::string& path, bool directory) {
  const int fd = ::open(path.c_str(), (directory ? O_RDONLY | O_DIRECTORY : O_RDWR) | O_CLOEXEC);
  if (fd < 0 || ::fsync(fd) != 0) {
    const int error = errno;
    if (fd >= 0) ::close(fd);
    if (error == ENOSPC) {
      throw core::Error(core::ErrorCode::kInsufficientStorage, "insufficient_storage",
                        "the disk is full; the backup was not written", path);
    }
    throw core::Error(core::ErrorCode::kStorage, "storage_error", "cannot sync '" + path + "'",
                      std::strerror(error));
  }
  ::close(fd);
}

void RequireExisting(const std::string& path) {
  std::error_code ec;
  if (!std::filesystem::is_regular_file(path, ec)) {
    throw core::Error(core::ErrorCode::kNotFound, "database_not_found", "no database file '" + path + "'");
  }
}

}  // namespace

BackupReport BackupDatabase(const std::string& database_path, const std::string& backup_path) {
  RequireExisting(database_path);
  std::error_code ec;
  if (std::filesystem::exists(backup_path, ec)) {
    throw core::Error(core::ErrorCode::kInvalidArgument, "backup_exists",
                      "'" + backup_path + "' exists; a backup never overwrites a file");
  }
  const std::string partial = backup_path + ".partial";
  std::filesystem::remove(partial, ec);  // left by an interrupted backup
  BackupReport report;
  try {
    {
      // Read-only: no migration, no journal-mode change, no lock a running server holds.
      Handle source(database_path, SQLITE_OPEN_READONLY);
      Handle copy(partial, SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE);
      CopyPages(source, copy);
      // One self-contained file (the copied header says WAL; mapfused turns WAL on again on open).
      copy.QueryText("PRAGMA journal_mode = DELETE");
      report = Describe(copy, partial);
    }
    SyncPath(partial, false);
    std::filesystem::rename(partial, backup_path);
    const std::filesystem::path parent = std::filesystem::absolute(backup_path).parent_path();
    SyncPath(parent.string(), true);
  } catch (...) {
    std::filesystem::remove(partial, ec);
    throw;
  }
  return report;
}

BackupReport RestoreDatabase(const std::string& backup_path, const std::string& database_path) {
  RequireExisting(backup_path);
  const DatabaseLock lock(database_path);  // no server may have the database open meanwhile
  Handle source(backup_path, SQLITE_OPEN_READONLY);
  const BackupReport checked = Describe(source, backup_path);
  CheckSchemaNotTooNew(checked.schema_version);
  Handle target(database_path, SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE);
  CopyPages(source, target);
  // Everything into the main file now, so the restored database is whole even without its -wal.
  target.QueryText("PRAGMA wal_checkpoint(TRUNCATE)");
  return Describe(target, database_path);
}

}  // namespace mapfuse::storage
