// Private: the live maps of the server. Owns one SharedMap per stored map, serialises writes per map,
// commits every change to the store before it is published (a version is acknowledged only once
// durable), and materialises past versions from snapshots and diffs.
//
// Start: the stored maps are restored by one loader thread of their own while the server already
// serves (docs/operations.md). A map is then in one of three states: ready (in `maps_`), loading
// (in `queue_`, or `loading_id_` while it is being built) or unavailable (in `quarantined_`); a map
// moves from loading to one of the others exactly once. The loader takes the queue in id order; a
// request for a queued map moves it to the front.
#pragma once

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <deque>
#include <functional>
#include <list>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <shared_mutex>
#include <string>
#include <thread>
#include <vector>

#include "mapfuse/api/api.h"
#include "mapfuse/core/change_set.h"
#include "mapfuse/core/error.h"
#include "mapfuse/core/occupancy_map.h"
#include "mapfuse/core/shared_map.h"
#include "mapfuse/storage/store.h"
#include "version_feed.h"

namespace mapfuse::api {

/// When a version carries a snapshot is the store's policy (storage::StoreOptions::snapshots).
struct MapServiceOptions {
  size_t materialized_cache_entries = 4;  ///< past versions kept in memory
  /// A change that would leave a map with more leaves is refused (422 "map_too_large") and rolled
  /// back. 50 M leaves is about 2 x 2.4 GB of octree in memory (the two copies of SharedMap).
  uint64_t max_map_leaves = 50'000'000;
  /// When the stored maps are restored: in the constructor, or by StartLoading()'s thread.
  MapLoading loading = MapLoading::kInBackground;
  /// Test hook (`mapfused --load-gate-file`): before it restores its k-th map (k from 0) the
  /// background loader waits until this file holds a number greater than k. Empty: no gate.
  std::string load_gate_file;
};

/// Where a map stands in the server's memory.
enum class MapState {
  kUnknown,      ///< no such map (or deleted)
  kReady,        ///< restored (or created since start): served
  kLoading,      ///< stored, not restored yet: 503 map_loading
  kUnavailable,  ///< failed to restore (quarantined): 503 map_unavailable
};

/// How far the restore of the stored maps has come.
struct LoadProgress {
  uint64_t ready = 0;        ///< maps served, those created since start included
  uint64_t loading = 0;      ///< maps not restored yet, the one being restored included
  uint64_t unavailable = 0;  ///< maps that failed to restore
  /// The map being restored now, else the next one to be; 0 once nothing is left to restore.
  int64_t current = 0;
  double elapsed_s = 0;  ///< since the restore began, up to its end (0 before it began)
  [[nodiscard]] bool done() const { return loading == 0; }
  [[nodiscard]] uint64_t total() const { return ready + loading + unavailable; }
};

/// Why a stored map could not be loaded: it is quarantined (listed, deletable, otherwise 503).
struct LoadFailure {
  std::string code;     ///< stable reason, e.g. "storage_error"
  std::string message;  ///< for clients (no paths or SQLite internals)
};

/// Thread safe: every method may be called from any thread.
class MapService {
 public:
  /// Lists the stored maps. With MapLoading::kBeforeServing restores each at its latest version
  /// (snapshot + diffs) before it returns; with kInBackground they are queued for StartLoading().
  /// A map that fails to load (a corrupt change set, a bad snapshot) is quarantined and logged, the
  /// others serve. Throws only if the list of maps cannot be read.
  MapService(storage::Store& store, MapServiceOptions options);
  /// Stops the loader (after the map it is building, or at its next change set) and joins it.
  ~MapService();
  MapService(const MapService&) = delete;
  MapService& operator=(const MapService&) = delete;

  /// Starts the loader thread that restores the queued maps one by one (no-op when nothing is
  /// queued or it runs already). The server calls it once it listens. Any thread.
  void StartLoading();
  /// Makes the loader stop soon (SIGTERM); maps it has not restored stay loading. Any thread.
  void StopLoading();
  /// Counts of the maps in each state, now. Any thread; never touches the store.
  [[nodiscard]] LoadProgress Progress();

  /// The state of a map now. Any thread; never touches the store.
  [[nodiscard]] MapState StateOf(int64_t id);
  /// The load failure of a quarantined map; nullopt for a live, loading or unknown map.
  [[nodiscard]] std::optional<LoadFailure> FailureOf(int64_t id);
  /// Throws kUnavailable "map_unavailable" if the map is quarantined, kUnavailable "map_loading"
  /// if it is not restored yet (and moves it to the front of the loader's queue); nothing
  /// otherwise (unknown maps are the caller's 404).
  void ThrowIfUnavailable(int64_t id);

  storage::MapRecord Create(const std::string& name, double resolution_m, const core::SensorModel& model);
  [[nodiscard]] std::vector<storage::MapRecord> List();
  /// Throws kNotFound "map_not_found".
  [[nodiscard]] storage::MapRecord Get(int64_t id);
  storage::MapRecord Rename(int64_t id, const std::string& name);
  /// Deletes a map in any state. One not restored yet is taken off the loader's queue; if it is
  /// being restored at that moment, this waits for that restore to end (one map's load).
  void Delete(int64_t id);

  struct CommitResult {
    uint64_t version = 0;
    uint64_t changed_leaves = 0;
    bool created_version = false;
  };
  /// Runs `mutate` on the map's writable copy; if it changed anything, commits a new version with
  /// `source_json` and publishes it. `mutate` must validate before it modifies (throw first).
  /// A change that would take the map over max_map_leaves throws kUnprocessable "map_too_large"
  /// and is rolled back: nothing is published or stored.
  /// `measurements` (filled by `mutate`, read after it returns) go to the map's measurement log with
  /// the version, or with the current version if nothing changed. `source_json` is read after
  /// `mutate` returns, so `mutate` may complete it.
  CommitResult Modify(int64_t id, const std::string& source_json,
                      const std::function<core::ChangeSet(core::OccupancyMap&)>& mutate,
                      const std::vector<core::RecordedScan>* measurements = nullptr,
                      const std::vector<storage::NodePose>* pose_updates = nullptr);

