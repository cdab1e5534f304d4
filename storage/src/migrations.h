// Numbered schema migrations. PRAGMA user_version holds the schema version: the number of steps
// applied. A database newer than this code is refused rather than guessed at (RTAB-Map's rule).
#pragma once

#include "sqlite.h"

namespace mapfuse::storage {

/// The schema version this code creates and understands.
[[nodiscard]] int LatestSchemaVersion();

/// PRAGMA user_version of the open database.
[[nodiscard]] int ReadSchemaVersion(sqlite::Connection& db);

/// Throws core::Error(kStorage, "schema_too_new") when `version` is newer than this code.
void CheckSchemaNotTooNew(int version);

/// Brings the database to LatestSchemaVersion(), one IMMEDIATE transaction per step, so a crash
/// or a failing step leaves the database at the previous version. Safe if another process
/// migrates concurrently: the version is re-read inside each transaction.
void Migrate(sqlite::Connection& db);

}  // namespace mapfuse::storage
