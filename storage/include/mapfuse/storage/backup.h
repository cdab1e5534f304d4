// Online backup and restore of a mapfuse database (SQLite's online backup API). A backup runs while
// mapfused serves from the same file: it reads one consistent state (a single read transaction on
// the WAL database, which never blocks the server's writers) and takes no lock a server needs.
// A restore writes a database back while no server has it open. docs/operations.md has the steps.
#pragma once

#include <cstdint>
#include <string>

namespace mapfuse::storage {

/// What a backup or restore copied.
struct BackupReport {
  uint64_t bytes = 0;      ///< size of the copy (pages x page size)
  uint64_t maps = 0;       ///< maps in the copy
  int schema_version = 0;  ///< PRAGMA user_version of the copy
};

/// Copies the database at `database_path` to `backup_path` while a server may be writing to it.
/// Writes `<backup_path>.partial`, syncs it, checks it (PRAGMA quick_check) and renames it to
/// `backup_path`, so `backup_path` is either a whole consistent copy or absent. Refuses an existing
/// `backup_path`. Throws core::Error: kInvalidArgument "backup_exists", kNotFound "database_not_found",
/// kStorage "storage_error" (not a mapfuse database, I/O), kInsufficientStorage "insufficient_storage".
/// Thread safe (its own connections); may run in any process.
BackupReport BackupDatabase(const std::string& database_path, const std::string& backup_path);

/// Replaces the database at `database_path` by the backup at `backup_path` (written by
/// BackupDatabase). Takes the database's exclusive lock first, so it refuses ("database_locked")
/// while a mapfused has it open; copies through SQLite, so a write-ahead log left beside the old
/// database by a crash cannot be replayed onto the restored one. Refuses a backup written by a newer
/// mapfuse ("schema_too_new") or a file that is not a mapfuse database ("storage_error").
BackupReport RestoreDatabase(const std::string& backup_path, const std::string& database_path);

}  // namespace mapfuse::storage
