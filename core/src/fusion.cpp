// Batch fusion of one scan. Result: exactly OctoMap's insertPointCloud(scan, origin, max_range,
// lazy_eval=false, discretize=true) — the same free and occupied key sets (the same DDA, Amanatides &
// Woo 1987, via OcTree::computeRayKeys) and the same node updates, early aborts at the clamping
// bounds, expansions and prunings — but (1) duplicate keys are removed with a dense bitmap over the
// scan's bounding box instead of a hash set, and (2) the tree is updated in one Morton-ordered
// descent that visits every node once, instead of one root-to-leaf descent per key. The descent
// also records the changed leaves (the version's change set) on the way.
#include <algorithm>
#include <array>
#include <atomic>
#include <condition_variable>
#include <deque>
#include <mutex>
#include <cmath>
#include <cstdlib>
#include <exception>
#include <limits>
#include <string>
#include <thread>

#include "mapfuse/core/error.h"
#include "mapfuse/core/occupancy_map.h"
#include "ray_walk.h"
#include "tree.h"
#include "voxel_set.h"

namespace mapfuse::core {

using detail::ChildIndex;
using detail::ChildMorton;
using detail::ChildOf;
using detail::HasChildren;
using detail::Node;
using detail::StateOf;
using detail::TraceRay;

namespace {
std::atomic<size_t> g_fusion_threads{0};
}  // namespace

void SetFusionThreads(size_t threads) { g_fusion_threads.store(std::min<size_t>(threads, 64)); }

size_t FusionThreads() {
  if (const size_t n = g_fusion_threads.load(); n > 0) return n;
  const unsigned hw = std::thread::hardware_concurrency();
  return static_cast<size_t>(std::clamp(hw == 0 ? 1u : hw, 1u, 8u));
}

namespace {

// LSD radix sort of 49-bit codes (Morton << 1 | hit), 7 passes of 7 bits: the fallback for key sets
// too spread out for a BrickSet.
void RadixSort(std::vector<uint64_t>& v) {
  if (v.size() < 2) return;
  std::vector<uint64_t> tmp(v.size());
  for (int pass = 0; pass < 7; ++pass) {
    const int shift = pass * 7;
    size_t count[129] = {0};
    for (uint64_t x : v) ++count[((x >> shift) & 127) + 1];
    for (int i = 0; i < 128; ++i) count[i + 1] += count[i];
    for (uint64_t x : v) tmp[count[(x >> shift) & 127]++] = x;
    v.swap(tmp);
  }
}

class BatchUpdater {
 public:
  BatchUpdater(detail::Tree& tree, std::vector<LeafChange>& out, float hit, float miss)
      : tree_(tree),
        out_(out),
        hit_(hit),
        miss_(miss),
        min_(tree.getClampingThresMinLog()),
        max_(tree.getClampingThresMaxLog()) {}