  /// Counts the commits (Modify with pose_updates) that changed this map's stored node poses, with
  /// or without a new version: a merge built before a change of it must be rebuilt. Lock-free (a
  /// `mutate` may call it). Throws like Find.
  [[nodiscard]] uint64_t PoseEpoch(int64_t id);

  /// A private copy of the map at `version` (re-fusion builds on it). Throws like Read.
  [[nodiscard]] core::OccupancyMap BuildAt(int64_t id, uint64_t version);

  /// Runs f(map, version) at `version` (latest if nullopt). Latest never waits for writers; a past
  /// version is materialised (and cached). Throws kNotFound "version_not_found".
  template <class F>
  decltype(auto) Read(int64_t id, std::optional<uint64_t> version, F&& f) {
    auto live = Find(id);
    if (!version || *version == live->shared->version()) {
      return live->shared->Read([&](const core::OccupancyMap& map, uint64_t v) -> decltype(auto) {
        if (version && v != *version) {
          // A write published between the two reads of the version: serve the requested one.
          return Materialized(*live, *version, f);
        }
        return f(map, v);
      });
    }
    return Materialized(*live, *version, f);
  }

  /// The change set from version `from` to version `to` (either order): from the empty map to the
  /// latest, the published copy's snapshot; otherwise the store's planned composition
  /// (Store::LoadDiff), whose cost the snapshot policy bounds however far apart the two are.
  [[nodiscard]] core::ChangeSet Diff(int64_t id, uint64_t from, uint64_t to);

  /// The latest published version (no store access). Throws kNotFound.
  [[nodiscard]] uint64_t LatestVersion(int64_t id) { return Find(id)->shared->version(); }

  /// Map statistics at the latest version.
  struct Stats {
    uint64_t leaves = 0;
    uint64_t nodes = 0;
    uint64_t memory_bytes = 0;
    uint64_t version = 0;  ///< published version
  };
  [[nodiscard]] Stats StatsOf(int64_t id);

  [[nodiscard]] storage::Store& store() { return store_; }
  /// Events of every map: Modify publishes each new version here, Delete ends the map's feed.
  [[nodiscard]] VersionFeed& feed() { return feed_; }

 private:
  struct LiveMap {
    int64_t id = 0;
    double resolution_m = 0;
    core::SensorModel sensor_model;
    std::unique_ptr<core::SharedMap> shared;
    std::mutex commit_mutex;  ///< serialises Modify on this map
    uint64_t leaves = 0;      ///< of the published version; guarded by commit_mutex
    std::atomic<uint64_t> pose_epoch{0};  ///< commits that changed stored node poses (re-fusion)
  };

  std::shared_ptr<LiveMap> Find(int64_t id);
  std::shared_ptr<const core::OccupancyMap> Materialize(LiveMap& live, uint64_t version);
  /// `stop` (the loader's) is checked between the snapshot and each change set: LoadCancelled.
  core::OccupancyMap Build(int64_t id, double resolution_m, const core::SensorModel& model, uint64_t version,
                           const std::atomic<bool>* stop = nullptr);
  /// Restores one map into maps_ or quarantined_. Throws LoadCancelled when `stop` is set.
  void Restore(const storage::MapRecord& record, const std::atomic<bool>* stop);
  /// The loader: restores the queue's maps one by one until it is empty or stop_ is set.
  void LoadQueued(bool use_gate);
  /// The test hook: waits until load_gate_file holds a number > k. False when stopped meanwhile.
  bool WaitAtGate(uint64_t k);
  /// Caller holds maps_mutex_ (either way): whether the map is queued or being restored.
  [[nodiscard]] bool IsLoadingLocked(int64_t id) const;
  /// Moves a queued map to the front of the queue and throws kUnavailable "map_loading".
  [[noreturn]] void ThrowLoading(int64_t id);

  template <class F>
  decltype(auto) Materialized(LiveMap& live, uint64_t version, F& f) {
    auto map = Materialize(live, version);
    return f(static_cast<const core::OccupancyMap&>(*map), version);
  }

  storage::Store& store_;
  MapServiceOptions options_;
  std::shared_mutex maps_mutex_;
  std::map<int64_t, std::shared_ptr<LiveMap>> maps_;  ///< guarded by maps_mutex_
  std::map<int64_t, LoadFailure> quarantined_;        ///< guarded by maps_mutex_
  std::deque<storage::MapRecord> queue_;              ///< maps to restore; guarded by maps_mutex_
  int64_t loading_id_ = 0;                            ///< being restored now; guarded by maps_mutex_
  /// When the restore began and ended (unset before / while it runs); guarded by maps_mutex_.
  std::optional<std::chrono::steady_clock::time_point> load_began_, load_ended_;
  /// Held by the loader from taking a map off the queue until it is installed; Delete takes it
  /// so that it never deletes a map whose restore is half-way.
  std::mutex load_mutex_;
  std::atomic<bool> stop_loading_{false};
  std::mutex stop_mutex_;
  std::condition_variable stop_cv_;  ///< wakes the gate's wait on StopLoading()
  std::thread loader_;
  VersionFeed feed_;
  std::mutex cache_mutex_;
  std::list<std::pair<std::pair<int64_t, uint64_t>, std::shared_ptr<const core::OccupancyMap>>> cache_;
};

}  // namespace mapfuse::api
