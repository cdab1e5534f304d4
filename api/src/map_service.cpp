#include "map_service.h"

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <fstream>
#include <new>

namespace mapfuse::api {
namespace {

int64_t NowMs() {
  return std::chrono::duration_cast<std::chrono::milliseconds>(
             std::chrono::system_clock::now().time_since_epoch())
      .count();
}

core::OccupancyMap::Options OptionsOf(double resolution_m, const core::SensorModel& model) {
  core::OccupancyMap::Options o;
  o.resolution_m = resolution_m;
  o.sensor_model = model;
  return o;
}

[[noreturn]] void MapNotFound(int64_t id) {
  throw core::Error(core::ErrorCode::kNotFound, "map_not_found", "map " + std::to_string(id) + " not found");
}

[[noreturn]] void MapUnavailable(int64_t id, const LoadFailure& failure) {
  throw core::Error(core::ErrorCode::kUnavailable, "map_unavailable",
                    "map " + std::to_string(id) + " failed to load and is unavailable (" + failure.code +
                        ": " + failure.message + "); it can only be listed or deleted");
}

}  // namespace

MapService::MapService(storage::Store& store, MapServiceOptions options) : store_(store), options_(options) {
  const std::vector<storage::MapRecord> records = store_.ListMaps();  // by id
  queue_.assign(records.begin(), records.end());
  if (options_.loading == MapLoading::kBeforeServing) LoadQueued(/*use_gate=*/false);
}

MapService::~MapService() {
  StopLoading();
  if (loader_.joinable()) loader_.join();
}

void MapService::StartLoading() {
  std::unique_lock lock(maps_mutex_);
  if (load_began_) return;  // started already, or restored in the constructor
  load_began_ = std::chrono::steady_clock::now();
  if (queue_.empty()) {
    load_ended_ = load_began_;
    return;
  }
  std::fprintf(stderr,
               "mapfused: restoring %zu maps in the background, by id; until restored a map answers 503 "
               "map_loading\n",
               queue_.size());
  loader_ = std::thread([this] {
    try {
      LoadQueued(/*use_gate=*/!options_.load_gate_file.empty());
    } catch (const std::exception& e) {  // a bug: the maps left stay loading, the others serve
      std::fprintf(stderr, "mapfused: the map loader stopped: %s\n", e.what());
    }
  });
}

void MapService::StopLoading() {
  {
    std::lock_guard lock(stop_mutex_);
    stop_loading_ = true;
  }
  stop_cv_.notify_all();
}

namespace {
// Thrown by Build when the loader is told to stop half-way through a map.
struct LoadCancelled {};
}  // namespace

void MapService::LoadQueued(bool use_gate) {
  std::chrono::steady_clock::time_point began;
  {
    std::unique_lock lock(maps_mutex_);
    if (!load_began_) load_began_ = std::chrono::steady_clock::now();
    began = *load_began_;
  }
  size_t restored = 0;
  for (uint64_t k = 0;; ++k) {
    if (use_gate && !WaitAtGate(k)) break;
    std::lock_guard load(load_mutex_);  // Delete waits here for a map half-way restored
    storage::MapRecord queued;
    {
      std::unique_lock lock(maps_mutex_);
      if (stop_loading_ || queue_.empty()) break;
      queued = std::move(queue_.front());
      queue_.pop_front();
      loading_id_ = queued.id;
    }
    try {
      Restore(queued, &stop_loading_);  // installs it and clears loading_id_
    } catch (const LoadCancelled&) {
      std::unique_lock lock(maps_mutex_);
      queue_.push_front(std::move(queued));  // still loading: it was not restored
      loading_id_ = 0;
      break;
    }
    ++restored;
  }
  const auto ended = std::chrono::steady_clock::now();
  std::unique_lock lock(maps_mutex_);
  if (!queue_.empty()) return;  // stopped: the restore did not end
  load_ended_ = ended;
  if (restored > 0) {
    std::fprintf(stderr, "mapfused: restore done: %zu maps in %.3f s (%zu unavailable)\n", restored,
                 std::chrono::duration<double>(ended - began).count(), quarantined_.size());
  }
}

bool MapService::WaitAtGate(uint64_t k) {
  constexpr auto kPoll = std::chrono::milliseconds(10);
  std::unique_lock lock(stop_mutex_);
  for (;;) {
    if (stop_loading_) return false;
    std::ifstream in(options_.load_gate_file);
    uint64_t open_to = 0;
    if (in >> open_to && open_to > k) return true;
    stop_cv_.wait_for(lock, kPoll);
  }
}

void MapService::Restore(const storage::MapRecord& queued, const std::atomic<bool>* stop) {
  // One map at a time, each on its own: whatever one map's stored history holds, the others load.
  std::optional<LoadFailure> failure;
  std::shared_ptr<LiveMap> live;
  storage::MapRecord record = queued;
  try {
    // Read again: the name may have changed since the list was read (the version cannot: a map
    // not restored takes no writes).
    if (auto now = store_.FindMap(queued.id)) record = std::move(*now);
    live = std::make_shared<LiveMap>();
    live->id = record.id;
    live->resolution_m = record.resolution_m;
    live->sensor_model = record.sensor_model;
    core::OccupancyMap map = Build(record.id, record.resolution_m, record.sensor_model, record.version, stop);
    live->leaves = map.NumLeaves();
    live->shared = std::make_unique<core::SharedMap>(std::move(map), record.version);
  } catch (const core::Error& e) {
    std::fprintf(stderr, "mapfused: map %lld ('%s') cannot be loaded and is unavailable: %s (%s; %s)\n",
                 static_cast<long long>(record.id), record.name.c_str(), e.what(), e.reason().c_str(),
                 e.detail().c_str());
    failure = LoadFailure{e.reason(), e.what()};
  } catch (const std::bad_alloc&) {
    std::fprintf(stderr, "mapfused: map %lld ('%s') does not fit in memory and is unavailable\n",
                 static_cast<long long>(record.id), record.name.c_str());
    failure = LoadFailure{"out_of_memory", "the map does not fit in the server's memory"};
  } catch (const LoadCancelled&) {
    throw;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "mapfused: map %lld ('%s') cannot be loaded and is unavailable: %s\n",
                 static_cast<long long>(record.id), record.name.c_str(), e.what());
    failure = LoadFailure{"load_failed", "the map could not be loaded"};
  }
  std::unique_lock lock(maps_mutex_);  // one step from loading to ready or unavailable
  if (failure) {
    quarantined_[record.id] = std::move(*failure);
  } else {
    maps_.emplace(record.id, std::move(live));
  }
  if (loading_id_ == record.id) loading_id_ = 0;
}

