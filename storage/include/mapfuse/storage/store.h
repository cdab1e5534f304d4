// The persistent store: maps, their versions (zstd-compressed change sets) and periodic snapshots in
// one SQLite database (WAL). One transaction per public call that writes; a version is durable when
// CommitVersion returns. Schema and migrations: storage/src/migrations.cpp, docs/architecture.md.
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <tuple>
#include <utility>
#include <vector>

#include "mapfuse/core/change_set.h"
#include "mapfuse/core/occupancy_map.h"
#include "mapfuse/core/sensor_model.h"
#include "mapfuse/storage/history.h"

namespace mapfuse::storage {

namespace sqlite {
class Connection;
}

/// How SQLite syncs: kFull survives power loss, kNormal survives a process crash (kill -9) only.
enum class SyncMode { kNormal, kFull };

struct StoreOptions {
  std::string path = "mapfuse.db";  ///< ":memory:" for tests that need no file
  SyncMode sync = SyncMode::kFull;
  int busy_timeout_ms = 5000;
  int zstd_level = 3;
  /// Hold an exclusive lock (flock on `<path>.lock`) while open: a second Store (a second mapfused)
  /// on the same file throws "database_locked". Ignored for ":memory:".
  bool exclusive_lock = true;
  /// 0: no limit. Otherwise the database may grow to about this many bytes (SQLite's
  /// max_page_count; never below its size when opened): writes beyond get "insufficient_storage"
  /// as on a full disk. For tests and for capping a database on a shared disk.
  uint64_t max_db_bytes = 0;
  /// When a version also stores a snapshot (Store::SnapshotDue), and the fixed cost of a change set
  /// LoadDiff plans with.
  SnapshotPolicy snapshots;
};

struct MapRecord {
  int64_t id = 0;
  std::string name;
  double resolution_m = 0.05;
  core::SensorModel sensor_model;
  uint64_t version = 0;  ///< latest committed version (0 = empty map as created)
  int64_t created_ms = 0;
  int64_t updated_ms = 0;
};

struct VersionRecord {
  uint64_t version = 0;
  int64_t time_ms = 0;
  uint64_t changed_leaves = 0;
  std::string source;  ///< JSON text: {"kind":"scan","robot":...}
  bool has_snapshot = false;
  uint64_t diff_bytes = 0;  ///< compressed size of the stored change set
};

/// A snapshot (the full map as a change set from empty) and the version it is of.
struct Snapshot {
  uint64_t version = 0;
  core::ChangeSet leaves;
};

/// An uploaded initial-guess model (issue 4). transform_json: the 4 x 4 T_map_model, row-major, as
/// a JSON array of 16 numbers; info_json: what the API derived from the file (counts, bounds...).
struct InitialGuessRecord {
  int64_t id = 0;
  int64_t map_id = 0;
  std::string name;
  std::string kind;    ///< "mesh" or "cloud"
  std::string format;  ///< "stl", "obj", "off", "ply", "pcd", "xyz"
  double scale_to_m = 1.0;
  std::string transform_json;
  std::string info_json;
  int64_t created_ms = 0;
  uint64_t data_bytes = 0;  ///< stored (zstd) size of the original file
};

/// An API token (issue 9): only the SHA-256 of its secret is stored. scopes_json is a JSON array
/// of scope strings ("map:read", "map:write:3", "server:admin"); api/src/auth.cpp gives them meaning.
struct TokenRecord {
  int64_t id = 0;
  std::string name;
  std::string hash_hex;  ///< SHA-256 of the secret, lower-case hex
  std::string scopes_json;
  int64_t created_ms = 0;
  std::optional<int64_t> last_used_ms;
  bool revoked = false;
};

/// An RBPF session's grid as stored (Store::SaveSessionGrid).
struct StoredGrid {
  core::Grid2d grid;
  uint64_t scans = 0;     ///< scans the filter had processed when it was taken
  int64_t saved_ms = 0;   ///< Unix ms
};
/// Cells a stored grid may have (a grid endpoint's PGM limit).
inline constexpr uint64_t kMaxStoredGridCells = 64'000'000;

/// A streaming session as stored (schema 4): it outlives the session itself.
struct SessionRecord {
  std::string id;
  std::string robot;
  std::string pose_source;  ///< "client", "odometry", ...
  int64_t started_ms = 0;
  std::optional<int64_t> ended_ms;
  std::optional<int64_t> frozen_ms;  ///< set once its records were compacted (read only)
  uint64_t nodes = 0;  ///< trajectory nodes stored (read only)
};

/// A map's retention policy (docs/refusion.md). nullopt: ended sessions keep their relative
/// records (and can be corrected) for as long as the map exists.
struct RetentionPolicy {
  std::optional<int64_t> freeze_ended_after_s;
  /// Relative records kept per session (its newest frames, live sessions too); older ones are
  /// compacted to the map frame and their nodes can no longer move.
  std::optional<int64_t> keep_last_frames;
};

/// What freezing a session did.
struct FreezeResult {
  uint64_t records = 0;       ///< records compacted to the map frame
  uint64_t bytes_before = 0;  ///< of those records, stored
  uint64_t bytes_after = 0;
};

/// A trajectory node's pose, as stored or as a correction sets it (stamp ignored by updates).
using NodePose = core::RecordedScan::Node;

/// Thread safe: every public method may be called from any thread; writes are serialised inside.
/// Throws core::Error: kNotFound ("map_not_found", "version_not_found"), kConflict
/// ("version_conflict"), kInsufficientStorage ("insufficient_storage": the disk is full, the call
/// changed nothing) and kStorage ("storage_error", detail carries SQLite's extended code;
/// "database_locked" from the constructor when another Store holds the file).
class Store {
 public:
  /// Takes the database's exclusive lock (StoreOptions::exclusive_lock), opens or creates the
  /// database, runs migrations; refuses a schema newer than this code.
  explicit Store(const StoreOptions& options);
  ~Store();
  Store(const Store&) = delete;
  Store& operator=(const Store&) = delete;

