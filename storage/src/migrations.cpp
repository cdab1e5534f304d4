// Schema history. kMigrations[i] takes the schema from version i to i + 1. A shipped step is never
// edited: change the schema by appending a step, so every existing database follows the same path.
#include "migrations.h"

#include <iterator>
#include <string>
#include <string_view>

#include "mapfuse/core/error.h"

namespace mapfuse::storage {
namespace {

constexpr std::string_view kMigrations[] = {
    // 1: maps, their versions and snapshots.
    //  - maps.id is AUTOINCREMENT so a deleted map's id is never handed to a new map: clients and
    //    subscriptions that still hold the old id get "not found", not someone else's map.
    //  - versions.diff and snapshots.data are zstd(core::Encode(change set)). Version 0 (the map as
    //    created, empty) has a row with an empty change set so the history reads uniformly.
    //  - A snapshot references its version row, so deleting a map cascades maps -> versions ->
    //    snapshots, and a snapshot can never exist without its version.
    //  - Rowid tables (not WITHOUT ROWID): the blobs are often larger than a page.
    R"sql(
CREATE TABLE maps (
  id                  INTEGER PRIMARY KEY AUTOINCREMENT,
  name                TEXT    NOT NULL,
  resolution_m        REAL    NOT NULL,
  prob_hit            REAL    NOT NULL,
  prob_miss           REAL    NOT NULL,
  clamp_min           REAL    NOT NULL,
  clamp_max           REAL    NOT NULL,
  occupancy_threshold REAL    NOT NULL,
  head_version        INTEGER NOT NULL DEFAULT 0 CHECK (head_version >= 0),
  created_ms          INTEGER NOT NULL,
  updated_ms          INTEGER NOT NULL
);
CREATE TABLE versions (
  map_id         INTEGER NOT NULL REFERENCES maps (id) ON DELETE CASCADE,
  version        INTEGER NOT NULL CHECK (version >= 0),
  time_ms        INTEGER NOT NULL,
  changed_leaves INTEGER NOT NULL CHECK (changed_leaves >= 0),
  source         TEXT    NOT NULL,
  diff           BLOB    NOT NULL,
  PRIMARY KEY (map_id, version)
);
CREATE TABLE snapshots (
  map_id     INTEGER NOT NULL,
  version    INTEGER NOT NULL,
  leaf_count INTEGER NOT NULL CHECK (leaf_count >= 0),
  data       BLOB    NOT NULL,
  PRIMARY KEY (map_id, version),
  FOREIGN KEY (map_id, version) REFERENCES versions (map_id, version) ON DELETE CASCADE
);
)sql",
    // 2: what maps are made of, for merging (issue 4) and re-fusion.
    //  - measurements: every scan fused into a map, in order (seq), as zstd(core::EncodeRecordedScan):
    //    its unique end-point voxels and origin, enough to fuse it again exactly. Written in the
    //    transaction of the version that fused it, so a version and its measurements are durable
    //    together; deleted with the map (or the version).
    //  - initial_guesses: uploaded models (meshes or clouds) of a map with their placement
    //    (T_map_model, units) and the original file, zstd-compressed; several per map.
    R"sql(
CREATE TABLE measurements (
  map_id    INTEGER NOT NULL,
  seq       INTEGER NOT NULL CHECK (seq >= 1),
  version   INTEGER NOT NULL,
  endpoints INTEGER NOT NULL CHECK (endpoints >= 0),
  data      BLOB    NOT NULL,
  PRIMARY KEY (map_id, seq),
  FOREIGN KEY (map_id, version) REFERENCES versions (map_id, version) ON DELETE CASCADE
);
CREATE TABLE initial_guesses (
  id         INTEGER PRIMARY KEY AUTOINCREMENT,
  map_id     INTEGER NOT NULL REFERENCES maps (id) ON DELETE CASCADE,
  name       TEXT    NOT NULL,
  kind       TEXT    NOT NULL CHECK (kind IN ('mesh', 'cloud')),
  format     TEXT    NOT NULL,
  scale_to_m REAL    NOT NULL CHECK (scale_to_m > 0),
  transform  TEXT    NOT NULL,
  info       TEXT    NOT NULL,
  created_ms INTEGER NOT NULL,
  data       BLOB    NOT NULL
);
CREATE INDEX initial_guesses_by_map ON initial_guesses (map_id);
)sql",
    // 3: API tokens (issue 9). Only the SHA-256 of a token's secret is kept (hash, hex), so the
    //    database does not hold credentials; scopes is a JSON array of scope strings. A revoked
    //    token stays listed (revoked = 1) so its id is never reused and the audit trail remains.
    R"sql(
CREATE TABLE tokens (
  id           INTEGER PRIMARY KEY AUTOINCREMENT,
  name         TEXT    NOT NULL,
  hash         TEXT    NOT NULL UNIQUE,
  scopes       TEXT    NOT NULL,
  created_ms   INTEGER NOT NULL,
  last_used_ms INTEGER,
  revoked      INTEGER NOT NULL DEFAULT 0 CHECK (revoked IN (0, 1))
);
)sql",
    // 4: trajectories (issue 10, docs/refusion.md). A streaming session's row outlives the session;
    //    each fused frame hangs from a node (its frame seq) whose T_map_base can be corrected. A
    //    streamed frame's measurement is stored relative to its node (core::RelativeScan, "MFR1")
    //    with the node named in session/node; REST scans keep map-frame records (session NULL).
    //    A frozen session (frozen_ms set) had its records compacted to map-frame records at its
    //    poses then: its poses no longer change. map_retention: when ended sessions freeze.
    //    A node's pose is stored exactly as fusion used it: T_map_base's rotation matrix (row-major)
    //    and translation, 12 float64 LE, so a replay at the stored pose is bit-identical.
    R"sql(