LoadProgress MapService::Progress() {
  std::shared_lock lock(maps_mutex_);
  LoadProgress p;
  p.ready = maps_.size();
  p.unavailable = quarantined_.size();
  p.loading = queue_.size() + (loading_id_ != 0 ? 1 : 0);
  p.current = loading_id_ != 0 ? loading_id_ : queue_.empty() ? 0 : queue_.front().id;
  if (load_began_) {
    const auto until = load_ended_ ? *load_ended_ : std::chrono::steady_clock::now();
    p.elapsed_s = std::chrono::duration<double>(until - *load_began_).count();
  }
  return p;
}

bool MapService::IsLoadingLocked(int64_t id) const {
  return id == loading_id_ ||
         std::any_of(queue_.begin(), queue_.end(), [id](const storage::MapRecord& r) { return r.id == id; });
}

MapState MapService::StateOf(int64_t id) {
  std::shared_lock lock(maps_mutex_);
  if (maps_.count(id)) return MapState::kReady;
  if (quarantined_.count(id)) return MapState::kUnavailable;
  if (IsLoadingLocked(id)) return MapState::kLoading;
  return MapState::kUnknown;
}

void MapService::ThrowLoading(int64_t id) {
  {
    // Asked for: restored next (after the map being restored now). Starves none: the queue only
    // shrinks, so every map reaches the loader.
    std::unique_lock lock(maps_mutex_);
    auto it =
        std::find_if(queue_.begin(), queue_.end(), [id](const storage::MapRecord& r) { return r.id == id; });
    if (it != queue_.end() && it != queue_.begin()) {
      storage::MapRecord record = std::move(*it);
      queue_.erase(it);
      queue_.push_front(std::move(record));
    }
  }
  throw core::Error(
      core::ErrorCode::kUnavailable, "map_loading",
      "map " + std::to_string(id) + " is being restored after the server's start; retry shortly");
}

