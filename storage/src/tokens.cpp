// The tokens table (schema 3): API tokens stored by the SHA-256 of their secret. The meaning of the
// scopes and the hashing live in api/src/auth.cpp; this file only stores and reads rows.
#include <chrono>
#include <string>
#include <utility>
#include <vector>

#include "mapfuse/core/error.h"
#include "mapfuse/storage/store.h"
#include "sqlite.h"

namespace mapfuse::storage {
namespace {

constexpr char kTokenColumns[] = "id, name, hash, scopes, created_ms, last_used_ms, revoked";

TokenRecord ReadToken(const sqlite::Statement& statement) {
  TokenRecord token;
  token.id = statement.ColumnInt64(0);
  token.name = statement.ColumnText(1);
  token.hash_hex = statement.ColumnText(2);
  token.scopes_json = statement.ColumnText(3);
  token.created_ms = statement.ColumnInt64(4);
  if (!statement.ColumnIsNull(5)) token.last_used_ms = statement.ColumnInt64(5);
  token.revoked = statement.ColumnInt64(6) != 0;
  return token;
}

[[noreturn]] void ThrowTokenNotFound(int64_t id) {
  throw core::Error(core::ErrorCode::kNotFound, "token_not_found",
                    "token " + std::to_string(id) + " not found");
}

TokenRecord FindLocked(sqlite::Connection& db, int64_t id) {
  auto statement = db.Prepare(std::string("SELECT ") + kTokenColumns + " FROM tokens WHERE id = ?");
  statement.BindInt64(1, id);
  if (!statement.Step()) ThrowTokenNotFound(id);
  return ReadToken(statement);
}

}  // namespace

TokenRecord Store::AddToken(const std::string& name, const std::string& hash_hex,
                            const std::string& scopes_json) {
  using namespace std::chrono;
  const int64_t now = duration_cast<milliseconds>(system_clock::now().time_since_epoch()).count();
  TokenRecord out;
  RunLocked(true, [&](sqlite::Connection& db) {
    db.Prepare("INSERT INTO tokens (name, hash, scopes, created_ms) VALUES (?, ?, ?, ?)")
        .BindText(1, name)
        .BindText(2, hash_hex)
        .BindText(3, scopes_json)
        .BindInt64(4, now)
        .Run();
    out = FindLocked(db, db.LastInsertRowId());
  });
  return out;
}

std::vector<TokenRecord> Store::ListTokens() {
  std::vector<TokenRecord> out;
  RunLocked(false, [&](sqlite::Connection& db) {
    auto statement = db.Prepare(std::string("SELECT ") + kTokenColumns + " FROM tokens ORDER BY id");
    while (statement.Step()) out.push_back(ReadToken(statement));
  });
  return out;
}

TokenRecord Store::FindToken(int64_t id) {
  TokenRecord out;
  RunLocked(false, [&](sqlite::Connection& db) { out = FindLocked(db, id); });
  return out;
}

TokenRecord Store::RevokeToken(int64_t id) {
  TokenRecord out;
  RunLocked(true, [&](sqlite::Connection& db) {
    db.Prepare("UPDATE tokens SET revoked = 1 WHERE id = ?").BindInt64(1, id).Run();
    out = FindLocked(db, id);
  });
  return out;
}

void Store::TouchTokens(const std::vector<std::pair<int64_t, int64_t>>& id_and_time_ms) {
  if (id_and_time_ms.empty()) return;
  RunLocked(true, [&](sqlite::Connection& db) {
    for (const auto& [id, time_ms] : id_and_time_ms) {
      db.Prepare("UPDATE tokens SET last_used_ms = max(coalesce(last_used_ms, 0), ?) WHERE id = ?")
          .BindInt64(1, time_ms)
          .BindInt64(2, id)
          .Run();
    }
  });
}

}  // namespace mapfuse::storage