  /// Creates a map at version 0 (empty).
  MapRecord CreateMap(const std::string& name, double resolution_m, const core::SensorModel& model);
  [[nodiscard]] std::vector<MapRecord> ListMaps();
  [[nodiscard]] std::optional<MapRecord> FindMap(int64_t id);
  /// Throws kNotFound if absent.
  MapRecord GetMap(int64_t id);
  MapRecord RenameMap(int64_t id, const std::string& name);
  /// Deletes the map with all its versions and snapshots.
  void DeleteMap(int64_t id);

  /// Appends `version` (must be the map's latest + 1, else kConflict) in one transaction: the
  /// compressed change set, the version row, the map's head, and `snapshot` if given (the full map at
  /// this version). Durable when it returns.
  /// `measurements`, if given, are the scans this version fused, appended to the map's measurement
  /// log in the same transaction.
  /// A measurement with a `node` (and `relative`) is stored in its relative form and its node's row
  /// (stamp, pose as fused) is written too. `pose_updates` (a re-fusion) set the poses of existing
  /// nodes in the same transaction (kNotFound "node_not_found" if one is missing: nothing written).
  void CommitVersion(int64_t map_id, uint64_t version, int64_t time_ms, const std::string& source_json,
                     const core::ChangeSet& changes, const core::ChangeSet* snapshot,
                     const std::vector<core::RecordedScan>* measurements = nullptr,
                     const std::vector<NodePose>* pose_updates = nullptr);

  /// Appends measurements to the log under an existing version (scans that changed nothing), and
  /// sets `pose_updates` (a re-fusion that changed no leaf), in one transaction.
  void AppendMeasurements(int64_t map_id, uint64_t version, const std::vector<core::RecordedScan>& measurements,
                          const std::vector<NodePose>* pose_updates = nullptr);

  /// Calls f for every recorded scan of the map fused in versions <= up_to_version, in fusion order,
  /// relative records resolved to the map frame at their node's stored pose (what merges use).
  /// Reads in chunks (memory is one chunk, not the log). kNotFound for an unknown map.
  void ForEachMeasurement(int64_t map_id, uint64_t up_to_version,
                          const std::function<void(const core::RecordedScan&)>& f);
  /// Every record fused in versions [from_version, to_version], in fusion order, as stored: relative
  /// records keep `relative`, with `node` holding the node's stored pose. f gets the record's version.
  void ForEachRecord(int64_t map_id, uint64_t from_version, uint64_t to_version,
                     const std::function<void(const core::RecordedScan&, uint64_t version)>& f);

