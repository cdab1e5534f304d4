// History cost (issue 11): what a past version and a diff cost as a map's history grows, under the
// snapshot rule before schema 5 (a snapshot every 2 M changed leaves; diffs compose every change set
// in between, past versions are the snapshot before plus every change set after it, applied to the
// tree one by one) against the current one (snapshots by rebuild work relative to the map;
// Store::LoadDiff / LoadState through the snapshots next to each end), in the same run, on the same
// change sets. In process, on the storage API: one synthetic map (5 cm, a 24 x 24 m floor scanned
// once from above, then small patches re-scanned from 0.3 m) committed to two databases.
//   build/bench/history_bench [versions=50000] [runs=3] [dir=/tmp]
// Prints, at 10, 500 and `versions` versions, medians of `runs` runs (cold: nothing cached).
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <functional>
#include <random>
#include <string>
#include <vector>

#include <unistd.h>

#include "mapfuse/core/change_set.h"
#include "mapfuse/core/occupancy_map.h"
#include "mapfuse/storage/store.h"

namespace {

using mapfuse::core::ChangeSet;
using mapfuse::core::OccupancyMap;
using mapfuse::storage::Store;

constexpr double kResolutionM = 0.05;
constexpr float kSideM = 24.0f;
constexpr int kPatchPoints = 40;

double Ms(const std::function<void()>& f, int runs) {
  std::vector<double> times;
  for (int i = 0; i < runs; ++i) {
    const auto t0 = std::chrono::steady_clock::now();
    f();
    times.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
  }
  std::sort(times.begin(), times.end());
  return times[times.size() / 2];
}

OccupancyMap::Options MapOptions() {
  OccupancyMap::Options o;
  o.resolution_m = kResolutionM;
  return o;
}

float Ground(float x, float y) { return 0.15f * std::sin(0.7f * x) * std::cos(0.5f * y); }

/// Before schema 5: the snapshot at or before `version`, then every change set after it, applied
/// to the tree one by one (MapService::Build).
OccupancyMap OldBuild(Store& store, int64_t id, uint64_t version) {
  OccupancyMap map(MapOptions());
  const auto snapshot = store.LoadSnapshotAtOrBefore(id, version);
  map.Apply(snapshot.leaves);
  if (snapshot.version < version) {
    for (const auto& changes : store.LoadChanges(id, snapshot.version, version)) map.Apply(changes);
  }
  return map;
}

/// Before schema 5: from 0 the materialised version's snapshot, else every change set in between.
ChangeSet OldDiff(Store& store, int64_t id, uint64_t from, uint64_t to) {
  const uint64_t lo = std::min(from, to), hi = std::max(from, to);
  ChangeSet forward = lo == 0 ? OldBuild(store, id, hi).Snapshot() : mapfuse::core::ComposeAll(store.LoadChanges(id, lo, hi));
  return from < to ? forward : mapfuse::core::Inverse(forward);
}

OccupancyMap NewBuild(Store& store, int64_t id, uint64_t version) {
  OccupancyMap map(MapOptions());
  for (const ChangeSet& step : store.LoadDiffSteps(id, 0, version)) map.Apply(step);
  return map;
}

struct Db {
  std::string name;
  std::unique_ptr<Store> store;
  int64_t id = 0;
  uint64_t snapshots = 0;
};

void Report(Db& old_db, Db& new_db, uint64_t head, int runs, const OccupancyMap& live) {
  std::printf("\n== %llu versions, %llu leaves; snapshots: before %llu, after %llu\n",
              static_cast<unsigned long long>(head), static_cast<unsigned long long>(live.NumLeaves()),
              static_cast<unsigned long long>(old_db.snapshots), static_cast<unsigned long long>(new_db.snapshots));
  for (Db* db : {&old_db, &new_db}) {
    uint64_t diff_bytes = 0;
    for (const auto& v : db->store->ListVersions(db->id)) diff_bytes += v.diff_bytes;
    const uint64_t total = db->store->MapBytes(db->id);
    std::printf("   %-6s stored: change sets %.1f MB, snapshots %.1f MB\n", db->name.c_str(), diff_bytes / 1e6,
                (total - diff_bytes) / 1e6);
  }
  // Targets: far-apart old versions and a far-old past version; the version just before the newest
  // snapshot of the new policy is its worst case (the most change sets after a snapshot).
  const uint64_t a = std::max<uint64_t>(1, head / 10), b = std::max<uint64_t>(a, head - head / 10);
  const auto since = new_db.store->HistorySinceLastSnapshot(new_db.id);
  const uint64_t worst = since.snapshot_version > 1 ? since.snapshot_version - 1 : head;
  const uint64_t mid = std::max<uint64_t>(1, head / 2);
  struct Op {
    std::string what;
    std::function<void(Db&)> before, after;
  };
  auto diff_op = [&](uint64_t from, uint64_t to) {
    return Op{"diff?from=" + std::to_string(from) + "&to=" + std::to_string(to),
              [=](Db& d) { (void)OldDiff(*d.store, d.id, from, to); },
              [=](Db& d) { (void)d.store->LoadDiff(d.id, from, to); }};
  };
  auto past_op = [&](uint64_t v) {
    return Op{"past version " + std::to_string(v) + " (cold)", [=](Db& d) { (void)OldBuild(*d.store, d.id, v); },
              [=](Db& d) { (void)NewBuild(*d.store, d.id, v); }};
  };
  std::vector<Op> ops = {diff_op(0, mid), diff_op(1, head), diff_op(a, b), diff_op(b, a), diff_op(head - 1, head),
                         past_op(mid), past_op(worst), past_op(1)};
  // The reference: the nearest snapshot alone, i.e. a version that holds one, read the new way.
  const auto nearest = new_db.store->LoadSnapshotAtOrBefore(new_db.id, mid).version;
  const double snapshot_ms =
      nearest > 0 ? Ms([&] { (void)NewBuild(*new_db.store, new_db.id, nearest); }, runs) : 0.0;
  const double snapshot_diff_ms =
      nearest > 0 ? Ms([&] { (void)new_db.store->LoadDiff(new_db.id, 0, nearest); }, runs) : 0.0;
  std::printf("   reference: version %llu, a snapshot: past version %.2f ms, diff from 0 %.2f ms\n",
              static_cast<unsigned long long>(nearest), snapshot_ms, snapshot_diff_ms);
  std::printf("   %-36s %12s %12s %10s %8s\n", "operation", "before ms", "after ms", "plan sets", "jump");
  for (const Op& op : ops) {
    // Interleaved, so both see the allocator in the same state (fresh pages cost much here).
    std::vector<double> before_runs, after_runs;
    for (int i = 0; i < runs; ++i) {
      before_runs.push_back(Ms([&] { op.before(old_db); }, 1));
      after_runs.push_back(Ms([&] { op.after(new_db); }, 1));
    }
    std::sort(before_runs.begin(), before_runs.end());
    std::sort(after_runs.begin(), after_runs.end());
    const double before = before_runs[before_runs.size() / 2], after = after_runs[after_runs.size() / 2];
    std::string plan = "-", jump = "-";
    if (op.what.rfind("diff", 0) == 0) {
      const auto q = op.what.find('='), amp = op.what.find('&');
      const uint64_t from = std::stoull(op.what.substr(q + 1, amp - q - 1));
      const uint64_t to = std::stoull(op.what.substr(op.what.rfind('=') + 1));
      const auto p = new_db.store->PlanDiff(new_db.id, from, to);
      plan = std::to_string(p.change_sets);
      jump = p.via_from != p.via_to ? std::to_string(p.via_from) + "->" + std::to_string(p.via_to) : "no";
    }
    std::printf("   %-36s %12.2f %12.2f %10s %8s\n", op.what.c_str(), before, after, plan.c_str(), jump.c_str());
  }
  std::fflush(stdout);
}

}  // namespace