  // codes: sorted, Morton-unique (Morton << 1 | hit). Returns true if anything changed below `node`;
  // `entry` receives the index of the node's own entry in out_ (or -1).
  // `from_expansion`: the node was made by expanding its parent during this update, so it was not
  // there before (its before state is "not a leaf") although it behaves as an existing leaf.
  bool Update(Node* node, bool just_created, bool from_expansion, int depth, uint64_t morton,
              const uint64_t* b, const uint64_t* e, long& entry) {
    entry = static_cast<long>(out_.size());
    out_.push_back({{morton, static_cast<uint8_t>(depth)},
                    just_created || from_expansion ? LeafState{} : StateOf(node),
                    {}});

    if (depth == kTreeDepth) return UpdateLeaf(node, just_created, (*b & 1) ? hit_ : miss_, entry);

    // Every voxel below a leaf (or a new node) gets the same update: OctoMap would create them all,
    // update them to the same value and prune them back into this node. Do just that, directly.
    if (!HasChildren(node) && static_cast<uint64_t>(e - b) == uint64_t{1} << (3 * (kTreeDepth - depth))) {
      const uint64_t flag = *b & 1;
      bool uniform = true;
      for (const uint64_t* p = b; p != e && uniform; ++p) uniform = (*p & 1) == flag;
      if (uniform) return UpdateLeaf(node, just_created, flag ? hit_ : miss_, entry);
    }

    bool expanded = false;
    if (!just_created && !HasChildren(node)) {
      // A pruned leaf: OctoMap's early abort leaves it alone unless some update changes a voxel in it.
      const float value = node->getLogOdds();
      bool any = false;
      for (const uint64_t* p = b; p != e && !any; ++p) any = !IsNoOp(value, (*p & 1) ? hit_ : miss_);
      if (!any) return Unchanged(entry);
      for (unsigned i = 0; i < 8; ++i) tree_.NewChild(node, i)->copyData(*node);
      expanded = true;
    }

    long child_entry[8] = {-1, -1, -1, -1, -1, -1, -1, -1};
    bool changed = false;
    const int shift = 3 * (kTreeDepth - 1 - depth) + 1;  // +1: the hit flag
    const uint64_t* p = b;
    for (unsigned i = 0; i < 8; ++i) {
      const uint64_t* group_end = p;
      while (group_end != e && ((*group_end >> shift) & 7u) == i) ++group_end;
      const uint64_t child_morton = ChildMorton(morton, depth, i);
      if (group_end != p) {
        Node* child = ChildOf(node, i);
        bool created = false;
        if (child == nullptr) {
          child = tree_.NewChild(node, i);
          created = true;
        }
        const bool child_changed =
            Update(child, created, expanded, depth + 1, child_morton, p, group_end, child_entry[i]);
        changed |= child_changed;
        p = group_end;
        if (!child_changed) {
          child_entry[i] = -1;  // its entry was dropped
          if (expanded) {       // but the expansion created it
            child_entry[i] = static_cast<long>(out_.size());
            out_.push_back({{child_morton, static_cast<uint8_t>(depth + 1)}, {}, {}});
          }
        }
      } else if (expanded) {
        child_entry[i] = static_cast<long>(out_.size());
        out_.push_back({{child_morton, static_cast<uint8_t>(depth + 1)}, {}, {}});
      }
    }
    if (!changed) return Unchanged(entry);

    // Children that no update touched disappear too when the node is pruned; their entries go to
    // late_ (out of pre-order) and are merged in by Finish().
    if (tree_.Collapsible(node)) {
      for (unsigned i = 0; i < 8; ++i) {
        if (child_entry[i] < 0) {
          late_.push_back({{ChildMorton(morton, depth, i), static_cast<uint8_t>(depth + 1)},
                           StateOf(ChildOf(node, i)),
                           {}});
        }
      }
    }
    const bool pruned = tree_.Prune(node);
    if (!pruned) node->setLogOdds(detail::Tree::MaxChildLogOdds(node));
    for (unsigned i = 0; i < 8; ++i) {
      if (child_entry[i] < 0) continue;
      out_[child_entry[i]].after = pruned ? LeafState{} : StateOf(ChildOf(node, i));
    }
    return true;
  }

  /// Merges the late entries into pre-order and drops the entries that did not change.
  void Finish() {
    std::erase_if(out_, [](const LeafChange& c) { return c.before == c.after; });
    if (late_.empty()) return;
    auto by_address = [](const LeafChange& a, const LeafChange& b) {
      return a.address.Packed() < b.address.Packed();
    };
    std::sort(late_.begin(), late_.end(), by_address);
    const auto middle = static_cast<std::ptrdiff_t>(out_.size());
    out_.insert(out_.end(), late_.begin(), late_.end());
    std::inplace_merge(out_.begin(), out_.begin() + middle, out_.end(), by_address);
    late_.clear();
  }

 private:
  // OctoMap's updateNodeLogOdds on a leaf, with its early abort at the clamping bounds.
  bool UpdateLeaf(Node* node, bool just_created, float update, long entry) {
    if (!just_created && IsNoOp(node->getLogOdds(), update)) return Unchanged(entry);
    float value = node->getLogOdds() + update;
    if (value < min_) {
      value = min_;
    } else if (value > max_) {
      value = max_;
    }
    node->setLogOdds(value);
    return true;
  }
  bool IsNoOp(float value, float update) const {
    return (update >= 0 && value >= max_) || (update <= 0 && value <= min_);
  }
  bool Unchanged(long entry) {
    out_.resize(static_cast<size_t>(entry));
    return false;
  }