  /// Sessions (storage/src/trajectories.cpp). SaveSession inserts or updates robot, pose source and
  /// ended_ms. ListSessions: by start, then id, after `after_id` (paging), at most `limit`.
  void SaveSession(int64_t map_id, const SessionRecord& session);
  /// The last grid of an RBPF session (schema 6), replaced at every save; kept when the session
  /// ends, deleted with it or its map. kNotFound "session_not_found" for an unknown session.
  void SaveSessionGrid(int64_t map_id, const std::string& session, const core::Grid2d& grid, uint64_t scans);
  /// nullopt when the session saved none. A stored grid that does not decode (width x height not
  /// the cells, over kMaxStoredGridCells) is kStorage "storage_corrupt".
  [[nodiscard]] std::optional<StoredGrid> LoadSessionGrid(int64_t map_id, const std::string& session);
  /// Sessions without an end time get `ended_ms` (at start: after a crash no session is live).
  void EndOpenSessions(int64_t ended_ms);
  [[nodiscard]] std::vector<SessionRecord> ListSessions(int64_t map_id, const std::string& after_id, size_t limit);
  /// kNotFound "session_not_found".
  [[nodiscard]] SessionRecord GetSession(int64_t map_id, const std::string& id);
  /// A session's nodes by node id, at most `limit` after `after_node` (-1: from the start).
  [[nodiscard]] std::vector<NodePose> LoadTrajectory(int64_t map_id, const std::string& session,
                                                     int64_t after_node = -1, size_t limit = SIZE_MAX);
  /// The stored poses of these nodes; kNotFound "node_not_found" naming the first one missing.
  [[nodiscard]] std::vector<NodePose> FindNodes(int64_t map_id, const std::vector<NodePose>& nodes);
  /// The earliest version that holds a measurement of one of these nodes; nullopt if none does.
  [[nodiscard]] std::optional<uint64_t> EarliestVersionOfNodes(int64_t map_id, const std::vector<NodePose>& nodes);
  /// Freezes a session: marks it frozen first (from then on its poses cannot change), then rewrites
  /// its relative records as map-frame records at their stored poses ("MFS1"), in chunks, each in
  /// its own transaction; replaying either form gives the same update, so the map and every merge
  /// stay exactly as they were, at any point of a crash. Idempotent (a second call finishes a
  /// freeze a crash cut short). kNotFound "session_not_found".
  FreezeResult FreezeSession(int64_t map_id, const std::string& session);
  /// Compacts the relative records of a session's nodes up to `last_node` (inclusive), as
  /// FreezeSession does for all of them, without freezing the session.
  FreezeResult CompactRecords(int64_t map_id, const std::string& session, uint64_t last_node);
  /// Sessions (not frozen) of maps with keep_last_frames, and the last node to compact in each:
  /// (map id, session id, last node).
  [[nodiscard]] std::vector<std::tuple<int64_t, std::string, uint64_t>> RecordsToCompact();
  /// The nodes among these that have no relative record (compacted): they cannot move.
  [[nodiscard]] std::vector<NodePose> NodesWithoutRecords(int64_t map_id, const std::vector<NodePose>& nodes);
  void SetRetention(int64_t map_id, const RetentionPolicy& policy);
  [[nodiscard]] RetentionPolicy GetRetention(int64_t map_id);
  /// Sessions due to freeze under their maps' policies at `now_ms`, or frozen but with relative
  /// records left (a freeze cut short): (map id, session id).
  [[nodiscard]] std::vector<std::pair<int64_t, std::string>> SessionsToFreeze(int64_t now_ms);

  /// Stored bytes of a map: change sets, snapshots, measurements, initial guesses.
  [[nodiscard]] uint64_t MapBytes(int64_t map_id);
  /// Versions after the map's latest merge (kind "merge") that are neither a merge nor fused from
  /// recorded scans: imports, and versions written before schema 2. A merge rebuilds from the log and
  /// would drop what they hold.
  [[nodiscard]] uint64_t CountUnloggedVersions(int64_t map_id);

  /// Number of recorded scans and their end points.
  struct MeasurementCount {
    uint64_t scans = 0;
    uint64_t endpoints = 0;
    uint64_t bytes = 0;  ///< stored (compressed)
  };
  [[nodiscard]] MeasurementCount CountMeasurements(int64_t map_id);

  /// Initial guesses. Throw kNotFound "map_not_found", or "initial_guess_not_found" when the id is
  /// unknown or belongs to another map.
  InitialGuessRecord AddInitialGuess(const InitialGuessRecord& record, const std::string& file_bytes);
  [[nodiscard]] std::vector<InitialGuessRecord> ListInitialGuesses(int64_t map_id);
  [[nodiscard]] InitialGuessRecord GetInitialGuess(int64_t map_id, int64_t id);
  [[nodiscard]] std::string LoadInitialGuessFile(int64_t map_id, int64_t id);
  InitialGuessRecord UpdateInitialGuessPlacement(int64_t map_id, int64_t id, const std::string& transform_json,
                                                 const std::string& info_json);
  void DeleteInitialGuess(int64_t map_id, int64_t id);

