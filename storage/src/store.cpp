// Store over one SQLite connection guarded by one mutex: every public call takes the mutex and
// runs in one transaction (IMMEDIATE when it writes, DEFERRED when it only reads, so a call's reads
// see one consistent state even if another process writes the file). Encoding, compression and
// decompression of change sets run outside the mutex: they are the expensive part and need no
// database state.
#include "mapfuse/storage/store.h"

#include <sqlite3.h>
#include <zstd.h>

#include <algorithm>
#include <cassert>
#include <chrono>
#include <limits>
#include <mutex>
#include <utility>

#include "db_lock.h"
#include "mapfuse/core/error.h"
#include "migrations.h"
#include "node_pose.h"
#include "sqlite.h"

namespace mapfuse::storage {
namespace {

using sqlite::Connection;
using sqlite::Statement;
using sqlite::Transaction;
using sqlite::TransactionMode;

constexpr std::string_view kCreateSource = R"({"kind":"create"})";

/// Columns read by ReadMap(), in its order.
constexpr std::string_view kMapColumns =
    "id, name, resolution_m, prob_hit, prob_miss, clamp_min, clamp_max, occupancy_threshold, head_version, "
    "created_ms, updated_ms";

int64_t NowMs() {
  using namespace std::chrono;
  return duration_cast<milliseconds>(system_clock::now().time_since_epoch()).count();
}

/// SQLite integers are signed; versions above INT64_MAX cannot exist, so clamping is exact for queries.
int64_t ToSql(uint64_t value) {
  return static_cast<int64_t>(std::min<uint64_t>(value, std::numeric_limits<int64_t>::max()));
}

MapRecord ReadMap(const Statement& statement) {
  MapRecord map;
  map.id = statement.ColumnInt64(0);
  map.name = statement.ColumnText(1);
  map.resolution_m = statement.ColumnDouble(2);
  map.sensor_model.prob_hit = statement.ColumnDouble(3);
  map.sensor_model.prob_miss = statement.ColumnDouble(4);
  map.sensor_model.clamp_min = statement.ColumnDouble(5);
  map.sensor_model.clamp_max = statement.ColumnDouble(6);
  map.sensor_model.occupancy_threshold = statement.ColumnDouble(7);
  map.version = static_cast<uint64_t>(statement.ColumnInt64(8));
  map.created_ms = statement.ColumnInt64(9);
  map.updated_ms = statement.ColumnInt64(10);
  return map;
}

[[noreturn]] void ThrowMapNotFound(int64_t id) {
  throw core::Error(core::ErrorCode::kNotFound, "map_not_found", "map " + std::to_string(id) + " not found");
}

void CheckName(const std::string& name) {
  if (name.empty()) core::ThrowInvalid("invalid_name", "map name must not be empty");
}

[[noreturn]] void ThrowInvalidDiff(std::string detail) {
  throw core::Error(core::ErrorCode::kInvalidArgument, "invalid_diff", "corrupt or oversized compressed change set",
                    std::move(detail));
}

/// Decodes a stored blob. Bad bytes here mean the database is damaged, not that a client sent bad
/// input, so the failure is kStorage (HTTP 500) rather than Decompress's kInvalidArgument.
core::ChangeSet DecodeStored(const std::string& compressed, int64_t map_id, uint64_t version, const char* what) {
  try {
    return core::Decode(Store::Decompress(compressed));
  } catch (const core::Error& error) {
    throw core::Error(core::ErrorCode::kStorage, "storage_error",
                      std::string("a stored change set is corrupt (") + what + " of version " +
                          std::to_string(version) + ")",
                      std::string(what) + " of map " + std::to_string(map_id) + " version " + std::to_string(version) +
                          ": " + error.what() + " " + error.detail());
  }
}

/// Checks the ChangeSet invariant the history relies on: sorted by address, one change per address.
[[maybe_unused]] bool IsNormalized(const core::ChangeSet& changes) {
  for (size_t i = 1; i < changes.changes.size(); ++i) {
    if (changes.changes[i - 1].address.Packed() >= changes.changes[i].address.Packed()) return false;
  }
  return true;
}

std::unique_ptr<DatabaseLock> LockFor(const StoreOptions& options) {
  if (!options.exclusive_lock || options.path == ":memory:" || options.path.empty()) return nullptr;
  return std::make_unique<DatabaseLock>(options.path);
}

}  // namespace

struct Store::Impl {
  // The lock before the connection: a second server must not even open the file (opening a WAL
  // database may run recovery on it).
  explicit Impl(const StoreOptions& options) : options(options), lock(LockFor(options)), db(options.path) {
    sqlite3_busy_timeout(db.handle(), std::max(0, options.busy_timeout_ms));
    // Before anything writes to the file (journal_mode does), so a newer database is left untouched.
    CheckSchemaNotTooNew(ReadSchemaVersion(db));
    db.Exec("PRAGMA foreign_keys = ON");
    if (QueryText("PRAGMA foreign_keys") != "1") {
      throw core::Error(core::ErrorCode::kStorage, "storage_error", "SQLite lacks foreign key support",
                        "PRAGMA foreign_keys did not stay on");
    }
    // WAL: readers do not block the writer, and a commit is one append (+ fsync) to the log.
    // An in-memory database reports "memory" and cannot use WAL; that is fine for tests.
    const std::string journal = QueryText("PRAGMA journal_mode = WAL");
    if (journal != "wal" && journal != "memory") {
      throw core::Error(core::ErrorCode::kStorage, "storage_error", "could not enable WAL journaling",
                        "PRAGMA journal_mode returned '" + journal + "' for " + options.path);
    }
    // In WAL mode NORMAL syncs only at checkpoints: a commit survives a process crash, not power loss.
    db.Exec(options.sync == SyncMode::kFull ? "PRAGMA synchronous = FULL" : "PRAGMA synchronous = NORMAL");
    Migrate(db);
    if (options.max_db_bytes > 0) {
      const int64_t page_size = std::stoll(QueryText("PRAGMA page_size"));
      const uint64_t pages = std::max<uint64_t>(1, options.max_db_bytes / static_cast<uint64_t>(page_size));
      // SQLite keeps the limit at or above the current page count.
      db.Exec("PRAGMA max_page_count = " + std::to_string(std::min<uint64_t>(pages, 0xfffffffe)));
    }
  }

