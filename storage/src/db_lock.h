// Private: the exclusive lock a Store holds on its database for as long as it is open, so a second
// mapfused on the same file refuses to start instead of serving stale data and answering 409 to
// every write. flock(2) on a side file `<db>.lock`, not on the database itself: SQLite's own POSIX
// locks on the database stay untouched, and read-only tools (backup) open the database as usual.
#pragma once

#include <string>

namespace mapfuse::storage {

/// Holds flock(LOCK_EX) on `<database_path>.lock` from construction to destruction; the file keeps
/// the holder's pid for the message a second process shows. The lock goes with the process (also on
/// kill -9), so a stale lock file never blocks a restart. Not copyable; one owner.
class DatabaseLock {
 public:
  /// Takes the lock or throws core::Error(kStorage, "database_locked") naming the database, the lock
  /// file and the holder's pid; kStorage "storage_error" if the lock file cannot be opened.
  explicit DatabaseLock(const std::string& database_path);
  ~DatabaseLock();
  DatabaseLock(const DatabaseLock&) = delete;
  DatabaseLock& operator=(const DatabaseLock&) = delete;

  /// `<database_path>.lock`.
  [[nodiscard]] static std::string LockPathOf(const std::string& database_path);

 private:
  int fd_ = -1;
};

}  // namespace mapfuse::storage
