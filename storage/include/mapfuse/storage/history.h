// The shape of a map's stored history: when a version carries a full snapshot, and how a diff or a
// past version is composed from snapshots and change sets (docs/architecture.md, "Versions, diffs
// and snapshots"). Pure value types and functions; the Store applies them.
#pragma once

#include <cstdint>

namespace mapfuse::storage {

/// When a committed version also stores a snapshot. The work of rebuilding a version from the
/// newest snapshot before it is measured in leaves: the leaves of each change set after the
/// snapshot, plus `version_cost_leaves` per change set for what reading one costs whatever its size
/// (its row, its zstd frame). A snapshot is due once that work reaches `history_ratio` times the
/// leaves of the map: every version then costs at most (1 + 2 * history_ratio) times the reading of
/// a snapshot of itself, and the snapshots together hold at most 1 / history_ratio times the
/// leaves of the change sets (plus version_cost_leaves per version): bounded by the history, not a
/// multiple of the map per N versions.
struct SnapshotPolicy {
  /// Rebuild work since the last snapshot, relative to the map's leaves, that makes a snapshot
  /// due. 0 turns the rule off.
  double history_ratio = 0.5;
  /// The fixed cost of one stored change set, in leaves (measured: bench/history_bench).
  uint64_t version_cost_leaves = 64;
  /// Also a snapshot once this many leaves changed since the last one, whatever the map's size
  /// (the only rule before schema 5, then 2 000 000). 0 turns the rule off.
  uint64_t every_changed_leaves = 0;
};

/// The stored history after a map's newest snapshot (version 0, the empty map, if it has none).
struct HistorySinceSnapshot {
  uint64_t snapshot_version = 0;
  uint64_t versions = 0;        ///< change sets stored after the snapshot
  uint64_t changed_leaves = 0;  ///< their summed sizes
};

/// Whether the version about to be committed, changing `changed_leaves` and leaving the map with
/// `map_leaves` leaves, should carry a snapshot, given the history since the last one.
[[nodiscard]] bool SnapshotDue(const SnapshotPolicy& policy, const HistorySinceSnapshot& since,
                               uint64_t changed_leaves, uint64_t map_leaves);

/// How the change from version `from` to version `to` is composed. Three legs, each possibly
/// empty: along the stored change sets from `from` to `via_from` (by their inverses when going
/// back); if via_from != via_to, from the state at `via_from` to the state at `via_to`, both
/// snapshots (or version 0, the empty map) compared leaf by leaf; then along change sets to `to`.
/// The plain chain of every change set between the two is via_from == via_to == from.
struct HistoryPlan {
  uint64_t from = 0;
  uint64_t to = 0;
  uint64_t via_from = 0;
  uint64_t via_to = 0;
  uint64_t change_sets = 0;      ///< stored change sets read
  uint64_t snapshot_leaves = 0;  ///< leaves of the snapshots read
  uint64_t cost_leaves = 0;      ///< the estimate the plan was chosen by (leaves, fixed costs included)
  /// True when the history index was incomplete (a damaged database) and the plain chain was taken.
  bool fallback = false;
};

}  // namespace mapfuse::storage