  /// Version metadata, ascending, in [from, to] (inclusive); kNotFound for an unknown map.
  [[nodiscard]] std::vector<VersionRecord> ListVersions(int64_t map_id, uint64_t from = 0,
                                                        uint64_t to = UINT64_MAX);
  /// Changes of each version in (from, to], in order. kNotFound if a version is missing.
  [[nodiscard]] std::vector<core::ChangeSet> LoadChanges(int64_t map_id, uint64_t from, uint64_t to);
  /// The newest snapshot at or below `version` (version 0 = empty map if none stored).
  [[nodiscard]] Snapshot LoadSnapshotAtOrBefore(int64_t map_id, uint64_t version);
  /// Number of leaves changed since the last snapshot (for the snapshot cadence).
  [[nodiscard]] uint64_t ChangedLeavesSinceSnapshot(int64_t map_id);
  /// The history after the map's newest snapshot, read from the history index (a few index
  /// lookups, whatever the history's length). kNotFound for an unknown map.
  [[nodiscard]] HistorySinceSnapshot HistorySinceLastSnapshot(int64_t map_id);
  /// Whether the map's next version, changing `changed_leaves` and leaving `map_leaves` leaves,
  /// should carry a snapshot under StoreOptions::snapshots. Call it under the same writer
  /// serialisation as the CommitVersion that follows (MapService's commit lock).
  [[nodiscard]] bool SnapshotDue(int64_t map_id, uint64_t changed_leaves, uint64_t map_leaves);
  /// How LoadDiff composes from -> to: the cheapest by the history index among the plain chain and
  /// the paths through the snapshots next to `from` and to `to` (history.h). kNotFound as LoadDiff.
  [[nodiscard]] HistoryPlan PlanDiff(int64_t map_id, uint64_t from, uint64_t to);
  /// The exact change set from version `from` to version `to` (either order): the same as
  /// composing every change set between them, at the cost of the plan PlanDiff gives (bounded by
  /// the snapshot policy, not by the distance). kNotFound "version_not_found" past the head.
  [[nodiscard]] core::ChangeSet LoadDiff(int64_t map_id, uint64_t from, uint64_t to);
  /// LoadDiff's legs, in order, not composed (empty ones left out): applying them one after the
  /// other to the map at `from` gives the map at `to`. A past version is built this way from the
  /// empty map, without composing a full-map change set with the legs after it.
  [[nodiscard]] std::vector<core::ChangeSet> LoadDiffSteps(int64_t map_id, uint64_t from, uint64_t to);
  /// The map at `version` as a change set from the empty map (what OccupancyMap::Snapshot of it
  /// gives), from the nearest snapshot before or after it: LoadDiff(map_id, 0, version).
  [[nodiscard]] core::ChangeSet LoadState(int64_t map_id, uint64_t version);

  /// zstd helpers shared with the API (the diff endpoint serves the same compressed form).
  [[nodiscard]] static std::string Compress(const std::string& raw, int level = 3);
  /// Compress(core::Encode(changes)) without the whole encoding in memory (a 10 M-leaf import's is
  /// about 90 MB): the encoding is compressed as it is made. Decompress reads either the same way.
  [[nodiscard]] static std::string CompressChanges(const core::ChangeSet& changes, int level = 3);
  /// Throws core::Error(kInvalidArgument, "invalid_diff") on corrupt input or output over max_bytes.
  [[nodiscard]] static std::string Decompress(const std::string& compressed, uint64_t max_bytes = 4ull << 30);

  /// Schema version of the open database.
  [[nodiscard]] int SchemaVersion();

  /// API tokens (storage/src/tokens.cpp). AddToken returns the record with its new id;
  /// RevokeToken and FindToken throw kNotFound "token_not_found" for an unknown id.
  TokenRecord AddToken(const std::string& name, const std::string& hash_hex, const std::string& scopes_json);
  [[nodiscard]] std::vector<TokenRecord> ListTokens();
  [[nodiscard]] TokenRecord FindToken(int64_t id);
  /// Marks the token revoked (idempotent); returns the record as stored now.
  TokenRecord RevokeToken(int64_t id);
  /// Records when tokens were last used, in one transaction (ids not found are skipped).
  void TouchTokens(const std::vector<std::pair<int64_t, int64_t>>& id_and_time_ms);

 private:
  /// Runs f on the connection with the store's mutex held, inside one transaction (IMMEDIATE when
  /// `write`), committed when f returns: the seam for the token methods kept in tokens.cpp.
  void RunLocked(bool write, const std::function<void(sqlite::Connection&)>& f);

  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace mapfuse::storage