  std::string QueryText(std::string_view sql) {
    auto statement = db.Prepare(sql);
    return statement.Step() ? statement.ColumnText(0) : std::string();
  }

  std::optional<MapRecord> FindMapLocked(int64_t id) {
    auto statement = db.Prepare("SELECT " + std::string(kMapColumns) + " FROM maps WHERE id = ?");
    statement.BindInt64(1, id);
    if (!statement.Step()) return std::nullopt;
    return ReadMap(statement);
  }

  /// The map's head version; throws map_not_found.
  uint64_t HeadLocked(int64_t id) {
    auto statement = db.Prepare("SELECT head_version FROM maps WHERE id = ?");
    statement.BindInt64(1, id);
    if (!statement.Step()) ThrowMapNotFound(id);
    return static_cast<uint64_t>(statement.ColumnInt64(0));
  }

  void InsertVersion(int64_t map_id, uint64_t version, int64_t time_ms, uint64_t changed_leaves,
                     std::string_view source, const std::string& diff) {
    db.Prepare(
          "INSERT INTO versions (map_id, version, time_ms, changed_leaves, source, diff) VALUES (?, ?, ?, ?, ?, ?)")
        .BindInt64(1, map_id)
        .BindInt64(2, ToSql(version))
        .BindInt64(3, time_ms)
        .BindInt64(4, ToSql(changed_leaves))
        .BindText(5, source)
        .BindBlob(6, diff)
        .Run();
    // The history index: running sums, so the work between any two versions is two lookups. A
    // version whose predecessor has no index row (a damaged database) gets none either; readers
    // then fall back to the plain chain.
    if (version == 0) {
      db.Prepare("INSERT INTO version_index (map_id, version, leaves_through, bytes_through) VALUES (?, 0, ?, ?)")
          .BindInt64(1, map_id)
          .BindInt64(2, ToSql(changed_leaves))
          .BindInt64(3, static_cast<int64_t>(diff.size()))
          .Run();
    } else {
      db.Prepare(
            "INSERT INTO version_index (map_id, version, leaves_through, bytes_through) "
            "SELECT ?1, ?2, leaves_through + ?3, bytes_through + ?4 FROM version_index "
            "WHERE map_id = ?1 AND version = ?2 - 1")
          .BindInt64(1, map_id)
          .BindInt64(2, ToSql(version))
          .BindInt64(3, ToSql(changed_leaves))
          .BindInt64(4, static_cast<int64_t>(diff.size()))
          .Run();
    }
  }

  /// Leaves changed in versions 1..version (the history index); nullopt if the row is missing.
  std::optional<uint64_t> LeavesThroughLocked(int64_t map_id, uint64_t version) {
    auto statement = db.Prepare("SELECT leaves_through FROM version_index WHERE map_id = ? AND version = ?");
    statement.BindInt64(1, map_id).BindInt64(2, ToSql(version));
    if (!statement.Step()) return std::nullopt;
    return static_cast<uint64_t>(statement.ColumnInt64(0));
  }

  struct SnapshotRow {
    uint64_t version = 0;
    uint64_t leaves = 0;
  };
  /// The newest snapshot at or before `version` (`before`), or the oldest at or after it.
  std::optional<SnapshotRow> SnapshotNearLocked(int64_t map_id, uint64_t version, bool before) {
    auto statement = db.Prepare(before ? "SELECT version, leaf_count FROM snapshots WHERE map_id = ? AND version <= ? "
                                         "ORDER BY version DESC LIMIT 1"
                                       : "SELECT version, leaf_count FROM snapshots WHERE map_id = ? AND version >= ? "
                                         "ORDER BY version ASC LIMIT 1");
    statement.BindInt64(1, map_id).BindInt64(2, ToSql(version));
    if (!statement.Step()) return std::nullopt;
    return SnapshotRow{static_cast<uint64_t>(statement.ColumnInt64(0)), static_cast<uint64_t>(statement.ColumnInt64(1))};
  }

  HistorySinceSnapshot HistorySinceLocked(int64_t map_id) {
    const uint64_t head = HeadLocked(map_id);
    HistorySinceSnapshot since;
    if (auto snapshot = SnapshotNearLocked(map_id, head, true)) since.snapshot_version = snapshot->version;
    since.versions = head - since.snapshot_version;
    const auto at_head = LeavesThroughLocked(map_id, head);
    const auto at_snapshot = LeavesThroughLocked(map_id, since.snapshot_version);
    if (at_head && at_snapshot && *at_head >= *at_snapshot) {
      since.changed_leaves = *at_head - *at_snapshot;
      return since;
    }
    // An incomplete index (a damaged database): sum the rows themselves.
    auto statement = db.Prepare("SELECT COALESCE(SUM(changed_leaves), 0) FROM versions WHERE map_id = ? AND version > ?");
    statement.BindInt64(1, map_id).BindInt64(2, ToSql(since.snapshot_version));
    since.changed_leaves = statement.Step() ? static_cast<uint64_t>(statement.ColumnInt64(0)) : 0;
    return since;
  }

  [[noreturn]] void ThrowVersionNotFound(int64_t map_id, uint64_t version, uint64_t head) {
    throw core::Error(core::ErrorCode::kNotFound, "version_not_found",
                      "version " + std::to_string(version) + " of map " + std::to_string(map_id) +
                          " not found (latest is " + std::to_string(head) + ")");
  }