  detail::Tree& tree_;
  std::vector<LeafChange>& out_;
  std::vector<LeafChange> late_;
  const float hit_, miss_, min_, max_;
};

// Ray casting budgets, in DDA steps (voxels crossed) per insertion: about 5 s of one core dense; the
// sparse fallback (a box too large for the bitmap) stores each step, so 512 MB. A 640 x 480 frame
// with 6 m rays at 5 cm takes some 60 M steps.
constexpr uint64_t kMaxDenseRaySteps = 1'000'000'000;
constexpr uint64_t kMaxSparseRaySteps = 64'000'000;

// Sorts flagged codes (Morton << 1 | hit) and keeps one per voxel; occupied (flag 1) sorts after free
// and wins ("prefer occupied cells", as computeUpdate removes end points from the free set).
void SortUniqueOccupiedWins(std::vector<uint64_t>& codes) {
  RadixSort(codes);
  size_t n = 0;
  for (size_t i = 0; i < codes.size(); ++i) {
    if (i + 1 < codes.size() && (codes[i + 1] >> 1) == (codes[i] >> 1)) continue;
    codes[n++] = codes[i];
  }
  codes.resize(n);
}

// Discretises end points to unique voxel keys (computeDiscreteUpdate): sorted unique Morton codes.
// O(n): a BrickSet over the keys' box removes duplicates; only its non-empty bricks are sorted.
std::vector<uint64_t> EndpointCodes(const octomap::OcTree& tree, const Points3f& points_map) {
  std::vector<std::array<uint16_t, 3>> keys(points_map.size());
  uint16_t lo[3] = {0xFFFF, 0xFFFF, 0xFFFF};
  uint16_t hi[3] = {0, 0, 0};
  const double factor = 1.0 / tree.getResolution();  // as stock's coordToKey
  for (size_t i = 0; i < points_map.size(); ++i) {
    const auto& p = points_map[i];
    // A NaN or infinite coordinate fails the range check too; tell the two apart only then.
    for (int a = 0; a < 3; ++a) {
      if (!detail::KeyOfScaled(factor * static_cast<double>(p[a]), keys[i][a])) {
        if (!p.allFinite()) ThrowInvalid("invalid_points", "points must be finite");
        ThrowInvalid("out_of_bounds", "a point is outside the map's representable volume");
      }
      lo[a] = std::min(lo[a], keys[i][a]);
      hi[a] = std::max(hi[a], keys[i][a]);
    }
  }
  std::vector<uint64_t> endpoints;
  if (keys.empty()) return endpoints;
  detail::BrickSet set;
  if (set.Init(lo, hi)) {
    for (const auto& k : keys) set.Add(k.data());
    set.AppendSorted(endpoints);
    return endpoints;
  }
  // Points too far apart for a brick set (kilometres at centimetres): sort them all.
  endpoints.reserve(keys.size());
  for (const auto& k : keys) endpoints.push_back(MortonEncode(k[0], k[1], k[2]));
  RadixSort(endpoints);
  endpoints.erase(std::unique(endpoints.begin(), endpoints.end()), endpoints.end());
  return endpoints;
}

octomap::point3d CheckedOrigin(const octomap::OcTree& tree, const Eigen::Vector3f& origin_map) {
  if (!origin_map.allFinite()) ThrowInvalid("invalid_origin", "sensor origin must be finite");
  const octomap::point3d origin(origin_map.x(), origin_map.y(), origin_map.z());
  octomap::OcTreeKey origin_key;
  if (!detail::KeyOf(tree, origin, origin_key)) {
    ThrowInvalid("out_of_bounds", "sensor origin is outside the map's representable volume");
  }
  return origin;
}

// Ray casting (computeUpdate) from `origin` to the centres of the end point voxels: the flagged
// codes of the scan's free and occupied voxels, sorted, one per voxel.
// max_ray_voxels > 0 refuses a scan whose rays would cross more voxels, before any is cast.
std::vector<uint64_t> ScanCodes(const octomap::OcTree& tree, const octomap::point3d& origin,
                                const std::vector<uint64_t>& endpoints, double max_range_m,
                                uint64_t max_ray_voxels = 0) {
  octomap::OcTreeKey origin_key(0, 0, 0);
  if (!detail::KeyOf(tree, origin, origin_key)) {  // callers pass CheckedOrigin's: a bug otherwise
    throw Error(ErrorCode::kInternal, "internal", "sensor origin outside the map", "ScanCodes: unchecked origin");
  }
  // The bitmap box: origin and every ray end, one voxel of margin.
  struct Ray {
    octomap::point3d end;
    bool occupied;
  };
  std::vector<Ray> rays;
  rays.reserve(endpoints.size());
  uint16_t lo[3] = {origin_key[0], origin_key[1], origin_key[2]};
  uint16_t hi[3] = {origin_key[0], origin_key[1], origin_key[2]};
  uint64_t steps = 0;
  for (uint64_t code : endpoints) {
    uint16_t k[3];
    MortonDecode(code, k[0], k[1], k[2]);
    const octomap::point3d p = tree.keyToCoord(octomap::OcTreeKey(k[0], k[1], k[2]));
    Ray ray{p, true};
    if (max_range_m >= 0.0 && !((p - origin).norm() <= max_range_m)) {
      ray.end = origin + (p - origin).normalized() * static_cast<float>(max_range_m);
      ray.occupied = false;
    }
    octomap::OcTreeKey end_key;
    if (detail::KeyOf(tree, ray.end, end_key)) {
      for (int i = 0; i < 3; ++i) {
        lo[i] = std::min(lo[i], end_key[i]);
        hi[i] = std::max(hi[i], end_key[i]);
        steps += static_cast<uint64_t>(std::abs(int{end_key[i]} - int{origin_key[i]}));  // DDA steps
      }
    }
    rays.push_back(ray);
  }
  if (max_ray_voxels > 0 && steps > max_ray_voxels) {
    throw Error(ErrorCode::kPayloadTooLarge, "scan_too_expensive",
                "the scan's rays would cross " + std::to_string(steps) +
                    " voxels; the limit per request is " + std::to_string(max_ray_voxels) +
                    " (sensor origin far from the points, or max_range_m too large)");
  }
  for (int i = 0; i < 3; ++i) {
    if (lo[i] > 0) --lo[i];
    if (hi[i] < 0xFFFF) ++hi[i];
  }

  // Rays are independent: cast them on several threads into private brick sets (free space), then OR
  // the sets. The end voxels of rays within range go to their own set: occupied wins.
  struct Part {
    detail::BrickSet free;
    std::vector<uint64_t> codes;  // sparse fallback when the box is too large for a brick set
  };
  const size_t threads = rays.size() >= 4096 ? FusionThreads() : 1;
  std::vector<Part> parts(threads);
  detail::BrickSet occupied;
  const bool dense = occupied.Init(lo, hi);
  if (dense) {
    for (Part& part : parts) part.free.InitLike(occupied);
  }
  // The work is the rays' length in voxels; the sparse fallback also stores every step (8 bytes).
  if (steps > (dense ? kMaxDenseRaySteps : kMaxSparseRaySteps)) {
    throw Error(ErrorCode::kPayloadTooLarge, "too_large",
                "the rays cross " + std::to_string(steps) + " voxels (limit " +
                    std::to_string(dense ? kMaxDenseRaySteps : kMaxSparseRaySteps) +
                    "): sensor origin far from the points, or points far apart");
  }
  std::vector<uint64_t> occupied_sparse;  // (Morton << 1) | 1, sparse fallback
  for (const Ray& ray : rays) {
    if (!ray.occupied) continue;
    octomap::OcTreeKey k;
    if (!detail::KeyOf(tree, ray.end, k)) continue;
    if (dense) {
      occupied.Add(k[0], k[1], k[2]);
    } else {
      occupied_sparse.push_back((MortonEncode(k[0], k[1], k[2]) << 1) | 1);
    }
  }
  auto cast = [&](Part& part, size_t begin, size_t end) {
    for (size_t i = begin; i < end; ++i) {
      if (dense) {
        TraceRay(tree, origin, rays[i].end, [&](const octomap::OcTreeKey& k) { part.free.Add(k[0], k[1], k[2]); });
      } else {
        TraceRay(tree, origin, rays[i].end, [&](const octomap::OcTreeKey& k) {
          part.codes.push_back(MortonEncode(k[0], k[1], k[2]) << 1);
        });
      }
    }
  };
  if (threads == 1) {
    cast(parts[0], 0, rays.size());
  } else {
    // Ray lengths vary along a frame (floor near, far wall far): interleaved chunks balance them.
    std::vector<std::exception_ptr> failures(threads);  // e.g. bad_alloc: rethrown after the joins
    std::vector<std::thread> helpers;
    auto run = [&](size_t t) {
      try {
        constexpr size_t kChunk = 256;
        for (size_t b = t * kChunk; b < rays.size(); b += threads * kChunk) cast(parts[t], b, std::min(rays.size(), b + kChunk));
      } catch (...) {
        failures[t] = std::current_exception();
      }
    };
    for (size_t t = 1; t < threads; ++t) helpers.emplace_back(run, t);
    run(0);
    for (auto& h : helpers) h.join();
    for (const auto& f : failures)
      if (f) std::rethrow_exception(f);
    if (dense) {
      for (size_t t = 1; t < threads; ++t) parts[0].free.Merge(parts[t].free);
    }
  }
  std::vector<uint64_t> codes;
  if (dense) {
    // Morton order straight from the bricks: no sort of the voxels themselves.
    const detail::BrickSet& free = parts[0].free;
    for (uint64_t brick : free.SortedBricks(&occupied)) {
      const uint64_t hit = occupied.Word(brick);
      for (uint64_t word = free.Word(brick) | hit; word != 0; word &= word - 1) {
        const unsigned b = static_cast<unsigned>(__builtin_ctzll(word));
        codes.push_back(((brick | b) << 1) | ((hit >> b) & 1));
      }
    }
    if (free.has_overflow() || occupied.has_overflow()) {  // a DDA step past the box's margin: rare
      for (uint64_t c : free.overflow()) codes.push_back(c << 1);
      for (uint64_t c : occupied.overflow()) codes.push_back((c << 1) | 1);
      SortUniqueOccupiedWins(codes);
    }
    return codes;
  }
  for (Part& part : parts) codes.insert(codes.end(), part.codes.begin(), part.codes.end());
  codes.insert(codes.end(), occupied_sparse.begin(), occupied_sparse.end());
  SortUniqueOccupiedWins(codes);
  return codes;
}

// One ordered descent applying `codes` (sorted, one per voxel) with the given log-odds updates.
ChangeSet ApplyCodes(detail::Tree& tree, const std::vector<uint64_t>& codes, float hit, float miss) {
  ChangeSet result;
  if (codes.empty()) return result;
  result.changes.reserve(codes.size() + codes.size() / 4);
  bool created = false;
  if (tree.root_node() == nullptr) {
    tree.set_root(new Node());
    tree.AddToSize(1);
    created = true;
  }
  BatchUpdater updater(tree, result.changes, hit, miss);
  long root_entry = -1;
  if (updater.Update(tree.root_node(), created, false, 0, 0, codes.data(), codes.data() + codes.size(),
                     root_entry)) {
    result.changes[root_entry].after = StateOf(tree.root_node());
  }
  updater.Finish();
  return result;
}

UpdateWeights DefaultWeights(const octomap::OcTree& tree) {
  return {tree.getProbHitLog(), tree.getProbMissLog()};
}

void CheckWeights(const UpdateWeights& w) {
  if (!std::isfinite(w.hit) || !std::isfinite(w.miss))
    ThrowInvalid("invalid_parameter", "update weights must be finite");
}

}  // namespace

ChangeSet OccupancyMap::InsertPointCloud(const Points3f& points_map, const Eigen::Vector3f& origin_map,
                                         double max_range_m, RecordedScan* record,
                                         const FusionBudget& budget) {
  Tree& tree = *tree_;
  const octomap::point3d origin = CheckedOrigin(tree, origin_map);
  std::vector<uint64_t> endpoints = EndpointCodes(tree, points_map);
  const std::vector<uint64_t> codes = ScanCodes(tree, origin, endpoints, max_range_m, budget.max_ray_voxels);
  // Every updated voxel in unknown space becomes a leaf: refuse before the tree changes.
  if (budget.max_updated_voxels > 0 && codes.size() > budget.max_updated_voxels) {
    throw Error(ErrorCode::kUnprocessable, "too_many_new_leaves",
                "the scan would update " + std::to_string(codes.size()) +
                    " voxels; the limit per request is " + std::to_string(budget.max_updated_voxels));
  }
  const UpdateWeights w = DefaultWeights(tree);
  ChangeSet result = ApplyCodes(tree, codes, w.hit, w.miss);
  if (record != nullptr) {
    record->origin_map = origin_map;
    record->max_range_m = max_range_m;
    record->endpoints = std::move(endpoints);
  }
  return result;
}

ChangeSet OccupancyMap::Replay(const RecordedScan& scan, std::optional<UpdateWeights> weights) {
  if (scan.relative) return Replay(Resolve(scan), weights);
  Tree& tree = *tree_;
  const octomap::point3d origin = CheckedOrigin(tree, scan.origin_map);
  const UpdateWeights w = weights.value_or(DefaultWeights(tree));
  CheckWeights(w);
  return ApplyCodes(tree, ScanCodes(tree, origin, scan.endpoints, scan.max_range_m), w.hit, w.miss);
}

OccupancyMap::PreparedUpdate OccupancyMap::Prepare(const RecordedScan& scan,
                                                   std::optional<UpdateWeights> weights) const {
  if (scan.relative) return Prepare(Resolve(scan), weights);
  const Tree& tree = *tree_;
  const octomap::point3d origin = CheckedOrigin(tree, scan.origin_map);
  PreparedUpdate update;
  update.weights = weights.value_or(DefaultWeights(tree));
  CheckWeights(update.weights);
  update.codes = ScanCodes(tree, origin, scan.endpoints, scan.max_range_m);
  return update;
}

ChangeSet OccupancyMap::ApplyPrepared(const PreparedUpdate& update) {
  return ApplyCodes(*tree_, update.codes, update.weights.hit, update.weights.miss);
}

void ReplayInOrder(OccupancyMap& map, const std::function<void(const EmitRecord& emit)>& produce) {
  const OccupancyMap resolver(map.options());  // shares nothing with `map`
  constexpr size_t kAhead = 3;
  std::mutex mutex;
  std::condition_variable changed;
  std::deque<OccupancyMap::PreparedUpdate> queue;
  bool produced_all = false, stop = false;
  std::exception_ptr failure;
  std::thread producer([&] {
    try {
      produce([&](const RecordedScan& s) {
        OccupancyMap::PreparedUpdate update = resolver.Prepare(s);
        std::unique_lock lock(mutex);
        changed.wait(lock, [&] { return queue.size() < kAhead || stop; });
        if (stop) throw Error(ErrorCode::kInternal, "internal", "replay stopped: the tree update failed");
        queue.push_back(std::move(update));
        changed.notify_all();
      });
    } catch (...) {
      std::lock_guard lock(mutex);
      failure = std::current_exception();
    }
    std::lock_guard lock(mutex);
    produced_all = true;
    changed.notify_all();
  });
  std::exception_ptr own_failure;
  try {
    for (;;) {
      OccupancyMap::PreparedUpdate update;
      {
        std::unique_lock lock(mutex);
        changed.wait(lock, [&] { return !queue.empty() || produced_all; });
        if (queue.empty()) break;
        update = std::move(queue.front());
        queue.pop_front();
        changed.notify_all();
      }
      (void)map.ApplyPrepared(update);
    }
  } catch (...) {
    own_failure = std::current_exception();
    std::lock_guard lock(mutex);
    stop = true;
    changed.notify_all();
  }
  producer.join();
  if (own_failure) std::rethrow_exception(own_failure);
  if (failure) std::rethrow_exception(failure);
}

void ReplayInOrder(OccupancyMap& map, const std::vector<RecordedScan>& scans, const std::function<void()>& check) {
  if (scans.size() < 2) {  // nothing to overlap
    for (const RecordedScan& s : scans) {
      if (check) check();
      (void)map.Replay(s);
    }
    return;
  }
  ReplayInOrder(map, [&](const EmitRecord& emit) {
    for (const RecordedScan& s : scans) {
      if (check) check();
      emit(s);
    }
  });
}

RecordedScan OccupancyMap::Record(const Points3f& points_map, const Eigen::Vector3f& origin_map,
                                  double max_range_m) const {
  CheckedOrigin(*tree_, origin_map);
  RecordedScan record;
  record.origin_map = origin_map;
  record.max_range_m = max_range_m;
  record.endpoints = EndpointCodes(*tree_, points_map);
  return record;
}

RecordedScan OccupancyMap::Resolve(const RecordedScan& scan) const {
  if (!scan.relative) return scan;
  const Pose3 T_map_base = scan.node ? scan.node->T_map_base : Pose3::Identity();
  RecordedScan out = Record(PointsInMap(*scan.relative, T_map_base), OriginInMap(*scan.relative, T_map_base),
                            scan.relative->max_range_m);
  out.node = scan.node;
  return out;
}

ChangeSet OccupancyMap::InsertAsOneCloud(const std::vector<RecordedScan>& scans,
                                         std::optional<UpdateWeights> weights) {
  Tree& tree = *tree_;
  const UpdateWeights w = weights.value_or(DefaultWeights(tree));
  CheckWeights(w);
  std::vector<uint64_t> all;
  for (const RecordedScan& given : scans) {
    const RecordedScan resolved = given.relative ? Resolve(given) : RecordedScan{};
    const RecordedScan& scan = given.relative ? resolved : given;
    const octomap::point3d origin = CheckedOrigin(tree, scan.origin_map);
    const std::vector<uint64_t> codes = ScanCodes(tree, origin, scan.endpoints, scan.max_range_m);
    all.insert(all.end(), codes.begin(), codes.end());
    // Keep the union compact: most voxels are seen by many scans.
    if (all.size() > (size_t{1} << 24)) SortUniqueOccupiedWins(all);
  }
  SortUniqueOccupiedWins(all);
  return ApplyCodes(tree, all, w.hit, w.miss);
}

ChangeSet OccupancyMap::UpdateVoxels(const Points3f& occupied_map, float occupied_log_odds,
                                     const Points3f& free_map, float free_log_odds) {
  Tree& tree = *tree_;
  CheckWeights({occupied_log_odds, free_log_odds});
  std::vector<uint64_t> codes;
  codes.reserve(occupied_map.size() + free_map.size());
  for (uint64_t c : EndpointCodes(tree, occupied_map)) codes.push_back((c << 1) | 1);
  for (uint64_t c : EndpointCodes(tree, free_map)) codes.push_back(c << 1);
  SortUniqueOccupiedWins(codes);
  return ApplyCodes(tree, codes, occupied_log_odds, free_log_odds);
}

std::vector<uint64_t> OccupancyMap::VoxelCodes(const Points3f& points_map) const {
  return EndpointCodes(*tree_, points_map);
}

Eigen::Vector3f OccupancyMap::VoxelCentre(uint64_t morton) const {
  uint16_t k[3];
  MortonDecode(morton, k[0], k[1], k[2]);
  const octomap::point3d p = tree_->keyToCoord(octomap::OcTreeKey(k[0], k[1], k[2]));
  return {p.x(), p.y(), p.z()};
}

}  // namespace mapfuse::core
