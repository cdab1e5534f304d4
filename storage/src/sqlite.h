// A thin RAII layer over the SQLite C API, private to mapfuse_storage: an owning connection with a
// cache of prepared statements, statements checked out of that cache, and scoped transactions.
// Every SQLite failure becomes core::Error(kStorage, "storage_error") with SQLite's extended result
// code and message in detail(), except a full disk: core::Error(kInsufficientStorage,
// "insufficient_storage"). None of these types are thread safe: the Store serialises use.
#pragma once

#include <cstdint>
#include <string>
#include <string_view>
#include <unordered_map>

struct sqlite3;
struct sqlite3_stmt;

namespace mapfuse::storage::sqlite {

/// Throws core::Error(kStorage, "storage_error", message) with `rc` and the connection's last
/// error text in detail; SQLITE_FULL (or an I/O error with errno ENOSPC) throws
/// core::Error(kInsufficientStorage, "insufficient_storage") instead. `db` may be null (e.g. when
/// opening failed before a handle existed).
[[noreturn]] void ThrowError(sqlite3* db, int rc, std::string_view message);

/// True when `rc` (an extended result code of a call on `db`) means the disk is full.
[[nodiscard]] bool IsDiskFull(sqlite3* db, int rc);

class Connection;

/// A prepared statement checked out of its connection's cache; returned (reset, bindings cleared)
/// on destruction, so a statement is prepared once per connection and SQL text. Must not outlive
/// its Connection. Bind indices are 1-based and column indices 0-based, as in SQLite.
class Statement {
 public:
  Statement(Connection& connection, std::string sql, sqlite3_stmt* stmt);
  ~Statement();
  Statement(const Statement&) = delete;
  Statement& operator=(const Statement&) = delete;
  Statement(Statement&& other) noexcept;
  Statement& operator=(Statement&&) = delete;

  Statement& BindInt64(int index, int64_t value);
  Statement& BindDouble(int index, double value);
  /// Copies the text (SQLITE_TRANSIENT), so temporaries are safe to bind.
  Statement& BindText(int index, std::string_view value);
  /// Copies the bytes; a zero-length blob is stored as an empty BLOB, not NULL.
  Statement& BindBlob(int index, std::string_view value);

  /// Steps once: true when a row is available, false when the statement is done.
  [[nodiscard]] bool Step();
  /// Steps a statement expected to return no rows (INSERT, UPDATE, DELETE, BEGIN...).
  void Run();

  [[nodiscard]] int64_t ColumnInt64(int column) const;
  [[nodiscard]] double ColumnDouble(int column) const;
  [[nodiscard]] std::string ColumnText(int column) const;
  [[nodiscard]] std::string ColumnBlob(int column) const;
  [[nodiscard]] bool ColumnIsNull(int column) const;

 private:
  void CheckBind(int rc, int index);

  Connection* connection_;
  std::string sql_;
  sqlite3_stmt* stmt_;
};

/// Owns one sqlite3 handle (opened read-write, created if missing, extended result codes on) and
/// the idle prepared statements keyed by their SQL text.
class Connection {
 public:
  explicit Connection(const std::string& path);
  ~Connection();
  Connection(const Connection&) = delete;
  Connection& operator=(const Connection&) = delete;

  /// Runs one or more statements that return no rows (schema scripts, PRAGMA assignments).
  void Exec(const std::string& sql);
  /// A statement for one SQL statement, from the cache when an idle one exists. Nested use of the
  /// same SQL is allowed: the second checkout prepares its own copy.
  [[nodiscard]] Statement Prepare(std::string_view sql);

  [[nodiscard]] int64_t LastInsertRowId() const;
  /// Rows changed by the most recent INSERT, UPDATE or DELETE.
  [[nodiscard]] int64_t Changes() const;
  /// True while a transaction is open (SQLite's autocommit flag is off).
  [[nodiscard]] bool InTransaction() const;
  [[nodiscard]] sqlite3* handle() const { return db_; }

 private:
  friend class Statement;
  /// Takes back a checked-out statement; finalizes it if an idle copy is already cached.
  void Return(std::string sql, sqlite3_stmt* stmt) noexcept;

  sqlite3* db_ = nullptr;
  std::unordered_map<std::string, sqlite3_stmt*> idle_;
};

/// BEGIN DEFERRED takes the write lock only on the first write (a consistent read snapshot);
/// BEGIN IMMEDIATE takes it at once, so a read-check-write sequence cannot fail half way with BUSY.
enum class TransactionMode { kDeferred, kImmediate };

/// Scoped transaction: rolls back on destruction unless Commit() succeeded.
class Transaction {
 public:
  Transaction(Connection& connection, TransactionMode mode);
  ~Transaction();
  Transaction(const Transaction&) = delete;
  Transaction& operator=(const Transaction&) = delete;

  /// Commits; on failure the destructor still rolls back whatever SQLite left open.
  void Commit();

 private:
  Connection& connection_;
  bool done_ = false;
};

}  // namespace mapfuse::storage::sqlite