std::optional<LoadFailure> MapService::FailureOf(int64_t id) {
  std::shared_lock lock(maps_mutex_);
  auto it = quarantined_.find(id);
  if (it == quarantined_.end()) return std::nullopt;
  return it->second;
}

void MapService::ThrowIfUnavailable(int64_t id) {
  switch (StateOf(id)) {
    case MapState::kUnavailable:
      if (auto failure = FailureOf(id)) MapUnavailable(id, *failure);
      return;
    case MapState::kLoading:
      ThrowLoading(id);
    case MapState::kReady:
    case MapState::kUnknown:
      return;
  }
}

core::OccupancyMap MapService::Build(int64_t id, double resolution_m, const core::SensorModel& model,
                                     uint64_t version, const std::atomic<bool>* stop) {
  auto check = [stop] {
    if (stop != nullptr && stop->load()) throw LoadCancelled{};
  };
  core::OccupancyMap map(OptionsOf(resolution_m, model));
  const storage::Snapshot snapshot = store_.LoadSnapshotAtOrBefore(id, version);
  check();
  map.Apply(snapshot.leaves);
  if (snapshot.version < version) {
    check();
    for (const auto& changes : store_.LoadChanges(id, snapshot.version, version)) {
      check();
      map.Apply(changes);
    }
  }
  check();
  return map;
}

storage::MapRecord MapService::Create(const std::string& name, double resolution_m,
                                      const core::SensorModel& model) {
  core::OccupancyMap map(OptionsOf(resolution_m, model));  // validates before anything is stored
  storage::MapRecord record = store_.CreateMap(name, resolution_m, model);
  auto live = std::make_shared<LiveMap>();
  live->id = record.id;
  live->resolution_m = resolution_m;
  live->sensor_model = model;
  live->shared = std::make_unique<core::SharedMap>(std::move(map), record.version);
  std::unique_lock lock(maps_mutex_);
  maps_.emplace(record.id, std::move(live));
  return record;
}

std::vector<storage::MapRecord> MapService::List() { return store_.ListMaps(); }

storage::MapRecord MapService::Get(int64_t id) {
  auto record = store_.FindMap(id);
  if (!record) MapNotFound(id);
  return *record;
}

storage::MapRecord MapService::Rename(int64_t id, const std::string& name) {
  Find(id);
  return store_.RenameMap(id, name);
}

void MapService::Delete(int64_t id) {
  if (StateOf(id) == MapState::kLoading) {
    std::unique_lock load(load_mutex_);  // a map half-way restored is finished first
    if (StateOf(id) == MapState::kLoading) {
      // Still queued, nothing in memory; the loader cannot take it while we hold load_mutex_.
      store_.DeleteMap(id);  // throws: nothing changed, still queued
      {
        std::unique_lock lock(maps_mutex_);
        queue_.erase(std::remove_if(queue_.begin(), queue_.end(),
                                    [id](const storage::MapRecord& r) { return r.id == id; }),
                     queue_.end());
      }
      feed_.MapDeleted(id);
      return;
    }
  }
  if (FailureOf(id)) {
    // Quarantined: nothing in memory, no writer; the store drops its rows.
    store_.DeleteMap(id);
    {
      std::unique_lock lock(maps_mutex_);
      quarantined_.erase(id);
    }
    feed_.MapDeleted(id);
    return;
  }
  auto live = Find(id);
  std::lock_guard commit(live->commit_mutex);  // no write of this map in flight
  store_.DeleteMap(id);
  {
    std::unique_lock lock(maps_mutex_);
    maps_.erase(id);
  }
  feed_.MapDeleted(id);  // ends the event streams of the map
  std::lock_guard cache(cache_mutex_);
  cache_.remove_if([id](const auto& entry) { return entry.first.first == id; });
}