CREATE TABLE stream_sessions (
  map_id      INTEGER NOT NULL REFERENCES maps (id) ON DELETE CASCADE,
  id          TEXT    NOT NULL,
  robot       TEXT    NOT NULL,
  pose_source TEXT    NOT NULL,
  started_ms  INTEGER NOT NULL,
  ended_ms    INTEGER,
  frozen_ms   INTEGER,
  PRIMARY KEY (map_id, id)
);
CREATE TABLE map_retention (
  map_id                INTEGER PRIMARY KEY REFERENCES maps (id) ON DELETE CASCADE,
  freeze_ended_after_s  INTEGER CHECK (freeze_ended_after_s >= 0),
  keep_last_frames      INTEGER CHECK (keep_last_frames >= 0)
);
CREATE TABLE trajectory_nodes (
  map_id   INTEGER NOT NULL,
  session  TEXT    NOT NULL,
  node     INTEGER NOT NULL CHECK (node >= 0),
  stamp_ns INTEGER NOT NULL,
  pose     BLOB    NOT NULL CHECK (length(pose) = 96),
  PRIMARY KEY (map_id, session, node),
  FOREIGN KEY (map_id, session) REFERENCES stream_sessions (map_id, id) ON DELETE CASCADE
);
ALTER TABLE measurements ADD COLUMN session TEXT;
ALTER TABLE measurements ADD COLUMN node INTEGER;
CREATE INDEX measurements_by_node ON measurements (map_id, session, node);
)sql",
    // 5: the history index (issue 11, docs/architecture.md "Versions, diffs and snapshots"). Per
    //    version, running sums over the map's versions up to it: changed leaves and compressed change
    //    set bytes. The work between any two versions, and since the last snapshot, is then two
    //    lookups, which the snapshot policy and the diff planner need at every commit and request;
    //    summing `versions` rows would read a page per row, their blobs sit beside the counts.
    //    A table of its own, not columns of `versions`: columns added there would come after the
    //    blob, in its overflow pages. Filled for existing maps here, in one pass.
    R"sql(
CREATE TABLE version_index (
  map_id         INTEGER NOT NULL,
  version        INTEGER NOT NULL,
  leaves_through INTEGER NOT NULL CHECK (leaves_through >= 0),
  bytes_through  INTEGER NOT NULL CHECK (bytes_through >= 0),
  PRIMARY KEY (map_id, version),
  FOREIGN KEY (map_id, version) REFERENCES versions (map_id, version) ON DELETE CASCADE
) WITHOUT ROWID;
INSERT INTO version_index (map_id, version, leaves_through, bytes_through)
  SELECT map_id, version, SUM(changed_leaves) OVER w, SUM(length(diff)) OVER w FROM versions
  WINDOW w AS (PARTITION BY map_id ORDER BY version ROWS UNBOUNDED PRECEDING);
)sql",
    // 6: the last 2D grid of an RBPF session (issue 12, docs/rbpf.md), kept after the session:
    //    nav_msgs values (-1 unknown, 0..100) row-major from the lowest y, zstd-compressed.
    R"sql(
CREATE TABLE session_grids (
  map_id       INTEGER NOT NULL,
  session      TEXT    NOT NULL,
  width        INTEGER NOT NULL CHECK (width >= 0),
  height       INTEGER NOT NULL CHECK (height >= 0),
  resolution_m REAL    NOT NULL,
  origin_x_m   REAL    NOT NULL,
  origin_y_m   REAL    NOT NULL,
  scans        INTEGER NOT NULL CHECK (scans >= 0),
  saved_ms     INTEGER NOT NULL,
  cells        BLOB    NOT NULL,
  PRIMARY KEY (map_id, session),
  FOREIGN KEY (map_id, session) REFERENCES stream_sessions (map_id, id) ON DELETE CASCADE
);
)sql",
};

}  // namespace

int LatestSchemaVersion() { return static_cast<int>(std::size(kMigrations)); }

int ReadSchemaVersion(sqlite::Connection& db) {
  auto statement = db.Prepare("PRAGMA user_version");
  const bool row = statement.Step();
  return row ? static_cast<int>(statement.ColumnInt64(0)) : 0;
}

void CheckSchemaNotTooNew(int version) {
  if (version <= LatestSchemaVersion()) return;
  throw core::Error(
      core::ErrorCode::kStorage, "schema_too_new", "the database was written by a newer mapfuse; refusing to open it",
      "schema version " + std::to_string(version) + ", this code knows up to " + std::to_string(LatestSchemaVersion()));
}

void Migrate(sqlite::Connection& db) {
  for (;;) {
    sqlite::Transaction transaction(db, sqlite::TransactionMode::kImmediate);
    const int version = ReadSchemaVersion(db);
    CheckSchemaNotTooNew(version);
    if (version < 0) {
      throw core::Error(core::ErrorCode::kStorage, "storage_error", "the database has an invalid schema version",
                        "PRAGMA user_version = " + std::to_string(version));
    }
    if (version == LatestSchemaVersion()) return;  // nothing to do; the read transaction rolls back
    db.Exec(std::string(kMigrations[version]));
    // user_version lives in the database header, so it commits or rolls back with the step.
    db.Exec("PRAGMA user_version = " + std::to_string(version + 1));
    transaction.Commit();
  }
}

}  // namespace mapfuse::storage
