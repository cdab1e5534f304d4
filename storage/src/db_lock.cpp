#include "db_lock.h"

#include <fcntl.h>
#include <sys/file.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>

#include "mapfuse/core/error.h"

namespace mapfuse::storage {
namespace {

/// The pid the holder wrote into the lock file, or empty.
std::string ReadHolderPid(int fd) {
  char buffer[32] = {};
  const ssize_t n = ::pread(fd, buffer, sizeof buffer - 1, 0);
  if (n <= 0) return {};
  std::string text(buffer, static_cast<size_t>(n));
  text.erase(text.find_last_not_of(" \n\r\t") + 1);
  return text.find_first_not_of("0123456789") == std::string::npos ? text : std::string();
}

}  // namespace

std::string DatabaseLock::LockPathOf(const std::string& database_path) { return database_path + ".lock"; }

DatabaseLock::DatabaseLock(const std::string& database_path) {
  const std::string lock_path = LockPathOf(database_path);
  // O_CLOEXEC: a process the server might start must not inherit (and keep) the lock.
  fd_ = ::open(lock_path.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644);
  if (fd_ < 0) {
    const int error = errno;
    throw core::Error(core::ErrorCode::kStorage, "storage_error",
                      "cannot open the lock file '" + lock_path + "' of the database",
                      std::string("open: ") + std::strerror(error));
  }
  int rc;
  do {
    rc = ::flock(fd_, LOCK_EX | LOCK_NB);
  } while (rc != 0 && errno == EINTR);
  if (rc != 0) {
    const int error = errno;
    const std::string pid = error == EWOULDBLOCK ? ReadHolderPid(fd_) : std::string();
    ::close(fd_);
    fd_ = -1;
    if (error == EWOULDBLOCK) {
      throw core::Error(core::ErrorCode::kStorage, "database_locked",
                        "the database '" + database_path + "' is in use by another mapfused" +
                            (pid.empty() ? std::string() : " (pid " + pid + ")") +
                            "; stop it first or use another --db",
                        "flock on '" + lock_path + "' is held");
    }
    throw core::Error(core::ErrorCode::kStorage, "storage_error",
                      "cannot lock the database '" + database_path + "'",
                      "flock on '" + lock_path + "': " + std::strerror(error));
  }
  // Informational only (the lock is what counts): a failure to write the pid is not fatal.
  const std::string pid = std::to_string(::getpid()) + "\n";
  if (::ftruncate(fd_, 0) == 0) (void)!::pwrite(fd_, pid.data(), pid.size(), 0);
}

DatabaseLock::~DatabaseLock() {
  if (fd_ < 0) return;
  // Leave the file: removing it would let a process that opened it before the unlink lock a file
  // that no longer has a name while a third one locks a new one. Closing releases the lock.
  (void)!::ftruncate(fd_, 0);
  ::close(fd_);
}

}  // namespace mapfuse::storage