std::shared_ptr<MapService::LiveMap> MapService::Find(int64_t id) {
  {
    std::shared_lock lock(maps_mutex_);
    auto it = maps_.find(id);
    if (it != maps_.end()) return it->second;
    if (auto q = quarantined_.find(id); q != quarantined_.end()) MapUnavailable(id, q->second);
    if (!IsLoadingLocked(id)) MapNotFound(id);
  }
  ThrowLoading(id);
}

uint64_t MapService::PoseEpoch(int64_t id) { return Find(id)->pose_epoch.load(); }

MapService::CommitResult MapService::Modify(int64_t id, const std::string& source_json,
                                            const std::function<core::ChangeSet(core::OccupancyMap&)>& mutate,
                                            const std::vector<core::RecordedScan>* measurements,
                                            const std::vector<storage::NodePose>* pose_updates) {
  auto live = Find(id);
  std::lock_guard commit(live->commit_mutex);
  {
    std::shared_lock lock(maps_mutex_);
    if (!maps_.count(id)) MapNotFound(id);  // deleted while we waited
  }
  auto write = live->shared->BeginWrite();
  const bool was_empty = write->map().NumNodes() == 0;
  core::ChangeSet changes;
  try {
    changes = mutate(write->map());
  } catch (...) {
    // mutate may have changed the copy before it threw (a batch of insertions): rebuild it.
    write->Discard();
    throw;
  }
  write->Track(std::move(changes));  // from here a throw rolls the copy back by the inverse changes
  const core::ChangeSet& tracked = write->changes();  // valid until Publish
  // Leaves after the change: each changed address gains or loses a leaf.
  int64_t leaf_delta = 0;
  for (const core::LeafChange& c : tracked.changes)
    leaf_delta += int64_t{c.after.is_leaf} - int64_t{c.before.is_leaf};
  const uint64_t leaves_after =
      static_cast<uint64_t>(std::max<int64_t>(0, static_cast<int64_t>(live->leaves) + leaf_delta));
  if (leaf_delta > 0 && leaves_after > options_.max_map_leaves) {
    throw core::Error(core::ErrorCode::kUnprocessable, "map_too_large",
                      "the change would give map " + std::to_string(id) + " " + std::to_string(leaves_after) +
                          " leaves, over its budget of " + std::to_string(options_.max_map_leaves) +
                          " (--max-map-leaves); nothing was changed");
  }
  CommitResult result;
  result.version = write->base_version();
  // Counted before the store call: a failed commit only makes a merge rebuild needlessly.
  if (pose_updates != nullptr && !pose_updates->empty()) live->pose_epoch.fetch_add(1);
  if (tracked.empty()) {
    // A scan that changed nothing (a saturated map) is still evidence for a later re-fusion.
    if ((measurements != nullptr && !measurements->empty()) || (pose_updates != nullptr && !pose_updates->empty())) {
      static const std::vector<core::RecordedScan> kNone;
      store_.AppendMeasurements(id, result.version, measurements != nullptr ? *measurements : kNone, pose_updates);
    }
    return result;
  }
  result.version += 1;
  result.changed_leaves = tracked.size();
  result.created_version = true;
  // Under the commit lock, so no other version of this map lands between the two calls.
  const bool snapshot_due = store_.SnapshotDue(id, tracked.size(), leaves_after);
  // From an empty map the change set is the snapshot (every leaf, absent before): no second copy
  // of an import's leaves.
  core::ChangeSet snapshot;
  if (snapshot_due && !was_empty) snapshot = write->map().Snapshot();
  const core::ChangeSet* snapshot_set = snapshot_due ? (was_empty ? &tracked : &snapshot) : nullptr;
  // Throws on failure; the Write's destructor then rolls the copy back: nothing is published.
  store_.CommitVersion(id, result.version, NowMs(), source_json, tracked, snapshot_set,
                       measurements, pose_updates);
  write->Publish(result.version);
  feed_.PublishVersion(id, result.version, result.changed_leaves, source_json);  // watchers pull the diff
  live->leaves = leaves_after;
  return result;
}

