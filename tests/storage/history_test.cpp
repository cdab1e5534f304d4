// Tests of the history's shape (storage/include/mapfuse/storage/history.h): where the snapshot
// policy puts snapshots, and that Store::LoadDiff / LoadState, which compose through them, give
// exactly the change set of the two states whatever path they take. Values only, no timing.
#include "mapfuse/storage/history.h"

#include <gtest/gtest.h>
#include <sqlite3.h>
#include <unistd.h>

#include <cstdlib>
#include <filesystem>
#include <map>
#include <random>
#include <string>
#include <vector>

#include "mapfuse/core/change_set.h"
#include "mapfuse/core/error.h"
#include "mapfuse/storage/store.h"
#include "testing/exec_sql.h"
#include "testing/temp_dir.h"

namespace mapfuse::storage {
namespace {

constexpr double kResolutionM = 0.05;
constexpr int64_t kTimeMs = 1'700'000'000'000;
constexpr const char* kSource = R"({"kind":"scan"})";

// ---- the policy, as a function ----------------------------------------------------------------

TEST(SnapshotPolicyTest, RatioRuleCountsLeavesAndVersions) {
  const SnapshotPolicy policy;  // ratio 0.5, 64 leaves per change set, no absolute rule
  // 10 000 leaves: due once leaves + 64 per version reach 5 000.
  EXPECT_TRUE(
      SnapshotDue(policy, {.versions = 3, .changed_leaves = 4000}, 744, 10'000));  // 4744 + 4 * 64 = 5000
  EXPECT_FALSE(SnapshotDue(policy, {.versions = 3, .changed_leaves = 4000}, 743, 10'000));  // 4999
  // One-leaf change sets on a large map: the per-version cost alone makes one due, at the 7 693rd.
  EXPECT_FALSE(SnapshotDue(policy, {.versions = 7691, .changed_leaves = 7691}, 1, 1'000'000));  // 7692 * 65
  EXPECT_TRUE(SnapshotDue(policy, {.versions = 7692, .changed_leaves = 7692}, 1, 1'000'000));   // 7693 * 65
}

TEST(SnapshotPolicyTest, AbsoluteRuleAloneIsTheOldCadence) {
  SnapshotPolicy old;
  old.history_ratio = 0;
  old.version_cost_leaves = 0;
  old.every_changed_leaves = 2'000'000;
  EXPECT_FALSE(SnapshotDue(old, {.versions = 100'000, .changed_leaves = 1'999'000}, 999, 10));
  EXPECT_TRUE(SnapshotDue(old, {.versions = 1, .changed_leaves = 1'999'000}, 1000, 50'000'000));
}

TEST(SnapshotPolicyTest, EitherRuleMakesOneDue) {
  SnapshotPolicy both;
  both.every_changed_leaves = 1000;
  EXPECT_TRUE(SnapshotDue(both, {.versions = 0, .changed_leaves = 0}, 1000, 1'000'000));  // absolute
  EXPECT_TRUE(SnapshotDue(both, {.versions = 0, .changed_leaves = 0}, 10, 100));          // 74 >= 50
  EXPECT_FALSE(SnapshotDue(both, {.versions = 0, .changed_leaves = 0}, 10, 1000));        // 74 < 500
}

/// Where snapshots land along a history of `versions` change sets of `changed` leaves each on a map
/// that starts with `initial` leaves at version 1 (whose change set creates them).
std::vector<uint64_t> Placement(const SnapshotPolicy& policy, uint64_t initial, uint64_t changed,
                                uint64_t versions) {
  std::vector<uint64_t> out;
  HistorySinceSnapshot since;
  for (uint64_t v = 1; v <= versions; ++v) {
    const uint64_t leaves = v == 1 ? initial : changed;
    if (SnapshotDue(policy, since, leaves, initial)) {
      out.push_back(v);
      since = {.snapshot_version = v};
    } else {
      since.versions += 1;
      since.changed_leaves += leaves;
    }
  }
  return out;
}

TEST(SnapshotPolicyTest, PlacementAlongAHistory) {
  const SnapshotPolicy policy;
  // 10 000 leaves, 936 changed per version: 1 000 of work each, a snapshot every 5 after the first
  // (version 1 creates the map: its change set alone is the whole map's work).
  EXPECT_EQ(Placement(policy, 10'000, 936, 21), (std::vector<uint64_t>{1, 6, 11, 16, 21}));
  // The rule before schema 5 on the same history: one snapshot in 21 versions (its 2 M never reached).
  SnapshotPolicy old{.history_ratio = 0, .version_cost_leaves = 0, .every_changed_leaves = 2'000'000};
  EXPECT_TRUE(Placement(old, 10'000, 936, 21).empty());
  // 1 M leaves, 100 changed per version: 164 of work each, a snapshot every 3 049 versions.
  const auto sparse = Placement(policy, 1'000'000, 100, 10'000);
  EXPECT_EQ(sparse, (std::vector<uint64_t>{1, 3050, 6099, 9148}));
}

// ---- the store: a consistent synthetic history ------------------------------------------------

using testing::TempDir;

void Exec(const std::string& path, const std::string& sql) { testing::ExecSql(path, sql); }

using State = std::map<uint64_t, float>;  // packed address -> log-odds of the leaf there

core::ChangeSet AsSnapshot(const State& state) {
  core::ChangeSet set;
  for (const auto& [packed, value] : state)
    set.changes.push_back({core::NodeAddress::FromPacked(packed), {}, {true, value}});
  return set;
}

/// The change set that turns `a` into `b` (the definition LoadDiff must meet).
core::ChangeSet Between(const State& a, const State& b) {
  State all = a;
  all.insert(b.begin(), b.end());
  core::ChangeSet set;
  for (const auto& [packed, unused] : all) {
    (void)unused;
    const auto x = a.find(packed), y = b.find(packed);
    const core::LeafState before = x == a.end() ? core::LeafState{} : core::LeafState{true, x->second};
    const core::LeafState after = y == b.end() ? core::LeafState{} : core::LeafState{true, y->second};
    if (!(before == after)) set.changes.push_back({core::NodeAddress::FromPacked(packed), before, after});
  }
  return set;
}

/// Builds a map's history the way MapService commits: each version's change set against the
/// current state, a snapshot whenever Store::SnapshotDue says so. states[v] is the map at v.
class HistoryTest : public ::testing::Test {
 protected:
  static constexpr uint64_t kAddresses = 4000;  ///< the pool of leaf positions the history touches

  StoreOptions Options() const {
    StoreOptions o;
    o.path = dir_.File("maps.db");
    o.sync = SyncMode::kNormal;
    return o;
  }

  /// One version: `count` positions of the pool set, updated or removed.
  core::ChangeSet Step(State& state, size_t count) {
    std::map<uint64_t, core::LeafChange> changes;
    std::uniform_int_distribution<uint64_t> position(0, kAddresses - 1);
    std::uniform_int_distribution<int> kind(0, 9);
    while (changes.size() < count) {
      const uint64_t packed = core::NodeAddress{position(rng_) * 8, core::kTreeDepth}.Packed();
      if (changes.count(packed)) continue;
      const auto it = state.find(packed);
      core::LeafChange c{core::NodeAddress::FromPacked(packed), {}, {}};
      if (it != state.end()) c.before = {true, it->second};
      if (kind(rng_) > 1 || it == state.end())
        c.after = {true, static_cast<float>(kind(rng_)) * 0.25f - 1.0f};
      if (c.before == c.after) continue;
      changes.emplace(packed, c);
    }
    core::ChangeSet set;
    for (auto& [packed, c] : changes) {
      if (c.after.is_leaf)
        state[packed] = c.after.log_odds;
      else
        state.erase(packed);
      set.changes.push_back(c);
    }
    return set;
  }

  /// Commits `versions` versions of mostly `small` changes, the first one large.
  void BuildHistory(Store& store, uint64_t versions, size_t small) {
    map_ = store.CreateMap("h", kResolutionM, {}).id;
    states_.assign(1, State{});
    for (uint64_t v = 1; v <= versions; ++v) {
      State state = states_.back();
      const core::ChangeSet changes = Step(state, v == 1 ? 2000 : small);
      const bool due = store.SnapshotDue(map_, changes.size(), state.size());
      const core::ChangeSet snapshot = due ? AsSnapshot(state) : core::ChangeSet{};
      store.CommitVersion(map_, v, kTimeMs, kSource, changes, due ? &snapshot : nullptr);
      if (due) snapshots_.push_back(v);
      states_.push_back(std::move(state));
    }
  }

  /// Checks LoadDiff against the states for these pairs, and the plan's cost against the bound.
  void ExpectExact(Store& store, const std::vector<std::pair<uint64_t, uint64_t>>& pairs) {
    const uint64_t k = Options().snapshots.version_cost_leaves;
    for (const auto& [from, to] : pairs) {
      ASSERT_EQ(store.LoadDiff(map_, from, to), Between(states_[from], states_[to])) << from << " -> " << to;
      // Never more than materialising both ends from their snapshots (2 x leaves each, history.h).
      const HistoryPlan plan = store.PlanDiff(map_, from, to);
      EXPECT_LE(plan.cost_leaves, 2 * (states_[from].size() + states_[to].size()) + 4 * k)
          << from << " -> " << to;
    }
  }

  TempDir dir_;
  std::mt19937_64 rng_{7};
  int64_t map_ = 0;
  std::vector<State> states_;
  std::vector<uint64_t> snapshots_;
};

TEST_F(HistoryTest, EveryPastVersionIsExactAndBoundedByItsSize) {
  Store store(Options());
  BuildHistory(store, 300, 40);
  ASSERT_GE(snapshots_.size(), 5u);
  const uint64_t k = Options().snapshots.version_cost_leaves;
  for (uint64_t v = 0; v < states_.size(); ++v) {
    ASSERT_EQ(store.LoadState(map_, v), AsSnapshot(states_[v])) << v;
    // (1 + 2 * ratio) x the leaves of the version, plus one change set's fixed cost.
    EXPECT_LE(store.PlanDiff(map_, 0, v).cost_leaves, 2 * states_[v].size() + k) << v;
  }
}

TEST_F(HistoryTest, DiffsBetweenAnyPairAreExact) {
  Store store(Options());
  BuildHistory(store, 300, 40);
  std::vector<std::pair<uint64_t, uint64_t>> pairs = {{1, 299}, {299, 1}, {5, 6},  {6, 5},
                                                      {0, 150}, {150, 0}, {2, 3},  {120, 121},
                                                      {1, 300}, {300, 2}, {0, 300}};
  for (const uint64_t s : snapshots_) pairs.insert(pairs.end(), {{s, s + 1 <= 300 ? s + 1 : s}, {s - 1, s}});
  std::uniform_int_distribution<uint64_t> version(0, 300);
  for (int i = 0; i < 60; ++i) pairs.emplace_back(version(rng_), version(rng_));
  ExpectExact(store, pairs);
}

TEST_F(HistoryTest, FarApartVersionsGoThroughSnapshotsNearTheirEnds) {
  Store store(Options());
  BuildHistory(store, 300, 40);
  const HistoryPlan plan = store.PlanDiff(map_, 2, 298);
  EXPECT_FALSE(plan.fallback);
  EXPECT_NE(plan.via_from, plan.via_to);  // a jump between two states
  // Each end reaches its snapshot along no more change sets than lie between two snapshots.
  uint64_t widest_gap = 0;
  for (size_t i = 1; i < snapshots_.size(); ++i)
    widest_gap = std::max(widest_gap, snapshots_[i] - snapshots_[i - 1]);
  widest_gap = std::max(widest_gap, 300 - snapshots_.back());
  EXPECT_LE(plan.change_sets, 2 * widest_gap);
  EXPECT_LT(plan.change_sets, 296u / 4);
  // Neighbours stay on the plain chain.
  const HistoryPlan near = store.PlanDiff(map_, 150, 151);
  EXPECT_EQ(near.via_from, 150u);
  EXPECT_EQ(near.via_to, 150u);
  EXPECT_EQ(near.change_sets, 1u);
}

TEST_F(HistoryTest, ReopenedStoreGivesTheSameBytes) {
  std::vector<std::string> before;
  const std::vector<std::pair<uint64_t, uint64_t>> pairs = {{3, 250}, {250, 3}, {0, 123}, {77, 78}};
  {
    Store store(Options());
    BuildHistory(store, 260, 40);
    for (const auto& [from, to] : pairs) before.push_back(core::Encode(store.LoadDiff(map_, from, to)));
  }
  Store store(Options());
  for (size_t i = 0; i < pairs.size(); ++i) {
    EXPECT_EQ(core::Encode(store.LoadDiff(map_, pairs[i].first, pairs[i].second)), before[i]);
  }
  const HistorySinceSnapshot since = store.HistorySinceLastSnapshot(map_);
  EXPECT_EQ(since.snapshot_version, snapshots_.back());
  EXPECT_EQ(since.versions, 260 - snapshots_.back());
  EXPECT_EQ(since.changed_leaves, store.ChangedLeavesSinceSnapshot(map_));
}

TEST_F(HistoryTest, SchemaFourDatabaseGetsItsIndexBuilt) {
  {
    Store store(Options());
    BuildHistory(store, 120, 40);
  }
  // What a schema-4 database is: the same without the history index.
  Exec(Options().path, "DROP TABLE session_grids; DROP TABLE version_index; PRAGMA user_version = 4;");
  Store store(Options());
  EXPECT_EQ(store.SchemaVersion(), 6);
  const HistorySinceSnapshot since = store.HistorySinceLastSnapshot(map_);
  EXPECT_EQ(since.snapshot_version, snapshots_.back());
  EXPECT_EQ(since.changed_leaves, store.ChangedLeavesSinceSnapshot(map_));
  EXPECT_FALSE(store.PlanDiff(map_, 1, 119).fallback);
  ExpectExact(store, {{1, 119}, {119, 1}, {0, 60}, {30, 31}});
  // New versions extend the rebuilt index.
  State state = states_.back();
  const core::ChangeSet changes = Step(state, 40);
  store.CommitVersion(map_, 121, kTimeMs, kSource, changes, nullptr);
  states_.push_back(state);
  ExpectExact(store, {{1, 121}, {121, 0}});
}

TEST_F(HistoryTest, IncompleteIndexFallsBackToThePlainChain) {
  {
    Store store(Options());
    BuildHistory(store, 80, 40);
  }
  Exec(Options().path, "DELETE FROM version_index WHERE version = 40");
  Store store(Options());
  const HistoryPlan plan = store.PlanDiff(map_, 40, 79);
  EXPECT_TRUE(plan.fallback);
  EXPECT_EQ(plan.change_sets, 39u);
  ExpectExact(store, {{40, 79}, {79, 40}, {0, 40}, {2, 78}});
  EXPECT_EQ(store.HistorySinceLastSnapshot(map_).changed_leaves, store.ChangedLeavesSinceSnapshot(map_));
}

TEST_F(HistoryTest, DeletingTheMapDropsItsIndex) {
  Store store(Options());
  BuildHistory(store, 20, 40);
  store.DeleteMap(map_);
  sqlite3* db = nullptr;
  ASSERT_EQ(sqlite3_open(Options().path.c_str(), &db), SQLITE_OK);
  sqlite3_stmt* stmt = nullptr;
  ASSERT_EQ(sqlite3_prepare_v2(db, "SELECT COUNT(*) FROM version_index", -1, &stmt, nullptr), SQLITE_OK);
  ASSERT_EQ(sqlite3_step(stmt), SQLITE_ROW);
  EXPECT_EQ(sqlite3_column_int64(stmt, 0), 0);
  sqlite3_finalize(stmt);
  sqlite3_close(db);
}

TEST_F(HistoryTest, VersionsPastTheHeadAreNotFound) {
  Store store(Options());
  BuildHistory(store, 5, 10);
  for (const auto& [from, to] : std::vector<std::pair<uint64_t, uint64_t>>{{0, 6}, {6, 0}, {3, 9}}) {
    try {
      (void)store.LoadDiff(map_, from, to);
      ADD_FAILURE() << from << " -> " << to << " did not throw";
    } catch (const core::Error& e) {
      EXPECT_EQ(e.reason(), "version_not_found");
    }
  }
}

}  // namespace
}  // namespace mapfuse::storage