  /// The cheapest way from `from` to `to` by the history index (history.h). A path may go along
  /// change sets to a snapshot next to `from` (the one before or after it, or version 0), jump to
  /// a snapshot next to `to` by comparing the two, and go along change sets from there to `to`.
  /// Every leg is bounded by the snapshot policy, so the whole is too, however far apart the two are.
  HistoryPlan PlanLocked(int64_t map_id, uint64_t from, uint64_t to) {
    const uint64_t head = HeadLocked(map_id);
    for (uint64_t v : {from, to}) {
      if (v > head) ThrowVersionNotFound(map_id, v, head);
    }
    const uint64_t k = options.snapshots.version_cost_leaves;
    HistoryPlan plan;
    plan.from = plan.via_from = plan.via_to = from;
    plan.to = to;
    plan.change_sets = from > to ? from - to : to - from;
    const auto at_from = LeavesThroughLocked(map_id, from);
    const auto at_to = LeavesThroughLocked(map_id, to);
    if (!at_from || !at_to) {
      plan.fallback = true;
      return plan;
    }
    struct Point {
      uint64_t version, snapshot_leaves, leaves_through;
    };
    auto Chain = [&](const Point& a, const Point& b) {
      const uint64_t versions = a.version > b.version ? a.version - b.version : b.version - a.version;
      const uint64_t leaves = a.leaves_through > b.leaves_through ? a.leaves_through - b.leaves_through
                                                                  : b.leaves_through - a.leaves_through;
      return leaves + k * versions;
    };
    auto Read = [&](const Point& s) { return s.version == 0 ? uint64_t{0} : s.snapshot_leaves + k; };
    const Point f{from, 0, *at_from}, t{to, 0, *at_to};
    plan.cost_leaves = Chain(f, t);
    // Candidate snapshots: the empty map, and those on either side of each end.
    std::vector<Point> snapshots = {{0, 0, 0}};
    for (const uint64_t v : {from, to}) {
      for (const bool before : {true, false}) {
        const auto row = SnapshotNearLocked(map_id, v, before);
        if (!row) continue;
        const auto through = LeavesThroughLocked(map_id, row->version);
        if (!through) continue;
        if (std::none_of(snapshots.begin(), snapshots.end(), [&](const Point& p) { return p.version == row->version; }))
          snapshots.push_back({row->version, row->leaves, *through});
      }
    }
    for (const Point& x : snapshots) {
      for (const Point& y : snapshots) {
        const bool jump = x.version != y.version;
        const uint64_t cost = Chain(f, x) + (jump ? Read(x) + Read(y) : 0) + Chain(y, t);
        if (cost >= plan.cost_leaves) continue;  // ties keep the plain chain
        plan.via_from = x.version;
        plan.via_to = y.version;
        plan.cost_leaves = cost;
        plan.change_sets = (from > x.version ? from - x.version : x.version - from) +
                           (to > y.version ? to - y.version : y.version - to);
        plan.snapshot_leaves = jump ? (x.version ? x.snapshot_leaves : 0) + (y.version ? y.snapshot_leaves : 0) : 0;
      }
    }
    return plan;
  }

  void InsertMeasurements(int64_t map_id, uint64_t version, const std::vector<core::RecordedScan>& scans,
                          const std::vector<std::string>& data) {
    if (data.empty()) return;
    auto last = db.Prepare("SELECT COALESCE(MAX(seq), 0) FROM measurements WHERE map_id = ?");
    last.BindInt64(1, map_id);
    int64_t seq = last.Step() ? last.ColumnInt64(0) : 0;
    for (size_t i = 0; i < data.size(); ++i) {
      const core::RecordedScan& scan = scans[i];
      auto insert = db.Prepare(
          "INSERT INTO measurements (map_id, seq, version, endpoints, data, session, node) VALUES (?, ?, ?, ?, ?, ?, ?)");
      insert.BindInt64(1, map_id)
          .BindInt64(2, ++seq)
          .BindInt64(3, ToSql(version))
          .BindInt64(4, ToSql(scan.relative ? scan.relative->points.size() : scan.endpoints.size()))
          .BindBlob(5, data[i]);
      if (scan.node) {
        insert.BindText(6, scan.node->session).BindInt64(7, ToSql(scan.node->node));
        // The session's row normally exists from its hello (SaveSession); a bare one keeps the
        // foreign key whatever the caller did.
        db.Prepare(
              "INSERT OR IGNORE INTO stream_sessions (map_id, id, robot, pose_source, started_ms) VALUES (?, ?, '', "
              "'unknown', ?)")
            .BindInt64(1, map_id)
            .BindText(2, scan.node->session)
            .BindInt64(3, NowMs())
            .Run();
        auto node = db.Prepare(
            "INSERT OR REPLACE INTO trajectory_nodes (map_id, session, node, stamp_ns, pose) VALUES (?, ?, ?, ?, ?)");
        node.BindInt64(1, map_id).BindText(2, scan.node->session).BindInt64(3, ToSql(scan.node->node));
        node.BindInt64(4, scan.node->stamp_ns).BindBlob(5, EncodeNodePose(scan.node->T_map_base));
        node.Run();
      }
      insert.Run();
    }
  }

  void UpdatePoses(int64_t map_id, const std::vector<NodePose>& poses) {
    for (const NodePose& p : poses) {
      auto update = db.Prepare("UPDATE trajectory_nodes SET pose = ? WHERE map_id = ? AND session = ? AND node = ?");
      update.BindBlob(1, EncodeNodePose(p.T_map_base));
      update.BindInt64(2, map_id).BindText(3, p.session).BindInt64(4, ToSql(p.node));
      update.Run();
      if (db.Changes() == 0) {
        throw core::Error(core::ErrorCode::kNotFound, "node_not_found",
                          "session " + p.session + " has no node " + std::to_string(p.node));
      }
    }
  }

