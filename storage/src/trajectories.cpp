// Sessions and trajectories (schema 4, docs/refusion.md): the stored rows of streaming sessions and
// their nodes' poses. Measurements hang from nodes; store.cpp writes both with each version.
#include <algorithm>
#include <chrono>
#include <memory>
#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "mapfuse/core/error.h"
#include "mapfuse/storage/store.h"
#include "node_pose.h"
#include "sqlite.h"

namespace mapfuse::storage {
namespace {

int64_t ToSql(uint64_t value) {
  if (value > static_cast<uint64_t>(INT64_MAX)) {
    throw core::Error(core::ErrorCode::kInvalidArgument, "invalid_field", "value out of range");
  }
  return static_cast<int64_t>(value);
}

constexpr char kSessionColumns[] =
    "s.id, s.robot, s.pose_source, s.started_ms, s.ended_ms, "
    "(SELECT COUNT(*) FROM trajectory_nodes n WHERE n.map_id = s.map_id AND n.session = s.id), s.frozen_ms";

SessionRecord ReadSession(const sqlite::Statement& statement) {
  SessionRecord s;
  s.id = statement.ColumnText(0);
  s.robot = statement.ColumnText(1);
  s.pose_source = statement.ColumnText(2);
  s.started_ms = statement.ColumnInt64(3);
  if (!statement.ColumnIsNull(4)) s.ended_ms = statement.ColumnInt64(4);
  s.nodes = static_cast<uint64_t>(statement.ColumnInt64(5));
  if (!statement.ColumnIsNull(6)) s.frozen_ms = statement.ColumnInt64(6);
  return s;
}

void CheckMap(sqlite::Connection& db, int64_t map_id) {
  auto statement = db.Prepare("SELECT 1 FROM maps WHERE id = ?");
  statement.BindInt64(1, map_id);
  if (!statement.Step()) {
    throw core::Error(core::ErrorCode::kNotFound, "map_not_found", "map " + std::to_string(map_id) + " not found");
  }
}

NodePose ReadNode(const sqlite::Statement& statement, const std::string& session, int first) {
  NodePose node;
  node.session = session;
  node.node = static_cast<uint64_t>(statement.ColumnInt64(first));
  node.stamp_ns = statement.ColumnInt64(first + 1);
  node.T_map_base = DecodeNodePose(statement.ColumnBlob(first + 2));
  return node;
}

}  // namespace

void Store::EndOpenSessions(int64_t ended_ms) {
  RunLocked(true, [&](sqlite::Connection& db) {
    db.Prepare("UPDATE stream_sessions SET ended_ms = ? WHERE ended_ms IS NULL").BindInt64(1, ended_ms).Run();
  });
}

void Store::SaveSession(int64_t map_id, const SessionRecord& session) {
  RunLocked(true, [&](sqlite::Connection& db) {
    CheckMap(db, map_id);
    auto statement = db.Prepare(
        "INSERT INTO stream_sessions (map_id, id, robot, pose_source, started_ms, ended_ms) VALUES (?, ?, ?, ?, ?, ?) "
        "ON CONFLICT (map_id, id) DO UPDATE SET robot = excluded.robot, pose_source = excluded.pose_source, "
        "ended_ms = excluded.ended_ms");
    statement.BindInt64(1, map_id)
        .BindText(2, session.id)
        .BindText(3, session.robot)
        .BindText(4, session.pose_source)
        .BindInt64(5, session.started_ms);
    if (session.ended_ms) statement.BindInt64(6, *session.ended_ms);
    statement.Run();
  });
}

std::vector<SessionRecord> Store::ListSessions(int64_t map_id, const std::string& after_id, size_t limit) {
  std::vector<SessionRecord> out;
  RunLocked(false, [&](sqlite::Connection& db) {
    CheckMap(db, map_id);
    std::string sql = std::string("SELECT ") + kSessionColumns + " FROM stream_sessions s WHERE s.map_id = ?1 ";
    if (!after_id.empty()) {
      sql +=
          "AND (s.started_ms, s.id) > (SELECT started_ms, id FROM stream_sessions WHERE map_id = ?1 AND id = ?2) ";
    }
    sql += "ORDER BY s.started_ms, s.id LIMIT ?3";
    auto statement = db.Prepare(sql);
    statement.BindInt64(1, map_id);
    if (!after_id.empty()) statement.BindText(2, after_id);
    statement.BindInt64(3, static_cast<int64_t>(std::min<size_t>(limit, INT64_MAX)));
    while (statement.Step()) out.push_back(ReadSession(statement));
  });
  return out;
}

void Store::SaveSessionGrid(int64_t map_id, const std::string& session, const core::Grid2d& grid, uint64_t scans) {
  if (static_cast<uint64_t>(grid.width) * grid.height != grid.cells.size() || grid.cells.size() > kMaxStoredGridCells) {
    throw core::Error(core::ErrorCode::kInvalidArgument, "invalid_grid", "a grid's cells must be width x height, at most 64 M");
  }
  const std::string cells = Compress(std::string(reinterpret_cast<const char*>(grid.cells.data()), grid.cells.size()));
  const int64_t now =
      std::chrono::duration_cast<std::chrono::milliseconds>(std::chrono::system_clock::now().time_since_epoch()).count();
  RunLocked(true, [&](sqlite::Connection& db) {
    CheckMap(db, map_id);
    auto exists = db.Prepare("SELECT 1 FROM stream_sessions WHERE map_id = ? AND id = ?");
    exists.BindInt64(1, map_id).BindText(2, session);
    if (!exists.Step()) {
      throw core::Error(core::ErrorCode::kNotFound, "session_not_found",
                        "map " + std::to_string(map_id) + " has no session " + session);
    }
    auto statement = db.Prepare(
        "INSERT OR REPLACE INTO session_grids (map_id, session, width, height, resolution_m, origin_x_m, origin_y_m, "
        "scans, saved_ms, cells) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)");
    statement.BindInt64(1, map_id)
        .BindText(2, session)
        .BindInt64(3, grid.width)
        .BindInt64(4, grid.height)
        .BindDouble(5, grid.resolution_m)
        .BindDouble(6, grid.origin_m.x())
        .BindDouble(7, grid.origin_m.y())
        .BindInt64(8, static_cast<int64_t>(scans))
        .BindInt64(9, now)
        .BindBlob(10, cells);
    statement.Run();
  });
}

std::optional<StoredGrid> Store::LoadSessionGrid(int64_t map_id, const std::string& session) {
  std::optional<StoredGrid> out;
  RunLocked(false, [&](sqlite::Connection& db) {
    auto statement = db.Prepare(
        "SELECT width, height, resolution_m, origin_x_m, origin_y_m, scans, saved_ms, cells FROM session_grids "
        "WHERE map_id = ? AND session = ?");
    statement.BindInt64(1, map_id).BindText(2, session);
    if (!statement.Step()) return;
    const int64_t width = statement.ColumnInt64(0), height = statement.ColumnInt64(1);
    auto corrupt = [&](const std::string& why) {
      return core::Error(core::ErrorCode::kStorage, "storage_corrupt",
                         "the stored grid of session " + session + " of map " + std::to_string(map_id) + " " + why);
    };
    if (width < 0 || height < 0 || static_cast<uint64_t>(width) * static_cast<uint64_t>(height) > kMaxStoredGridCells) {
      throw corrupt("has an impossible size");
    }
    const uint64_t cells = static_cast<uint64_t>(width) * static_cast<uint64_t>(height);
    const std::string raw = Decompress(statement.ColumnBlob(7), cells);
    if (raw.size() != cells) throw corrupt("does not hold width x height cells");
    StoredGrid g;
    g.grid.width = static_cast<uint32_t>(width);
    g.grid.height = static_cast<uint32_t>(height);
    g.grid.resolution_m = statement.ColumnDouble(2);
    g.grid.origin_m = Eigen::Vector2d(statement.ColumnDouble(3), statement.ColumnDouble(4));
    g.grid.cells.assign(reinterpret_cast<const int8_t*>(raw.data()), reinterpret_cast<const int8_t*>(raw.data()) + raw.size());
    for (const int8_t c : g.grid.cells) {
      if (c < -1 || c > 100) throw corrupt("holds a value outside -1..100");
    }
    g.scans = static_cast<uint64_t>(statement.ColumnInt64(5));
    g.saved_ms = statement.ColumnInt64(6);
    out = std::move(g);
  });
  return out;
}

SessionRecord Store::GetSession(int64_t map_id, const std::string& id) {
  SessionRecord out;
  RunLocked(false, [&](sqlite::Connection& db) {
    CheckMap(db, map_id);
    auto statement =
        db.Prepare(std::string("SELECT ") + kSessionColumns + " FROM stream_sessions s WHERE s.map_id = ? AND s.id = ?");
    statement.BindInt64(1, map_id).BindText(2, id);
    if (!statement.Step()) {
      throw core::Error(core::ErrorCode::kNotFound, "session_not_found",
                        "map " + std::to_string(map_id) + " has no session " + id);
    }
    out = ReadSession(statement);
  });
  return out;
}

std::vector<NodePose> Store::LoadTrajectory(int64_t map_id, const std::string& session, int64_t after_node,
                                            size_t limit) {
  std::vector<NodePose> out;
  RunLocked(false, [&](sqlite::Connection& db) {
    auto statement = db.Prepare(
        "SELECT node, stamp_ns, pose FROM trajectory_nodes "
        "WHERE map_id = ? AND session = ? AND node > ? ORDER BY node LIMIT ?");
    statement.BindInt64(1, map_id)
        .BindText(2, session)
        .BindInt64(3, after_node)
        .BindInt64(4, static_cast<int64_t>(std::min<size_t>(limit, INT64_MAX)));
    while (statement.Step()) out.push_back(ReadNode(statement, session, 0));
  });
  return out;
}

std::vector<NodePose> Store::FindNodes(int64_t map_id, const std::vector<NodePose>& nodes) {
  std::vector<NodePose> out;
  out.reserve(nodes.size());
  RunLocked(false, [&](sqlite::Connection& db) {
    for (const NodePose& wanted : nodes) {
      auto statement = db.Prepare(
          "SELECT node, stamp_ns, pose FROM trajectory_nodes "
          "WHERE map_id = ? AND session = ? AND node = ?");
      statement.BindInt64(1, map_id).BindText(2, wanted.session).BindInt64(3, ToSql(wanted.node));
      if (!statement.Step()) {
        throw core::Error(core::ErrorCode::kNotFound, "node_not_found",
                          "session " + wanted.session + " has no node " + std::to_string(wanted.node));
      }
      out.push_back(ReadNode(statement, wanted.session, 0));
    }
  });
  return out;
}

std::optional<uint64_t> Store::EarliestVersionOfNodes(int64_t map_id, const std::vector<NodePose>& nodes) {
  std::optional<uint64_t> earliest;
  RunLocked(false, [&](sqlite::Connection& db) {
    for (const NodePose& n : nodes) {
      auto statement =
          db.Prepare("SELECT MIN(version) FROM measurements WHERE map_id = ? AND session = ? AND node = ?");
      statement.BindInt64(1, map_id).BindText(2, n.session).BindInt64(3, ToSql(n.node));
      if (statement.Step() && !statement.ColumnIsNull(0)) {
        const auto v = static_cast<uint64_t>(statement.ColumnInt64(0));
        earliest = earliest ? std::min(*earliest, v) : v;
      }
    }
  });
  return earliest;
}

FreezeResult Store::FreezeSession(int64_t map_id, const std::string& session) {
  RunLocked(true, [&](sqlite::Connection& db) {
    CheckMap(db, map_id);
    db.Prepare("UPDATE stream_sessions SET frozen_ms = COALESCE(frozen_ms, ?) WHERE map_id = ? AND id = ?")
        .BindInt64(1, std::chrono::duration_cast<std::chrono::milliseconds>(
                          std::chrono::system_clock::now().time_since_epoch())
                          .count())
        .BindInt64(2, map_id)
        .BindText(3, session)
        .Run();
    if (db.Changes() == 0) {
      throw core::Error(core::ErrorCode::kNotFound, "session_not_found",
                        "map " + std::to_string(map_id) + " has no session " + session);
    }
  });
  return CompactRecords(map_id, session, UINT64_MAX);
}

FreezeResult Store::CompactRecords(int64_t map_id, const std::string& session, uint64_t last_node) {
  double resolution_m = 0;
  RunLocked(false, [&](sqlite::Connection& db) {
    auto map = db.Prepare("SELECT resolution_m FROM maps WHERE id = ?");
    map.BindInt64(1, map_id);
    if (!map.Step()) {
      throw core::Error(core::ErrorCode::kNotFound, "map_not_found", "map " + std::to_string(map_id) + " not found");
    }
    resolution_m = map.ColumnDouble(0);
  });
  const int64_t up_to = static_cast<int64_t>(std::min<uint64_t>(last_node, INT64_MAX));
  core::OccupancyMap::Options options;
  options.resolution_m = resolution_m;
  const core::OccupancyMap resolver(options);  // key arithmetic at the map's resolution only
  FreezeResult result;
  for (;;) {
    struct Row {
      int64_t seq;
      std::string data;
      NodePose node;
    };
    std::vector<Row> rows;
    RunLocked(false, [&](sqlite::Connection& db) {
      auto statement = db.Prepare(
          "SELECT m.seq, m.data, m.node, n.stamp_ns, n.pose FROM measurements m JOIN trajectory_nodes n "
          "  ON n.map_id = m.map_id AND n.session = m.session AND n.node = m.node "
          "WHERE m.map_id = ? AND m.session = ? AND m.node <= ? ORDER BY m.seq LIMIT 256");
      statement.BindInt64(1, map_id).BindText(2, session).BindInt64(3, up_to);
      while (statement.Step()) {
        Row row{statement.ColumnInt64(0), statement.ColumnBlob(1), {}};
        row.node.session = session;
        row.node.node = static_cast<uint64_t>(statement.ColumnInt64(2));
        row.node.stamp_ns = statement.ColumnInt64(3);
        row.node.T_map_base = DecodeNodePose(statement.ColumnBlob(4));
        rows.push_back(std::move(row));
      }
    });
    if (rows.empty()) return result;
    // Converted outside the lock; written back in one transaction per chunk.
    std::vector<std::pair<int64_t, std::pair<std::string, uint64_t>>> converted;
    for (const Row& row : rows) {
      core::RecordedScan scan;
      const std::string raw = Decompress(row.data);
      if (core::IsRelativeScan(raw)) {
        scan.relative = std::make_shared<const core::RelativeScan>(core::DecodeRelativeScan(raw));
        scan.node = row.node;
        scan = resolver.Resolve(scan);
        scan.node.reset();
      } else {
        scan = core::DecodeRecordedScan(raw);
      }
      std::string data = Compress(core::EncodeRecordedScan(scan));
      result.bytes_before += row.data.size();
      result.bytes_after += data.size();
      converted.push_back({row.seq, {std::move(data), scan.endpoints.size()}});
    }
    RunLocked(true, [&](sqlite::Connection& db) {
      for (const auto& [seq, blob] : converted) {
        db.Prepare(
              "UPDATE measurements SET data = ?, endpoints = ?, session = NULL, node = NULL WHERE map_id = ? AND seq = ?")
            .BindBlob(1, blob.first)
            .BindInt64(2, ToSql(blob.second))
            .BindInt64(3, map_id)
            .BindInt64(4, seq)
            .Run();
      }
    });
    result.records += converted.size();
  }
}

std::vector<std::tuple<int64_t, std::string, uint64_t>> Store::RecordsToCompact() {
  std::vector<std::tuple<int64_t, std::string, uint64_t>> out;
  RunLocked(false, [&](sqlite::Connection& db) {
    // Per session: its newest node minus keep_last_frames, if some record at or below it is still
    // relative.
    auto statement = db.Prepare(
        "SELECT s.map_id, s.id, (SELECT MAX(node) FROM trajectory_nodes n WHERE n.map_id = s.map_id AND n.session = s.id) "
        "  - r.keep_last_frames AS last "
        "FROM stream_sessions s JOIN map_retention r ON r.map_id = s.map_id "
        "WHERE r.keep_last_frames IS NOT NULL AND s.frozen_ms IS NULL AND last >= 0 AND EXISTS "
        "  (SELECT 1 FROM measurements m WHERE m.map_id = s.map_id AND m.session = s.id AND m.node <= last) "
        "LIMIT 64");
    while (statement.Step()) {
      out.emplace_back(statement.ColumnInt64(0), statement.ColumnText(1), static_cast<uint64_t>(statement.ColumnInt64(2)));
    }
  });
  return out;
}

std::vector<NodePose> Store::NodesWithoutRecords(int64_t map_id, const std::vector<NodePose>& nodes) {
  std::vector<NodePose> out;
  RunLocked(false, [&](sqlite::Connection& db) {
    for (const NodePose& n : nodes) {
      auto statement = db.Prepare("SELECT 1 FROM measurements WHERE map_id = ? AND session = ? AND node = ? LIMIT 1");
      statement.BindInt64(1, map_id).BindText(2, n.session).BindInt64(3, ToSql(n.node));
      if (!statement.Step()) out.push_back(n);
    }
  });
  return out;
}

void Store::SetRetention(int64_t map_id, const RetentionPolicy& policy) {
  RunLocked(true, [&](sqlite::Connection& db) {
    CheckMap(db, map_id);
    auto statement = db.Prepare(
        "INSERT OR REPLACE INTO map_retention (map_id, freeze_ended_after_s, keep_last_frames) VALUES (?, ?, ?)");
    statement.BindInt64(1, map_id);
    if (policy.freeze_ended_after_s) statement.BindInt64(2, *policy.freeze_ended_after_s);
    if (policy.keep_last_frames) statement.BindInt64(3, *policy.keep_last_frames);
    statement.Run();
  });
}

RetentionPolicy Store::GetRetention(int64_t map_id) {
  RetentionPolicy policy;
  RunLocked(false, [&](sqlite::Connection& db) {
    CheckMap(db, map_id);
    auto statement = db.Prepare("SELECT freeze_ended_after_s, keep_last_frames FROM map_retention WHERE map_id = ?");
    statement.BindInt64(1, map_id);
    if (statement.Step()) {
      if (!statement.ColumnIsNull(0)) policy.freeze_ended_after_s = statement.ColumnInt64(0);
      if (!statement.ColumnIsNull(1)) policy.keep_last_frames = statement.ColumnInt64(1);
    }
  });
  return policy;
}

std::vector<std::pair<int64_t, std::string>> Store::SessionsToFreeze(int64_t now_ms) {
  std::vector<std::pair<int64_t, std::string>> out;
  RunLocked(false, [&](sqlite::Connection& db) {
    auto statement = db.Prepare(
        "SELECT s.map_id, s.id FROM stream_sessions s LEFT JOIN map_retention r ON r.map_id = s.map_id "
        "WHERE (s.frozen_ms IS NULL AND s.ended_ms IS NOT NULL AND r.freeze_ended_after_s IS NOT NULL "
        "       AND s.ended_ms + 1000 * r.freeze_ended_after_s <= ?) "
        "   OR (s.frozen_ms IS NOT NULL AND EXISTS (SELECT 1 FROM measurements m "
        "       WHERE m.map_id = s.map_id AND m.session = s.id)) "
        "ORDER BY s.map_id, s.ended_ms LIMIT 64");
    statement.BindInt64(1, now_ms);
    while (statement.Step()) out.emplace_back(statement.ColumnInt64(0), statement.ColumnText(1));
  });
  return out;
}

uint64_t Store::MapBytes(int64_t map_id) {
  uint64_t bytes = 0;
  RunLocked(false, [&](sqlite::Connection& db) {
    CheckMap(db, map_id);
    auto statement = db.Prepare(
        "SELECT (SELECT COALESCE(SUM(length(diff)), 0) FROM versions WHERE map_id = ?1) + "
        "(SELECT COALESCE(SUM(length(data)), 0) FROM snapshots WHERE map_id = ?1) + "
        "(SELECT COALESCE(SUM(length(data)), 0) FROM measurements WHERE map_id = ?1) + "
        "(SELECT COALESCE(SUM(length(data)), 0) FROM initial_guesses WHERE map_id = ?1) + "
        "(SELECT COUNT(*) * 140 FROM trajectory_nodes WHERE map_id = ?1)");
    statement.BindInt64(1, map_id);
    if (statement.Step()) bytes = static_cast<uint64_t>(statement.ColumnInt64(0));
  });
  return bytes;
}

}  // namespace mapfuse::storage
