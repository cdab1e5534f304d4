#include "map_service.h"

#include <chrono>
#include <cstdio>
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
  for (const auto& record : store_.ListMaps()) {
    // One map at a time, each on its own: whatever one map's stored history holds, the others load.
    try {
      auto live = std::make_shared<LiveMap>();
      live->id = record.id;
      live->resolution_m = record.resolution_m;
      live->sensor_model = record.sensor_model;
      core::OccupancyMap map = Build(record.id, record.resolution_m, record.sensor_model, record.version);
      live->leaves = map.NumLeaves();
      live->shared = std::make_unique<core::SharedMap>(std::move(map), record.version);
      maps_.emplace(record.id, std::move(live));
      continue;
    } catch (const core::Error& e) {
      std::fprintf(stderr, "mapfused: map %lld ('%s') cannot be loaded and is unavailable: %s (%s; %s)\n",
                   static_cast<long long>(record.id), record.name.c_str(), e.what(), e.reason().c_str(),
                   e.detail().c_str());
      quarantined_[record.id] = LoadFailure{e.reason(), e.what()};
    } catch (const std::bad_alloc&) {
      std::fprintf(stderr, "mapfused: map %lld ('%s') does not fit in memory and is unavailable\n",
                   static_cast<long long>(record.id), record.name.c_str());
      quarantined_[record.id] = LoadFailure{"out_of_memory", "the map does not fit in the server's memory"};
    } catch (const std::exception& e) {
      std::fprintf(stderr, "mapfused: map %lld ('%s') cannot be loaded and is unavailable: %s\n",
                   static_cast<long long>(record.id), record.name.c_str(), e.what());
      quarantined_[record.id] = LoadFailure{"load_failed", "the map could not be loaded"};
    }
  }
}

std::optional<LoadFailure> MapService::FailureOf(int64_t id) {
  std::shared_lock lock(maps_mutex_);
  auto it = quarantined_.find(id);
  if (it == quarantined_.end()) return std::nullopt;
  return it->second;
}

void MapService::ThrowIfUnavailable(int64_t id) {
  if (auto failure = FailureOf(id)) MapUnavailable(id, *failure);
}

core::OccupancyMap MapService::Build(int64_t id, double resolution_m, const core::SensorModel& model,
                                     uint64_t version) {
  core::OccupancyMap map(OptionsOf(resolution_m, model));
  const storage::Snapshot snapshot = store_.LoadSnapshotAtOrBefore(id, version);
  map.Apply(snapshot.leaves);
  if (snapshot.version < version) {
    for (const auto& changes : store_.LoadChanges(id, snapshot.version, version)) map.Apply(changes);
  }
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
  std::shared_lock lock(maps_mutex_);
  auto it = maps_.find(id);
  if (it == maps_.end()) {
    if (auto q = quarantined_.find(id); q != quarantined_.end()) MapUnavailable(id, q->second);
    MapNotFound(id);
  }
  return it->second;
}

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
  core::ChangeSet changes;
  try {
    changes = mutate(write->map());
  } catch (...) {
    // mutate may have changed the copy before it threw (a batch of insertions): rebuild it.
    write->Discard();
    throw;
  }
  write->Track(changes);  // from here a throw rolls the copy back by the inverse changes
  // Leaves after the change: each changed address gains or loses a leaf.
  int64_t leaf_delta = 0;
  for (const core::LeafChange& c : changes.changes)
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
  if (changes.empty()) {
    // A scan that changed nothing (a saturated map) is still evidence for a later re-fusion.
    if ((measurements != nullptr && !measurements->empty()) || (pose_updates != nullptr && !pose_updates->empty())) {
      static const std::vector<core::RecordedScan> kNone;
      store_.AppendMeasurements(id, result.version, measurements != nullptr ? *measurements : kNone, pose_updates);
    }
    return result;
  }
  result.version += 1;
  result.changed_leaves = changes.size();
  result.created_version = true;
  // Under the commit lock, so no other version of this map lands between the two calls.
  const bool snapshot_due = store_.SnapshotDue(id, changes.size(), leaves_after);
  core::ChangeSet snapshot;
  if (snapshot_due) snapshot = write->map().Snapshot();
  // Throws on failure; the Write's destructor then rolls the copy back: nothing is published.
  store_.CommitVersion(id, result.version, NowMs(), source_json, changes, snapshot_due ? &snapshot : nullptr,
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
