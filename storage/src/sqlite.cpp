#include "sqlite.h"

#include <sqlite3.h>

#include <cassert>
#include <cerrno>
#include <utility>

#include "mapfuse/core/error.h"

namespace mapfuse::storage::sqlite {

bool IsDiskFull(sqlite3* db, int rc) {
  // The unix VFS turns ENOSPC on write into SQLITE_FULL; an fsync or truncate that hits it comes
  // back as an SQLITE_IOERR_* whose errno says so.
  const int primary = rc & 0xff;
  return primary == SQLITE_FULL || (primary == SQLITE_IOERR && db != nullptr && sqlite3_system_errno(db) == ENOSPC);
}

void ThrowError(sqlite3* db, int rc, std::string_view message) {
  std::string detail = "sqlite extended code " + std::to_string(rc) + ": ";
  // sqlite3_errmsg describes the last call on `db`; without a handle only the code's text exists.
  detail += db != nullptr ? sqlite3_errmsg(db) : sqlite3_errstr(rc);
  if (IsDiskFull(db, rc)) {
    // The statement's transaction is rolled back (by SQLite or by Transaction's destructor): what
    // the caller asked for did not happen, and the next write succeeds once there is space again.
    throw core::Error(core::ErrorCode::kInsufficientStorage, "insufficient_storage",
                      "the disk holding the database is full; nothing was changed", std::move(detail) + " (" +
                                                                                          std::string(message) + ")");
  }
  throw core::Error(core::ErrorCode::kStorage, "storage_error", std::string(message), std::move(detail));
}

// ---- Statement ------------------------------------------------------------------------------

Statement::Statement(Connection& connection, std::string sql, sqlite3_stmt* stmt)
    : connection_(&connection), sql_(std::move(sql)), stmt_(stmt) {}

Statement::Statement(Statement&& other) noexcept
    : connection_(other.connection_), sql_(std::move(other.sql_)), stmt_(std::exchange(other.stmt_, nullptr)) {}

Statement::~Statement() {
  if (stmt_ != nullptr) connection_->Return(std::move(sql_), stmt_);
}

void Statement::CheckBind(int rc, int index) {
  if (rc != SQLITE_OK) ThrowError(connection_->handle(), rc, "could not bind parameter " + std::to_string(index));
}

Statement& Statement::BindInt64(int index, int64_t value) {
  CheckBind(sqlite3_bind_int64(stmt_, index, value), index);
  return *this;
}

Statement& Statement::BindDouble(int index, double value) {
  CheckBind(sqlite3_bind_double(stmt_, index, value), index);
  return *this;
}

Statement& Statement::BindText(int index, std::string_view value) {
  CheckBind(sqlite3_bind_text64(stmt_, index, value.data(), value.size(), SQLITE_TRANSIENT, SQLITE_UTF8), index);
  return *this;
}

Statement& Statement::BindBlob(int index, std::string_view value) {
  // A null data pointer would bind NULL; "" keeps zero-length blobs distinct from NULL.
  const char* data = value.empty() ? "" : value.data();
  CheckBind(sqlite3_bind_blob64(stmt_, index, data, value.size(), SQLITE_TRANSIENT), index);
  return *this;
}

bool Statement::Step() {
  const int rc = sqlite3_step(stmt_);
  if (rc == SQLITE_ROW) return true;
  if (rc == SQLITE_DONE) return false;
  ThrowError(connection_->handle(), rc, "statement failed");
}

void Statement::Run() {
  const bool row = Step();
  assert(!row && "Run() on a statement that returns rows");
  (void)row;
}

int64_t Statement::ColumnInt64(int column) const { return sqlite3_column_int64(stmt_, column); }

double Statement::ColumnDouble(int column) const { return sqlite3_column_double(stmt_, column); }

std::string Statement::ColumnText(int column) const {
  const auto* text = reinterpret_cast<const char*>(sqlite3_column_text(stmt_, column));
  const int bytes = sqlite3_column_bytes(stmt_, column);  // after the pointer, per SQLite's rules
  return text == nullptr ? std::string() : std::string(text, static_cast<size_t>(bytes));
}

std::string Statement::ColumnBlob(int column) const {
  const auto* data = static_cast<const char*>(sqlite3_column_blob(stmt_, column));
  const int bytes = sqlite3_column_bytes(stmt_, column);
  return data == nullptr ? std::string() : std::string(data, static_cast<size_t>(bytes));
}

bool Statement::ColumnIsNull(int column) const { return sqlite3_column_type(stmt_, column) == SQLITE_NULL; }

// ---- Connection -----------------------------------------------------------------------------

Connection::Connection(const std::string& path) {
  // NOMUTEX: the Store serialises all use of a connection with its own mutex.
  const int flags = SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE | SQLITE_OPEN_NOMUTEX;
  const int rc = sqlite3_open_v2(path.c_str(), &db_, flags, nullptr);
  if (rc != SQLITE_OK) {
    std::string detail = "sqlite extended code " + std::to_string(rc) + ": " +
                         (db_ != nullptr ? sqlite3_errmsg(db_) : sqlite3_errstr(rc)) + " (" + path + ")";
    sqlite3_close_v2(db_);  // a handle is usually allocated even on failure; null is a no-op
    db_ = nullptr;
    throw core::Error(core::ErrorCode::kStorage, "storage_error", "could not open the database", std::move(detail));
  }
  sqlite3_extended_result_codes(db_, 1);
}

Connection::~Connection() {
  for (auto& [sql, stmt] : idle_) sqlite3_finalize(stmt);
  sqlite3_close_v2(db_);
}

void Connection::Exec(const std::string& sql) {
  char* message = nullptr;
  const int rc = sqlite3_exec(db_, sql.c_str(), nullptr, nullptr, &message);
  sqlite3_free(message);  // sqlite3_errmsg(db_) still holds the same text for ThrowError
  if (rc != SQLITE_OK) ThrowError(db_, rc, "statement failed");
}

Statement Connection::Prepare(std::string_view sql) {
  std::string key(sql);
  if (auto it = idle_.find(key); it != idle_.end()) {
    sqlite3_stmt* stmt = it->second;
    idle_.erase(it);
    return Statement(*this, std::move(key), stmt);
  }
  sqlite3_stmt* stmt = nullptr;
  const char* tail = nullptr;
  const int rc =
      sqlite3_prepare_v3(db_, key.data(), static_cast<int>(key.size()), SQLITE_PREPARE_PERSISTENT, &stmt, &tail);
  if (rc != SQLITE_OK) ThrowError(db_, rc, "could not prepare a statement");
  assert(stmt != nullptr && "Prepare() of empty SQL");
  assert(std::string_view(tail).find_first_not_of(" \t\r\n;") == std::string_view::npos &&
         "Prepare() takes one statement; use Exec() for scripts");
  return Statement(*this, std::move(key), stmt);
}

void Connection::Return(std::string sql, sqlite3_stmt* stmt) noexcept {
  // reset's return value repeats the last step's error, which the caller has already seen.
  sqlite3_reset(stmt);
  sqlite3_clear_bindings(stmt);
  auto [it, inserted] = idle_.try_emplace(std::move(sql), stmt);
  if (!inserted) sqlite3_finalize(stmt);
}

int64_t Connection::LastInsertRowId() const { return sqlite3_last_insert_rowid(db_); }

int64_t Connection::Changes() const { return sqlite3_changes64(db_); }

bool Connection::InTransaction() const { return sqlite3_get_autocommit(db_) == 0; }

// ---- Transaction ----------------------------------------------------------------------------

Transaction::Transaction(Connection& connection, TransactionMode mode) : connection_(connection) {
  assert(!connection_.InTransaction() && "transactions do not nest");
  connection_.Prepare(mode == TransactionMode::kImmediate ? "BEGIN IMMEDIATE" : "BEGIN DEFERRED").Run();
}

Transaction::~Transaction() {
  // After some errors (e.g. SQLITE_FULL) SQLite has already rolled back; only roll back what is open.
  if (!done_ && connection_.InTransaction()) sqlite3_exec(connection_.handle(), "ROLLBACK", nullptr, nullptr, nullptr);
}

void Transaction::Commit() {
  assert(!done_);
  connection_.Prepare("COMMIT").Run();
  done_ = true;
}

}  // namespace mapfuse::storage::sqlite