  const StoreOptions options;
  std::unique_ptr<DatabaseLock> lock;  ///< null when not locking (":memory:", or exclusive_lock off)
  std::mutex mutex;                    ///< guards db and every transaction on it
  Connection db;
};

namespace {
std::string EncodeMeasurement(const core::RecordedScan& m, int level) {
  return Store::Compress(m.relative ? core::EncodeRelativeScan(*m.relative) : core::EncodeRecordedScan(m), level);
}
}  // namespace

Store::Store(const StoreOptions& options) : impl_(std::make_unique<Impl>(options)) {}

Store::~Store() = default;

MapRecord Store::CreateMap(const std::string& name, double resolution_m, const core::SensorModel& model) {
  CheckName(name);
  const std::string empty_diff = Compress(core::Encode(core::ChangeSet{}), impl_->options.zstd_level);
  const int64_t now_ms = NowMs();

  std::lock_guard lock(impl_->mutex);
  Transaction transaction(impl_->db, TransactionMode::kImmediate);
  impl_->db
      .Prepare(
          "INSERT INTO maps (name, resolution_m, prob_hit, prob_miss, clamp_min, clamp_max, occupancy_threshold, "
          "head_version, created_ms, updated_ms) VALUES (?, ?, ?, ?, ?, ?, ?, 0, ?, ?)")
      .BindText(1, name)
      .BindDouble(2, resolution_m)
      .BindDouble(3, model.prob_hit)
      .BindDouble(4, model.prob_miss)
      .BindDouble(5, model.clamp_min)
      .BindDouble(6, model.clamp_max)
      .BindDouble(7, model.occupancy_threshold)
      .BindInt64(8, now_ms)
      .BindInt64(9, now_ms)
      .Run();
  MapRecord map;
  map.id = impl_->db.LastInsertRowId();
  map.name = name;
  map.resolution_m = resolution_m;
  map.sensor_model = model;
  map.version = 0;
  map.created_ms = now_ms;
  map.updated_ms = now_ms;
  impl_->InsertVersion(map.id, 0, now_ms, 0, kCreateSource, empty_diff);
  transaction.Commit();
  return map;
}

std::vector<MapRecord> Store::ListMaps() {
  std::lock_guard lock(impl_->mutex);
  auto statement = impl_->db.Prepare("SELECT " + std::string(kMapColumns) + " FROM maps ORDER BY id");
  std::vector<MapRecord> maps;
  while (statement.Step()) maps.push_back(ReadMap(statement));
  return maps;
}

std::optional<MapRecord> Store::FindMap(int64_t id) {
  std::lock_guard lock(impl_->mutex);
  return impl_->FindMapLocked(id);
}

MapRecord Store::GetMap(int64_t id) {
  auto map = FindMap(id);
  if (!map) ThrowMapNotFound(id);
  return *std::move(map);
}

MapRecord Store::RenameMap(int64_t id, const std::string& name) {
  CheckName(name);
  std::lock_guard lock(impl_->mutex);
  Transaction transaction(impl_->db, TransactionMode::kImmediate);
  impl_->db.Prepare("UPDATE maps SET name = ?, updated_ms = ? WHERE id = ?")
      .BindText(1, name)
      .BindInt64(2, NowMs())
      .BindInt64(3, id)
      .Run();
  if (impl_->db.Changes() == 0) ThrowMapNotFound(id);
  auto map = impl_->FindMapLocked(id);
  assert(map.has_value());
  transaction.Commit();
  return *std::move(map);
}

void Store::DeleteMap(int64_t id) {
  std::lock_guard lock(impl_->mutex);
  Transaction transaction(impl_->db, TransactionMode::kImmediate);
  // Versions and snapshots go by ON DELETE CASCADE, within this statement.
  impl_->db.Prepare("DELETE FROM maps WHERE id = ?").BindInt64(1, id).Run();
  if (impl_->db.Changes() == 0) ThrowMapNotFound(id);
  transaction.Commit();
}

void Store::CommitVersion(int64_t map_id, uint64_t version, int64_t time_ms, const std::string& source_json,
                          const core::ChangeSet& changes, const core::ChangeSet* snapshot,
                          const std::vector<core::RecordedScan>* measurements,
                          const std::vector<NodePose>* pose_updates) {
  // The history is only replayable if every stored set keeps ChangeSet's ordering invariant.
  assert(IsNormalized(changes) && "CommitVersion: changes must be sorted by address and unique");
  assert((snapshot == nullptr || IsNormalized(*snapshot)) && "CommitVersion: snapshot must be normalized");
  const int level = impl_->options.zstd_level;
  const std::string diff = CompressChanges(changes, level);
  // The first version's changes are its snapshot (MapService passes the same set): encoded once.
  const std::string snapshot_data =
      snapshot == nullptr ? std::string() : snapshot == &changes ? diff : CompressChanges(*snapshot, level);
  std::vector<std::string> measurement_data;
  if (measurements != nullptr) {
    measurement_data.reserve(measurements->size());
    for (const core::RecordedScan& m : *measurements) measurement_data.push_back(EncodeMeasurement(m, level));
  }

  std::lock_guard lock(impl_->mutex);
  Transaction transaction(impl_->db, TransactionMode::kImmediate);
  const uint64_t head = impl_->HeadLocked(map_id);
  if (version != head + 1) {
    throw core::Error(core::ErrorCode::kConflict, "version_conflict",
                      "map " + std::to_string(map_id) + " is at version " + std::to_string(head) +
                          "; cannot commit version " + std::to_string(version));
  }
  impl_->InsertVersion(map_id, version, time_ms, changes.size(), source_json, diff);
  if (snapshot != nullptr) {
    impl_->db.Prepare("INSERT INTO snapshots (map_id, version, leaf_count, data) VALUES (?, ?, ?, ?)")
        .BindInt64(1, map_id)
        .BindInt64(2, ToSql(version))
        .BindInt64(3, ToSql(snapshot->size()))
        .BindBlob(4, snapshot_data)
        .Run();
  }
  if (measurements != nullptr) impl_->InsertMeasurements(map_id, version, *measurements, measurement_data);
  if (pose_updates != nullptr) impl_->UpdatePoses(map_id, *pose_updates);
  impl_->db.Prepare("UPDATE maps SET head_version = ?, updated_ms = ? WHERE id = ?")
      .BindInt64(1, ToSql(version))
      .BindInt64(2, NowMs())
      .BindInt64(3, map_id)
      .Run();
  transaction.Commit();  // WAL append (+ fsync under SyncMode::kFull): durable from here on
}

std::vector<VersionRecord> Store::ListVersions(int64_t map_id, uint64_t from, uint64_t to) {
  std::lock_guard lock(impl_->mutex);
  Transaction transaction(impl_->db, TransactionMode::kDeferred);
  (void)impl_->HeadLocked(map_id);
  // length() of a blob is read from the record header; the diff itself is not loaded.
  auto statement = impl_->db.Prepare(
      "SELECT v.version, v.time_ms, v.changed_leaves, v.source, length(v.diff), s.version IS NOT NULL "
      "FROM versions v LEFT JOIN snapshots s ON s.map_id = v.map_id AND s.version = v.version "
      "WHERE v.map_id = ? AND v.version BETWEEN ? AND ? ORDER BY v.version");
  statement.BindInt64(1, map_id).BindInt64(2, ToSql(from)).BindInt64(3, ToSql(to));
  std::vector<VersionRecord> versions;
  while (statement.Step()) {
    VersionRecord record;
    record.version = static_cast<uint64_t>(statement.ColumnInt64(0));
    record.time_ms = statement.ColumnInt64(1);
    record.changed_leaves = static_cast<uint64_t>(statement.ColumnInt64(2));
    record.source = statement.ColumnText(3);
    record.diff_bytes = static_cast<uint64_t>(statement.ColumnInt64(4));
    record.has_snapshot = statement.ColumnInt64(5) != 0;
    versions.push_back(std::move(record));
  }
  return versions;
}

std::vector<core::ChangeSet> Store::LoadChanges(int64_t map_id, uint64_t from, uint64_t to) {
  std::vector<std::string> compressed;
  {
    std::lock_guard lock(impl_->mutex);
    Transaction transaction(impl_->db, TransactionMode::kDeferred);
    const uint64_t head = impl_->HeadLocked(map_id);
    if (from > to || to > head) {
      throw core::Error(core::ErrorCode::kNotFound, "version_not_found",
                        "versions (" + std::to_string(from) + ", " + std::to_string(to) + "] of map " +
                            std::to_string(map_id) + " do not exist; its latest version is " + std::to_string(head));
    }
    auto statement = impl_->db.Prepare(
        "SELECT version, diff FROM versions WHERE map_id = ? AND version > ? AND version <= ? ORDER BY version");
    statement.BindInt64(1, map_id).BindInt64(2, ToSql(from)).BindInt64(3, ToSql(to));
    compressed.reserve(static_cast<size_t>(to - from));
    while (statement.Step()) {
      const auto version = static_cast<uint64_t>(statement.ColumnInt64(0));
      const uint64_t expected = from + 1 + compressed.size();
      if (version != expected) break;
      compressed.push_back(statement.ColumnBlob(1));
    }
    if (compressed.size() != to - from) {
      const uint64_t missing = from + 1 + compressed.size();
      throw core::Error(core::ErrorCode::kNotFound, "version_not_found",
                        "version " + std::to_string(missing) + " of map " + std::to_string(map_id) + " not found",
                        "missing below the head " + std::to_string(head) + ": the database is inconsistent");
    }
  }
  std::vector<core::ChangeSet> changes;
  changes.reserve(compressed.size());
  for (size_t i = 0; i < compressed.size(); ++i) {
    changes.push_back(DecodeStored(compressed[i], map_id, from + 1 + i, "diff"));
  }
  return changes;
}

Snapshot Store::LoadSnapshotAtOrBefore(int64_t map_id, uint64_t version) {
  Snapshot snapshot;
  std::string compressed;
  {
    std::lock_guard lock(impl_->mutex);
    Transaction transaction(impl_->db, TransactionMode::kDeferred);
    (void)impl_->HeadLocked(map_id);
    auto statement = impl_->db.Prepare(
        "SELECT version, data FROM snapshots WHERE map_id = ? AND version <= ? ORDER BY version DESC LIMIT 1");
    statement.BindInt64(1, map_id).BindInt64(2, ToSql(version));
    if (!statement.Step()) return snapshot;  // version 0: the empty map
    snapshot.version = static_cast<uint64_t>(statement.ColumnInt64(0));
    compressed = statement.ColumnBlob(1);
  }
  snapshot.leaves = DecodeStored(compressed, map_id, snapshot.version, "snapshot");
  return snapshot;
}

uint64_t Store::ChangedLeavesSinceSnapshot(int64_t map_id) {
  std::lock_guard lock(impl_->mutex);
  Transaction transaction(impl_->db, TransactionMode::kDeferred);
  (void)impl_->HeadLocked(map_id);
  auto statement = impl_->db.Prepare(
      "SELECT COALESCE(SUM(changed_leaves), 0) FROM versions WHERE map_id = ?1 AND version > "
      "COALESCE((SELECT MAX(version) FROM snapshots WHERE map_id = ?1), 0)");
  statement.BindInt64(1, map_id);
  const bool row = statement.Step();
  assert(row);
  (void)row;
  return static_cast<uint64_t>(statement.ColumnInt64(0));
}

HistorySinceSnapshot Store::HistorySinceLastSnapshot(int64_t map_id) {
  std::lock_guard lock(impl_->mutex);
  Transaction transaction(impl_->db, TransactionMode::kDeferred);
  return impl_->HistorySinceLocked(map_id);
}

bool Store::SnapshotDue(int64_t map_id, uint64_t changed_leaves, uint64_t map_leaves) {
  return storage::SnapshotDue(impl_->options.snapshots, HistorySinceLastSnapshot(map_id), changed_leaves, map_leaves);
}

HistoryPlan Store::PlanDiff(int64_t map_id, uint64_t from, uint64_t to) {
  std::lock_guard lock(impl_->mutex);
  Transaction transaction(impl_->db, TransactionMode::kDeferred);
  return impl_->PlanLocked(map_id, from, to);
}

namespace {

/// `first` then `second`, without a merge pass when either is empty.
core::ChangeSet Then(core::ChangeSet first, core::ChangeSet second) {
  if (first.empty()) return second;
  if (second.empty()) return first;
  return core::Compose(first, second);
}

}  // namespace

std::vector<core::ChangeSet> Store::LoadDiffSteps(int64_t map_id, uint64_t from, uint64_t to) {
  const HistoryPlan plan = PlanDiff(map_id, from, to);
  // Along the stored change sets, backwards by their inverses.
  auto chain = [&](uint64_t a, uint64_t b) -> core::ChangeSet {
    if (a == b) return {};
    if (a < b) return core::ComposeAll(LoadChanges(map_id, a, b));
    return core::Inverse(core::ComposeAll(LoadChanges(map_id, b, a)));
  };
  // A snapshot is the state from the empty map; version 0 is the empty map.
  auto state = [&](uint64_t version) -> core::ChangeSet {
    if (version == 0) return {};
    Snapshot snapshot = LoadSnapshotAtOrBefore(map_id, version);
    if (snapshot.version != version) {
      throw core::Error(core::ErrorCode::kStorage, "storage_error", "a stored snapshot disappeared",
                        "map " + std::to_string(map_id) + " snapshot " + std::to_string(version));
    }
    return std::move(snapshot.leaves);
  };
  std::vector<core::ChangeSet> steps;
  auto add = [&](core::ChangeSet step) {
    if (!step.empty()) steps.push_back(std::move(step));
  };
  add(chain(plan.from, plan.via_from));
  // State to state: back to the empty map from one snapshot, then up to the other.
  if (plan.via_from != plan.via_to) add(Then(core::Inverse(state(plan.via_from)), state(plan.via_to)));
  add(chain(plan.via_to, plan.to));
  return steps;
}

core::ChangeSet Store::LoadDiff(int64_t map_id, uint64_t from, uint64_t to) {
  std::vector<core::ChangeSet> steps = LoadDiffSteps(map_id, from, to);
  core::ChangeSet out;
  for (core::ChangeSet& step : steps) out = Then(std::move(out), std::move(step));
  return out;
}

core::ChangeSet Store::LoadState(int64_t map_id, uint64_t version) { return LoadDiff(map_id, 0, version); }

std::string Store::Compress(const std::string& raw, int level) {
  std::unique_ptr<ZSTD_CCtx, decltype(&ZSTD_freeCCtx)> context(ZSTD_createCCtx(), &ZSTD_freeCCtx);
  if (!context) throw core::Error(core::ErrorCode::kInternal, "internal_error", "out of memory compressing");
  // The content checksum (4 bytes) makes Decompress detect a damaged blob instead of decoding garbage.
  ZSTD_CCtx_setParameter(context.get(), ZSTD_c_compressionLevel, level);
  ZSTD_CCtx_setParameter(context.get(), ZSTD_c_checksumFlag, 1);
  std::string out(ZSTD_compressBound(raw.size()), '\0');
  const size_t size = ZSTD_compress2(context.get(), out.data(), out.size(), raw.data(), raw.size());
  if (ZSTD_isError(size)) {
    throw core::Error(core::ErrorCode::kInternal, "internal_error", "zstd compression failed", ZSTD_getErrorName(size));
  }
  out.resize(size);
  return out;
}

std::string Store::CompressChanges(const core::ChangeSet& changes, int level) {
  std::unique_ptr<ZSTD_CCtx, decltype(&ZSTD_freeCCtx)> context(ZSTD_createCCtx(), &ZSTD_freeCCtx);
  if (!context) throw core::Error(core::ErrorCode::kInternal, "internal_error", "out of memory compressing");
  ZSTD_CCtx_setParameter(context.get(), ZSTD_c_compressionLevel, level);
  ZSTD_CCtx_setParameter(context.get(), ZSTD_c_checksumFlag, 1);
  // The frame header declares the content size, as Compress's one-shot frames do.
  ZSTD_CCtx_setPledgedSrcSize(context.get(), core::EncodedSize(changes));
  std::string out;
  std::string buffer(ZSTD_CStreamOutSize(), '\0');
  const auto feed = [&](std::string_view chunk, ZSTD_EndDirective mode) {
    ZSTD_inBuffer in{chunk.data(), chunk.size(), 0};
    for (;;) {
      ZSTD_outBuffer o{buffer.data(), buffer.size(), 0};
      const size_t remaining = ZSTD_compressStream2(context.get(), &o, &in, mode);
      if (ZSTD_isError(remaining)) {
        throw core::Error(core::ErrorCode::kInternal, "internal_error", "zstd compression failed",
                          ZSTD_getErrorName(remaining));
      }
      out.append(buffer.data(), o.pos);
      const bool done = mode == ZSTD_e_end ? remaining == 0 : in.pos == in.size;
      if (done) return;
    }
  };
  core::EncodeChunks(changes, [&](std::string_view chunk) { feed(chunk, ZSTD_e_continue); });
  feed({}, ZSTD_e_end);
  return out;
}

std::string Store::Decompress(const std::string& compressed, uint64_t max_bytes) {
  if (compressed.empty()) ThrowInvalidDiff("empty input");
  const unsigned long long declared = ZSTD_getFrameContentSize(compressed.data(), compressed.size());
  if (declared == ZSTD_CONTENTSIZE_ERROR) ThrowInvalidDiff("not a zstd frame");
  if (declared != ZSTD_CONTENTSIZE_UNKNOWN && declared > max_bytes) {
    ThrowInvalidDiff("declared size " + std::to_string(declared) + " exceeds " + std::to_string(max_bytes));
  }
  std::unique_ptr<ZSTD_DCtx, decltype(&ZSTD_freeDCtx)> context(ZSTD_createDCtx(), &ZSTD_freeDCtx);
  if (!context) throw core::Error(core::ErrorCode::kInternal, "internal_error", "out of memory decompressing");

  // Streaming, so frames without a declared size (other encoders, concatenated frames) work too.
  // The buffer may reach max_bytes + 1: one byte past the limit proves the output is too large.
  // A declared size only seeds the buffer, capped, since a damaged header may lie.
  constexpr size_t kInitialCap = size_t{16} << 20;
  const size_t limit = static_cast<size_t>(std::min<uint64_t>(max_bytes, std::numeric_limits<size_t>::max() - 1)) + 1;
  const size_t seed = declared != ZSTD_CONTENTSIZE_UNKNOWN
                          ? static_cast<size_t>(declared)
                          : std::max<size_t>(compressed.size() * 4, ZSTD_DStreamOutSize());
  std::string out(std::min({seed, kInitialCap, limit}), '\0');
  ZSTD_inBuffer in{compressed.data(), compressed.size(), 0};
  size_t produced = 0;
  for (;;) {
    if (produced == out.size()) {
      if (out.size() >= limit) ThrowInvalidDiff("output exceeds " + std::to_string(max_bytes) + " bytes");
      out.resize(std::min(limit, std::max(out.size() * 2, ZSTD_DStreamOutSize())));
    }
    ZSTD_outBuffer buffer{out.data(), out.size(), produced};
    const size_t rc = ZSTD_decompressStream(context.get(), &buffer, &in);
    if (ZSTD_isError(rc)) ThrowInvalidDiff(ZSTD_getErrorName(rc));
    produced = buffer.pos;
    if (produced > max_bytes) ThrowInvalidDiff("output exceeds " + std::to_string(max_bytes) + " bytes");
    if (rc == 0 && in.pos == in.size) break;  // last frame complete and flushed
    // The decoder had room to write but wants input that does not exist: the input is cut short.
    if (in.pos == in.size && buffer.pos < buffer.size) ThrowInvalidDiff("truncated input");
  }
  out.resize(produced);
  return out;
}

void Store::AppendMeasurements(int64_t map_id, uint64_t version, const std::vector<core::RecordedScan>& measurements,
                               const std::vector<NodePose>* pose_updates) {
  std::vector<std::string> data;
  for (const core::RecordedScan& m : measurements) data.push_back(EncodeMeasurement(m, impl_->options.zstd_level));
  std::lock_guard lock(impl_->mutex);
  Transaction transaction(impl_->db, TransactionMode::kImmediate);
  const uint64_t head = impl_->HeadLocked(map_id);
  if (version > head) {
    throw core::Error(core::ErrorCode::kConflict, "version_conflict", "cannot append measurements to a future version");
  }
  impl_->InsertMeasurements(map_id, version, measurements, data);
  if (pose_updates != nullptr) impl_->UpdatePoses(map_id, *pose_updates);
  transaction.Commit();
}

namespace {

struct StoredRecord {
  uint64_t version = 0;
  std::string data;
  std::optional<NodePose> node;
};

core::RecordedScan DecodeStored(int64_t map_id, const StoredRecord& stored) {
  core::RecordedScan scan;
  try {
    const std::string raw = Store::Decompress(stored.data);
    if (core::IsRelativeScan(raw)) {
      if (!stored.node) throw core::Error(core::ErrorCode::kInvalidArgument, "invalid_measurement", "relative record without a node");
      scan.relative = std::make_shared<const core::RelativeScan>(core::DecodeRelativeScan(raw));
      scan.node = stored.node;
      scan.max_range_m = scan.relative->max_range_m;
    } else {
      scan = core::DecodeRecordedScan(raw);
    }
  } catch (const core::Error& e) {
    // Stored bytes that do not decode are the store's failure, not the request's.
    throw core::Error(core::ErrorCode::kStorage, "storage_error", "a stored measurement is corrupt",
                      "map " + std::to_string(map_id) + ": " + e.what());
  }
  return scan;
}

}  // namespace

void Store::ForEachRecord(int64_t map_id, uint64_t from_version, uint64_t to_version,
                          const std::function<void(const core::RecordedScan&, uint64_t version)>& f) {
  constexpr int64_t kChunk = 64;
  int64_t after = 0;
  for (;;) {
    std::vector<StoredRecord> chunk;
    {
      std::lock_guard lock(impl_->mutex);
      Transaction transaction(impl_->db, TransactionMode::kDeferred);
      (void)impl_->HeadLocked(map_id);
      auto statement = impl_->db.Prepare(
          "SELECT m.seq, m.version, m.data, m.session, m.node, n.stamp_ns, n.pose, n.node IS NOT NULL "
          "FROM measurements m LEFT JOIN trajectory_nodes n "
          "  ON n.map_id = m.map_id AND n.session = m.session AND n.node = m.node "
          "WHERE m.map_id = ? AND m.seq > ? AND m.version BETWEEN ? AND ? ORDER BY m.seq LIMIT ?");
      statement.BindInt64(1, map_id)
          .BindInt64(2, after)
          .BindInt64(3, ToSql(from_version))
          .BindInt64(4, ToSql(to_version))
          .BindInt64(5, kChunk);
      while (statement.Step()) {
        after = statement.ColumnInt64(0);
        StoredRecord record;
        record.version = static_cast<uint64_t>(statement.ColumnInt64(1));
        record.data = statement.ColumnBlob(2);
        if (!statement.ColumnIsNull(3) && statement.ColumnInt64(7) != 0) {
          NodePose node;
          node.session = statement.ColumnText(3);
          node.node = static_cast<uint64_t>(statement.ColumnInt64(4));
          node.stamp_ns = statement.ColumnInt64(5);
          node.T_map_base = DecodeNodePose(statement.ColumnBlob(6));
          record.node = std::move(node);
        }
        chunk.push_back(std::move(record));
      }
    }
    // Decoded outside the lock: other requests use the store meanwhile.
    for (const StoredRecord& stored : chunk) f(DecodeStored(map_id, stored), stored.version);
    if (static_cast<int64_t>(chunk.size()) < kChunk) return;
  }
}

void Store::ForEachMeasurement(int64_t map_id, uint64_t up_to_version,
                               const std::function<void(const core::RecordedScan&)>& f) {
  std::optional<core::OccupancyMap> resolver;  // only for its key arithmetic at the map's resolution
  ForEachRecord(map_id, 0, up_to_version, [&](const core::RecordedScan& scan, uint64_t) {
    if (!scan.relative) return f(scan);
    if (!resolver) {
      core::OccupancyMap::Options options;
      options.resolution_m = GetMap(map_id).resolution_m;
      resolver.emplace(options);
    }
    f(resolver->Resolve(scan));
  });
}

uint64_t Store::CountUnloggedVersions(int64_t map_id) {
  std::lock_guard lock(impl_->mutex);
  Transaction transaction(impl_->db, TransactionMode::kDeferred);
  (void)impl_->HeadLocked(map_id);
  auto statement = impl_->db.Prepare(
      "SELECT COUNT(*) FROM versions v WHERE v.map_id = ?1 AND v.version > "
      "  (SELECT COALESCE(MAX(version), 0) FROM versions WHERE map_id = ?1 AND json_valid(source) AND "
      "   json_extract(source, '$.kind') = 'merge') "
      "AND NOT (json_valid(v.source) AND json_extract(v.source, '$.kind') = 'merge') "
      "AND NOT EXISTS (SELECT 1 FROM measurements m WHERE m.map_id = v.map_id AND m.version = v.version)");
  statement.BindInt64(1, map_id);
  return statement.Step() ? static_cast<uint64_t>(statement.ColumnInt64(0)) : 0;
}

Store::MeasurementCount Store::CountMeasurements(int64_t map_id) {
  std::lock_guard lock(impl_->mutex);
  Transaction transaction(impl_->db, TransactionMode::kDeferred);
  (void)impl_->HeadLocked(map_id);
  auto statement = impl_->db.Prepare(
      "SELECT COUNT(*), COALESCE(SUM(endpoints), 0), COALESCE(SUM(length(data)), 0) FROM measurements WHERE map_id = ?");
  statement.BindInt64(1, map_id);
  MeasurementCount count;
  if (statement.Step()) {
    count.scans = static_cast<uint64_t>(statement.ColumnInt64(0));
    count.endpoints = static_cast<uint64_t>(statement.ColumnInt64(1));
    count.bytes = static_cast<uint64_t>(statement.ColumnInt64(2));
  }
  return count;
}

namespace {

constexpr std::string_view kGuessColumns =
    "id, map_id, name, kind, format, scale_to_m, transform, info, created_ms, length(data)";

InitialGuessRecord ReadGuess(const Statement& statement) {
  InitialGuessRecord r;
  r.id = statement.ColumnInt64(0);
  r.map_id = statement.ColumnInt64(1);
  r.name = statement.ColumnText(2);
  r.kind = statement.ColumnText(3);
  r.format = statement.ColumnText(4);
  r.scale_to_m = statement.ColumnDouble(5);
  r.transform_json = statement.ColumnText(6);
  r.info_json = statement.ColumnText(7);
  r.created_ms = statement.ColumnInt64(8);
  r.data_bytes = static_cast<uint64_t>(statement.ColumnInt64(9));
  return r;
}

[[noreturn]] void ThrowGuessNotFound(int64_t map_id, int64_t id) {
  throw core::Error(core::ErrorCode::kNotFound, "initial_guess_not_found",
                    "map " + std::to_string(map_id) + " has no initial guess " + std::to_string(id));
}

}  // namespace

InitialGuessRecord Store::AddInitialGuess(const InitialGuessRecord& record, const std::string& file_bytes) {
  const std::string data = Compress(file_bytes, impl_->options.zstd_level);
  std::lock_guard lock(impl_->mutex);
  Transaction transaction(impl_->db, TransactionMode::kImmediate);
  (void)impl_->HeadLocked(record.map_id);
  const int64_t now = NowMs();
  impl_->db
      .Prepare(
          "INSERT INTO initial_guesses (map_id, name, kind, format, scale_to_m, transform, info, created_ms, data) "
          "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)")
      .BindInt64(1, record.map_id)
      .BindText(2, record.name)
      .BindText(3, record.kind)
      .BindText(4, record.format)
      .BindDouble(5, record.scale_to_m)
      .BindText(6, record.transform_json)
      .BindText(7, record.info_json)
      .BindInt64(8, now)
      .BindBlob(9, data)
      .Run();
  InitialGuessRecord stored = record;
  stored.id = sqlite3_last_insert_rowid(impl_->db.handle());
  stored.created_ms = now;
  stored.data_bytes = data.size();
  transaction.Commit();
  return stored;
}

std::vector<InitialGuessRecord> Store::ListInitialGuesses(int64_t map_id) {
  std::lock_guard lock(impl_->mutex);
  Transaction transaction(impl_->db, TransactionMode::kDeferred);
  (void)impl_->HeadLocked(map_id);
  auto statement =
      impl_->db.Prepare("SELECT " + std::string(kGuessColumns) + " FROM initial_guesses WHERE map_id = ? ORDER BY id");
  statement.BindInt64(1, map_id);
  std::vector<InitialGuessRecord> out;
  while (statement.Step()) out.push_back(ReadGuess(statement));
  return out;
}

InitialGuessRecord Store::GetInitialGuess(int64_t map_id, int64_t id) {
  std::lock_guard lock(impl_->mutex);
  Transaction transaction(impl_->db, TransactionMode::kDeferred);
  (void)impl_->HeadLocked(map_id);
  auto statement = impl_->db.Prepare("SELECT " + std::string(kGuessColumns) +
                                     " FROM initial_guesses WHERE map_id = ? AND id = ?");
  statement.BindInt64(1, map_id).BindInt64(2, id);
  if (!statement.Step()) ThrowGuessNotFound(map_id, id);
  return ReadGuess(statement);
}

std::string Store::LoadInitialGuessFile(int64_t map_id, int64_t id) {
  std::string data;
  {
    std::lock_guard lock(impl_->mutex);
    Transaction transaction(impl_->db, TransactionMode::kDeferred);
    (void)impl_->HeadLocked(map_id);
    auto statement = impl_->db.Prepare("SELECT data FROM initial_guesses WHERE map_id = ? AND id = ?");
    statement.BindInt64(1, map_id).BindInt64(2, id);
    if (!statement.Step()) ThrowGuessNotFound(map_id, id);
    data = statement.ColumnBlob(0);
  }
  return Decompress(data);
}

InitialGuessRecord Store::UpdateInitialGuessPlacement(int64_t map_id, int64_t id, const std::string& transform_json,
                                                      const std::string& info_json) {
  {
    std::lock_guard lock(impl_->mutex);
    Transaction transaction(impl_->db, TransactionMode::kImmediate);
    (void)impl_->HeadLocked(map_id);
    auto update = impl_->db.Prepare("UPDATE initial_guesses SET transform = ?, info = ? WHERE map_id = ? AND id = ?");
    update.BindText(1, transform_json).BindText(2, info_json).BindInt64(3, map_id).BindInt64(4, id).Run();
    if (sqlite3_changes(impl_->db.handle()) == 0) ThrowGuessNotFound(map_id, id);
    transaction.Commit();
  }
  return GetInitialGuess(map_id, id);
}

void Store::DeleteInitialGuess(int64_t map_id, int64_t id) {
  std::lock_guard lock(impl_->mutex);
  Transaction transaction(impl_->db, TransactionMode::kImmediate);
  (void)impl_->HeadLocked(map_id);
  impl_->db.Prepare("DELETE FROM initial_guesses WHERE map_id = ? AND id = ?").BindInt64(1, map_id).BindInt64(2, id).Run();
  if (sqlite3_changes(impl_->db.handle()) == 0) ThrowGuessNotFound(map_id, id);
  transaction.Commit();
}

int Store::SchemaVersion() {
  std::lock_guard lock(impl_->mutex);
  return ReadSchemaVersion(impl_->db);
}

// Issue 9, tokens (H4): the token methods live in tokens.cpp and reach the connection only here.
void Store::RunLocked(bool write, const std::function<void(sqlite::Connection&)>& f) {
  std::lock_guard lock(impl_->mutex);
  Transaction transaction(impl_->db, write ? TransactionMode::kImmediate : TransactionMode::kDeferred);
  f(impl_->db);
  transaction.Commit();
}

}  // namespace mapfuse::storage