std::shared_ptr<const core::OccupancyMap> MapService::Materialize(LiveMap& live, uint64_t version) {
  // A version committed but not yet published is readable from the store already.
  const uint64_t latest =
      std::max(live.shared->version(), version > live.shared->version() ? Get(live.id).version : 0);
  if (version > latest) {
    throw core::Error(core::ErrorCode::kNotFound, "version_not_found",
                      "version " + std::to_string(version) + " of map " + std::to_string(live.id) +
                          " not found (latest is " + std::to_string(latest) + ")");
  }
  const auto key = std::make_pair(live.id, version);
  {
    std::lock_guard lock(cache_mutex_);
    for (auto it = cache_.begin(); it != cache_.end(); ++it) {
      if (it->first == key) {
        cache_.splice(cache_.begin(), cache_, it);
        return cache_.front().second;
      }
    }
  }
  // From the nearest snapshot before or after it, then the change sets to it composed into one
  // (Store::LoadDiffSteps): bounded by the snapshot policy, not by the version's age.
  auto built = std::make_shared<core::OccupancyMap>(OptionsOf(live.resolution_m, live.sensor_model));
  for (const core::ChangeSet& step : store_.LoadDiffSteps(live.id, 0, version)) built->Apply(step);
  std::shared_ptr<const core::OccupancyMap> map = std::move(built);
  std::lock_guard lock(cache_mutex_);
  cache_.emplace_front(key, map);
  while (cache_.size() > options_.materialized_cache_entries) cache_.pop_back();
  return map;
}

core::OccupancyMap MapService::BuildAt(int64_t id, uint64_t version) {
  return Read(id, version, [](const core::OccupancyMap& map, uint64_t) { return map.Clone(); });
}

core::ChangeSet MapService::Diff(int64_t id, uint64_t from, uint64_t to) {
  auto live = Find(id);
  const uint64_t latest = live->shared->version();
  for (uint64_t v : {from, to}) {
    if (v > latest) {
      throw core::Error(
          core::ErrorCode::kNotFound, "version_not_found",
          "version " + std::to_string(v) + " not found (latest is " + std::to_string(latest) + ")");
    }
  }
  if (from == to) return {};
  const uint64_t lo = std::min(from, to), hi = std::max(from, to);
  core::ChangeSet forward;
  if (lo == 0 && hi == latest) {
    // The latest state is in memory: no store access. A write published meanwhile is served as
    // the version asked for (Read materialises it).
    forward = Read(id, hi, [](const core::OccupancyMap& map, uint64_t) { return map.Snapshot(); });
  } else {
    forward = store_.LoadDiff(id, lo, hi);
  }
  return from < to ? forward : core::Inverse(forward);
}

MapService::Stats MapService::StatsOf(int64_t id) {
  return Find(id)->shared->Read([](const core::OccupancyMap& map, uint64_t version) {
    return Stats{map.NumLeaves(), map.NumNodes(), map.MemoryUsageBytes(), version};
  });
}

}  // namespace mapfuse::api