int main(int argc, char** argv) {
  const uint64_t versions = argc > 1 ? std::stoull(argv[1]) : 50000;
  const int runs = argc > 2 ? std::atoi(argv[2]) : 3;
  const std::filesystem::path dir =
      std::filesystem::path(argc > 3 ? argv[3] : "/tmp") / ("mapfuse-history-bench-" + std::to_string(getpid()));
  std::filesystem::create_directories(dir);

  auto open = [&](const std::string& name, bool old_rule) {
    mapfuse::storage::StoreOptions o;
    o.path = (dir / (name + ".db")).string();
    o.sync = mapfuse::storage::SyncMode::kNormal;
    if (old_rule) o.snapshots = {.history_ratio = 0, .version_cost_leaves = 0, .every_changed_leaves = 2'000'000};
    Db db{name, std::make_unique<Store>(o)};
    db.id = db.store->CreateMap("bench", kResolutionM, {}).id;
    return db;
  };
  Db old_db = open("before", true), new_db = open("after", false);

  mapfuse::core::SetFusionThreads(1);  // the bench's own work is not what is measured
  OccupancyMap map(MapOptions());
  std::mt19937 rng(11);
  std::uniform_real_distribution<float> where(0.5f, kSideM - 0.5f), jitter(-0.5f, 0.5f);
  const std::vector<uint64_t> checkpoints = {10, 500, versions};
  double report_s = 0;
  uint64_t leaves = 0;
  const auto t0 = std::chrono::steady_clock::now();
  for (uint64_t v = 1; v <= versions; ++v) {
    mapfuse::core::Points3f points;
    Eigen::Vector3f origin;
    if (v == 1) {
      // The whole floor from 4 m above its centre, one point per 8 cm.
      origin = {kSideM / 2, kSideM / 2, 4.0f};
      for (float x = 0.02f; x < kSideM; x += 0.08f)
        for (float y = 0.02f; y < kSideM; y += 0.08f) points.emplace_back(x, y, Ground(x, y));
    } else {
      // A patch re-scanned from 0.3 m above the floor.
      const float cx = where(rng), cy = where(rng);
      origin = {cx, cy, Ground(cx, cy) + 0.3f};
      for (int i = 0; i < kPatchPoints; ++i) {
        const float x = cx + jitter(rng), y = cy + jitter(rng);
        points.emplace_back(x, y, Ground(x, y) + 0.02f * jitter(rng));
      }
    }
    const ChangeSet changes = map.InsertPointCloud(points, origin);
    // Counted as MapService does (NumLeaves walks the whole tree).
    for (const auto& c : changes.changes) leaves = leaves + c.after.is_leaf - c.before.is_leaf;
    ChangeSet snapshot;
    bool have_snapshot = false;
    for (Db* db : {&old_db, &new_db}) {
      const bool due = db->store->SnapshotDue(db->id, changes.size(), leaves);
      if (due && !have_snapshot) {
        snapshot = map.Snapshot();
        have_snapshot = true;
      }
      db->store->CommitVersion(db->id, v, 0, R"({"kind":"scan"})", changes, due ? &snapshot : nullptr);
      db->snapshots += due ? 1 : 0;
    }
    if (std::find(checkpoints.begin(), checkpoints.end(), v) != checkpoints.end()) {
      const auto r0 = std::chrono::steady_clock::now();
      std::printf("(generated %llu versions, both databases, in %.1f s)\n", static_cast<unsigned long long>(v),
                  std::chrono::duration<double>(r0 - t0).count() - report_s);
      Report(old_db, new_db, v, runs, map);
      report_s += std::chrono::duration<double>(std::chrono::steady_clock::now() - r0).count();
    }
  }
  old_db.store.reset();
  new_db.store.reset();
  if (std::getenv("HISTORY_BENCH_KEEP") == nullptr) std::filesystem::remove_all(dir);
  return 0;
}
