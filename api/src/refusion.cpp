#include "refusion.h"

#include <chrono>
#include <condition_variable>
#include <deque>
#include <exception>
#include <mutex>
#include <thread>
#include <cmath>
#include <future>
#include <algorithm>
#include <array>
#include <cstdlib>
#include <set>

#include <nlohmann/json.hpp>

namespace mapfuse::api {
namespace {

using json = nlohmann::json;
using NodeKey = std::pair<std::string, uint64_t>;

[[noreturn]] void ThrowShuttingDown() {
  throw core::Error(core::ErrorCode::kUnavailable, "shutting_down",
                    "the server is shutting down; the correction was not applied (send it again)");
}

std::string KindOf(const std::string& source) {
  const json j = json::parse(source, nullptr, false);
  if (!j.is_object()) return "";
  const auto it = j.find("kind");
  return it != j.end() && it->is_string() ? it->get<std::string>() : "";
}

}  // namespace

Refusion::Refusion(MapService& service, RefusionOptions options) : service_(service), options_(options) {
  worker_ = std::thread([this] { Run(); });
}

Refusion::~Refusion() {
  BeginShutdown();
  if (worker_.joinable()) worker_.join();
}

void Refusion::BeginShutdown() {
  std::map<int64_t, Pending> failed;
  std::deque<std::function<void(bool)>> freezes;
  {
    std::lock_guard lock(mutex_);
    if (stopping_) return;
    stopping_ = true;
    failed.swap(pending_);
    order_.clear();
    freezes.swap(freezes_);
  }
  for (auto& freeze : freezes) freeze(true);  // 503 shutting_down
  wake_.notify_all();
  CorrectionOutcome outcome;
  try {
    ThrowShuttingDown();
  } catch (const core::Error& e) {
    outcome.error = e;
  }
  for (auto& [map_id, pending] : failed) {
    for (auto& [given, done] : pending.waiters) {
      outcome.nodes_given = given;
      done(outcome);
    }
  }
}

void Refusion::Submit(int64_t map_id, std::vector<storage::NodePose> poses,
                      std::function<void(const CorrectionOutcome&)> done) {
  if (poses.empty()) core::ThrowInvalid("invalid_correction", "a correction needs at least one node");
  if (poses.size() > options_.max_nodes_per_correction) {
    throw core::Error(core::ErrorCode::kPayloadTooLarge, "too_many_nodes",
                      "a correction may set at most " + std::to_string(options_.max_nodes_per_correction) +
                          " nodes; this one has " + std::to_string(poses.size()) + " (split it)");
  }
  service_.ThrowIfUnavailable(map_id);
  (void)service_.LatestVersion(map_id);       // 404 map_not_found
  (void)service_.store().FindNodes(map_id, poses);  // 404 node_not_found, before anything is queued
  {
    std::map<NodeKey, core::Pose3> keys;
    for (const auto& p : poses) keys.emplace(NodeKey{p.session, p.node}, p.T_map_base);
    ThrowIfFrozen(map_id, keys);  // 409 session_frozen (checked again when it runs)
  }
  {
    std::lock_guard lock(mutex_);
    if (stopping_) ThrowShuttingDown();
    Pending& pending = pending_[map_id];
    if (pending.poses.size() + poses.size() > options_.max_pending_nodes) {
      throw core::Error(core::ErrorCode::kUnavailable, "refusion_busy",
                        "map " + std::to_string(map_id) + " has " + std::to_string(pending.poses.size()) +
                            " node corrections queued; try again once they are applied");
    }
    if (pending.waiters.empty()) order_.push_back(map_id);
    for (const auto& p : poses) pending.poses[{p.session, p.node}] = p.T_map_base;
    pending.waiters.emplace_back(poses.size(), std::move(done));
  }
  wake_.notify_one();
}

CorrectionOutcome Refusion::Correct(int64_t map_id, std::vector<storage::NodePose> poses) {
  auto promise = std::make_shared<std::promise<CorrectionOutcome>>();
  auto future = promise->get_future();
  Submit(map_id, std::move(poses), [promise](const CorrectionOutcome& o) { promise->set_value(o); });
  return future.get();
}

void Refusion::Run() {
  auto next_sweep = std::chrono::steady_clock::now() + std::chrono::duration<double>(options_.retention_sweep_s);
  for (;;) {
    int64_t map_id = 0;
    Pending job;
    std::function<void(bool)> freeze;
    {
      std::unique_lock lock(mutex_);
      wake_.wait_until(lock, next_sweep, [&] { return stopping_ || !order_.empty() || !freezes_.empty(); });
      if (stopping_) return;
      if (!freezes_.empty()) {
        freeze = std::move(freezes_.front());
        freezes_.pop_front();
      } else if (!order_.empty()) {
        map_id = order_.front();
        order_.pop_front();
        job = std::move(pending_[map_id]);
        pending_.erase(map_id);
      }
    }
    if (freeze) {
      freeze(false);
      continue;
    }
    if (job.waiters.empty()) {  // the sweep's time
      Sweep();
      next_sweep = std::chrono::steady_clock::now() + std::chrono::duration<double>(options_.retention_sweep_s);
      continue;
    }
    CorrectionOutcome outcome;
    const auto started = std::chrono::steady_clock::now();
    try {
      ThrowIfFrozen(map_id, job.poses);
      outcome = Apply(map_id, job.poses);
    } catch (const core::Error& e) {
      outcome.error = e;
    } catch (const std::exception& e) {
      outcome.error = core::Error(core::ErrorCode::kInternal, "internal", "the re-fusion failed", e.what());
    }
    outcome.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - started).count();
    outcome.corrections_merged = job.waiters.size();
    for (auto& [given, done] : job.waiters) {
      CorrectionOutcome mine = outcome;
      mine.nodes_given = given;
      done(mine);
    }
  }
}

void Refusion::ThrowIfFrozen(int64_t map_id, const std::map<NodeKey, core::Pose3>& poses) {
  std::set<std::string> sessions;
  for (const auto& [key, pose] : poses) sessions.insert(key.first);
  for (const std::string& session : sessions) {
    if (service_.store().GetSession(map_id, session).frozen_ms) {
      throw core::Error(core::ErrorCode::kConflict, "session_frozen",
                        "session " + session + " is frozen (its records were compacted by the map's retention "
                                               "policy or a freeze): its poses can no longer change");
    }
  }
}

void Refusion::Sweep() {
  const int64_t now = std::chrono::duration_cast<std::chrono::milliseconds>(
                          std::chrono::system_clock::now().time_since_epoch())
                          .count();
  try {
    for (const auto& [map_id, session] : service_.store().SessionsToFreeze(now)) {
      {
        std::lock_guard lock(mutex_);
        if (stopping_) return;
      }
      if (is_live_ && is_live_(session)) continue;
      try {
        (void)service_.store().FreezeSession(map_id, session);
      } catch (const core::Error&) {
        // the map went away meanwhile, or the store failed: the next sweep tries again
      }
    }
    for (const auto& [map_id, session, last_node] : service_.store().RecordsToCompact()) {
      {
        std::lock_guard lock(mutex_);
        if (stopping_) return;
      }
      try {
        (void)service_.store().CompactRecords(map_id, session, last_node);
      } catch (const core::Error&) {
      }
    }
  } catch (const core::Error&) {
  }
}

storage::FreezeResult Refusion::Freeze(int64_t map_id, const std::string& session) {
  (void)service_.store().GetSession(map_id, session);  // 404 first
  if (is_live_ && is_live_(session)) {
    throw core::Error(core::ErrorCode::kConflict, "session_live",
                      "session " + session + " is still streaming; it can be frozen once it ended");
  }
  auto promise = std::make_shared<std::promise<storage::FreezeResult>>();
  auto future = promise->get_future();
  {
    std::lock_guard lock(mutex_);
    if (stopping_) ThrowShuttingDown();
    freezes_.push_back([this, map_id, session, promise](bool cancelled) {
      try {
        if (cancelled) ThrowShuttingDown();
        promise->set_value(service_.store().FreezeSession(map_id, session));
      } catch (...) {
        promise->set_exception(std::current_exception());
      }
    });
  }
  wake_.notify_one();
  return future.get();
}

CorrectionOutcome Refusion::Apply(int64_t map_id, const std::map<NodeKey, core::Pose3>& poses) {
  storage::Store& store = service_.store();
  CorrectionOutcome out;
  std::vector<storage::NodePose> wanted;
  wanted.reserve(poses.size());
  for (const auto& [key, pose] : poses) wanted.push_back({key.first, key.second, 0, pose});
  const std::vector<storage::NodePose> stored = store.FindNodes(map_id, wanted);
  std::vector<storage::NodePose> moved;
  std::map<NodeKey, core::Pose3> moves;
  for (size_t i = 0; i < wanted.size(); ++i) {
    const double dt = (stored[i].T_map_base.translation() - wanted[i].T_map_base.translation()).norm();
    const Eigen::AngleAxisd turn(Eigen::Quaterniond(stored[i].T_map_base.linear().transpose() *
                                                    wanted[i].T_map_base.linear()));
    const double angle = std::abs(turn.angle());
    // Within 1 nm and 1 nrad of the stored pose is no move (a trajectory read as text and sent back).
    if (dt <= 1e-9 && angle <= 1e-9) continue;
    out.max_translation_m = std::max(out.max_translation_m, dt);
    out.max_rotation_rad = std::max(out.max_rotation_rad, angle);
    storage::NodePose m = wanted[i];
    m.stamp_ns = stored[i].stamp_ns;
    moved.push_back(m);
    moves.emplace(NodeKey{m.session, m.node}, m.T_map_base);
  }
  out.nodes_moved = moved.size();
  // Nodes older than the map's keep_last_frames were compacted: they cannot move any more.
  if (const auto compacted = store.NodesWithoutRecords(map_id, moved); !compacted.empty()) {
    throw core::Error(core::ErrorCode::kConflict, "node_frozen",
                      "node " + std::to_string(compacted.front().node) + " of session " + compacted.front().session +
                          " (and " + std::to_string(compacted.size() - 1) +
                          " more) is older than the map's retention keeps movable (keep_last_frames)");
  }
  const uint64_t head = service_.LatestVersion(map_id);
  out.version = head;
  if (moved.empty()) return out;
  const std::optional<uint64_t> earliest = store.EarliestVersionOfNodes(map_id, moved);

  // Replays the history (from, to] onto `map` at the current poses, moved nodes at their new ones.
  auto replay = [&](core::OccupancyMap& map, uint64_t from, uint64_t to) {
    if (to < from) return;
    std::set<uint64_t> logged;  // versions that must have records
    for (const storage::VersionRecord& v : store.ListVersions(map_id, from, to)) {
      const std::string kind = KindOf(v.source);
      if (kind == "stream" || kind == "scan") {
        logged.insert(v.version);
      } else if (kind != "refusion") {
        throw core::Error(core::ErrorCode::kConflict, "refusion_conflict",
                          "version " + std::to_string(v.version) + " (kind '" + kind +
                              "') lies after the moved frames; a re-fusion replays recorded measurements only and "
                              "would drop it (re-import or merge again after correcting; docs/refusion.md)");
      }
    }
    // Two stages (core::ReplayInOrder): a helper reads, resolves and ray-casts the next records
    // while this thread updates the tree; in order, so exactly the sequential replay.
    core::ReplayInOrder(map, [&](const core::EmitRecord& emit) {
      store.ForEachRecord(map_id, from, to, [&](const core::RecordedScan& record, uint64_t version) {
        {
          std::lock_guard lock(mutex_);
          if (stopping_) ThrowShuttingDown();
        }
        logged.erase(version);
        ++out.frames_replayed;
        const auto it = record.relative && record.node ? moves.find({record.node->session, record.node->node})
                                                       : moves.end();
        if (it == moves.end()) {
          emit(record);
          return;
        }
        core::RecordedScan at_new = record;
        at_new.node->T_map_base = it->second;
        ++out.frames_moved;
        try {
          emit(at_new);
        } catch (const core::Error& e) {
          if (e.reason() != "out_of_bounds") throw;
          throw core::Error(core::ErrorCode::kUnprocessable, "correction_out_of_bounds",
                            "at its corrected pose node " + std::to_string(record.node->node) + " of session " +
                                record.node->session + " puts points outside the map's volume");
        }
      });
    });
    if (!logged.empty()) {
      throw core::Error(core::ErrorCode::kConflict, "refusion_conflict",
                        "version " + std::to_string(*logged.begin()) +
                            " has no recorded measurements (written before schema 2); it cannot be replayed");
    }
  };

  std::string source_text;
  std::optional<core::OccupancyMap> rebuilt;
  const auto rebuild_started = std::chrono::steady_clock::now();
  if (earliest) {
    out.from_version = *earliest - 1;
    rebuilt.emplace(service_.BuildAt(map_id, out.from_version));
    replay(*rebuilt, *earliest, head);
  }
  const auto commit_started = std::chrono::steady_clock::now();
  out.rebuild_seconds = std::chrono::duration<double>(commit_started - rebuild_started).count();
  const auto result = service_.Modify(
      map_id, source_text,
      [&](core::OccupancyMap& map) -> core::ChangeSet {
        const uint64_t now = service_.LatestVersion(map_id);
        // Frames committed while the rebuild ran: replayed too, so they are in the result.
        if (rebuilt && now > head) replay(*rebuilt, head + 1, now);
        json per_session = json::object();
        for (const auto& m : moved) per_session[m.session] = per_session.value(m.session, 0) + 1;
        source_text = json{{"kind", "refusion"},
                           {"from_version", out.from_version},
                           {"nodes_moved", out.nodes_moved},
                           {"sessions", per_session},
                           {"max_translation_m", out.max_translation_m},
                           {"max_rotation_deg", out.max_rotation_rad * 180.0 / M_PI},
                           {"frames_replayed", out.frames_replayed},
                           {"frames_moved", out.frames_moved}}
                          .dump();
        if (!rebuilt) return {};
        core::ChangeSet changes = map.DiffTo(*rebuilt);
        map.Apply(changes);
        return changes;
      },
      nullptr, &moved);
  out.commit_seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - commit_started).count();
  out.version = result.version;
  out.created_version = result.created_version;
  out.changed_leaves = result.changed_leaves;
  return out;
}

}  // namespace mapfuse::api

namespace mapfuse::api {
namespace {

core::Pose3 PoseOf(const json& v, const std::string& where) {
  if (!v.is_array() || v.size() != 7) core::ThrowInvalid("invalid_pose", where + " must be [tx, ty, tz, qx, qy, qz, qw]");
  std::array<double, 7> a{};
  for (size_t i = 0; i < 7; ++i) {
    if (!v[i].is_number()) core::ThrowInvalid("invalid_pose", where + " must hold 7 numbers");
    a[i] = v[i].get<double>();
  }
  return core::PoseFromArray(a);  // invalid_pose for NaN, inf or a zero quaternion
}

}  // namespace

void ParseCorrectionEntries(const json& entries, const std::string& session, std::vector<storage::NodePose>& by_node,
                            std::vector<StampedPose>& by_stamp) {
  if (!entries.is_array()) core::ThrowInvalid("invalid_correction", "nodes must be an array");
  for (size_t i = 0; i < entries.size(); ++i) {
    const json& e = entries[i];
    const std::string where = "nodes[" + std::to_string(i) + "]";
    if (!e.is_object()) core::ThrowInvalid("invalid_correction", where + " must be an object");
    for (const auto& [key, value] : e.items()) {
      if (key != "node" && key != "stamp_ns" && key != "stamp" && key != "T_map_base") {
        core::ThrowInvalid("unknown_field", where + " has an unknown field '" + key + "'");
      }
    }
    const auto pose = e.find("T_map_base");
    if (pose == e.end()) core::ThrowInvalid("invalid_correction", where + " needs T_map_base");
    const core::Pose3 T = PoseOf(*pose, where + ".T_map_base");
    const int keys = int(e.contains("node")) + int(e.contains("stamp_ns")) + int(e.contains("stamp"));
    if (keys != 1) core::ThrowInvalid("invalid_correction", where + " needs exactly one of node, stamp_ns, stamp");
    if (e.contains("node")) {
      if (!e["node"].is_number_unsigned()) core::ThrowInvalid("invalid_correction", where + ".node must be a node id");
      by_node.push_back({session, e["node"].get<uint64_t>(), 0, T});
    } else if (e.contains("stamp_ns")) {
      if (!e["stamp_ns"].is_number_integer()) core::ThrowInvalid("invalid_correction", where + ".stamp_ns must be an integer");
      by_stamp.push_back({e["stamp_ns"].get<int64_t>(), T});
    } else {
      if (!e["stamp"].is_number()) core::ThrowInvalid("invalid_correction", where + ".stamp must be seconds");
      const double s = e["stamp"].get<double>();
      if (!std::isfinite(s) || std::abs(s) > 9.2e9) core::ThrowInvalid("invalid_correction", where + ".stamp is out of range");
      by_stamp.push_back({static_cast<int64_t>(std::llround(s * 1e9)), T});
    }
  }
}

std::vector<StampedPose> ParseTum(const std::string& text) {
  std::vector<StampedPose> out;
  size_t line_no = 0;
  for (size_t at = 0; at < text.size();) {
    size_t eol = text.find('\n', at);
    if (eol == std::string::npos) eol = text.size();
    std::string line = text.substr(at, eol - at);
    at = eol + 1;
    ++line_no;
    const size_t first = line.find_first_not_of(" \t\r");
    if (first == std::string::npos || line[first] == '#') continue;
    double v[8];
    int n = 0;
    const char* p = line.c_str();
    for (char* end = nullptr; n < 8; ++n, p = end) {
      v[n] = std::strtod(p, &end);  // skips leading blanks
      if (end == p) break;
    }
    while (*p == ' ' || *p == '\t' || *p == '\r') ++p;
    if (n != 8 || *p != '\0') {
      core::ThrowInvalid("invalid_correction",
                         "TUM line " + std::to_string(line_no) + " must be 'timestamp tx ty tz qx qy qz qw'");
    }
    if (!std::isfinite(v[0]) || std::abs(v[0]) > 9.2e9) {
      core::ThrowInvalid("invalid_correction", "TUM line " + std::to_string(line_no) + ": bad timestamp");
    }
    out.push_back({static_cast<int64_t>(std::llround(v[0] * 1e9)),
                   core::PoseFromArray({v[1], v[2], v[3], v[4], v[5], v[6], v[7]})});
  }
  return out;
}

void MatchStamps(storage::Store& store, int64_t map_id, const std::string& session,
                 const std::vector<StampedPose>& stamped, double tolerance_s, std::vector<storage::NodePose>& out) {
  if (stamped.empty()) return;
  if (!(tolerance_s >= 0 && tolerance_s <= 10)) core::ThrowInvalid("invalid_parameter", "stamp_tolerance_s must be in [0, 10]");
  std::vector<storage::NodePose> nodes = store.LoadTrajectory(map_id, session);
  std::sort(nodes.begin(), nodes.end(), [](const auto& a, const auto& b) { return a.stamp_ns < b.stamp_ns; });
  const auto tolerance_ns = static_cast<int64_t>(tolerance_s * 1e9);
  std::set<uint64_t> taken;
  for (const StampedPose& s : stamped) {
    auto it = std::lower_bound(nodes.begin(), nodes.end(), s.stamp_ns,
                               [](const storage::NodePose& n, int64_t stamp) { return n.stamp_ns < stamp; });
    const storage::NodePose* best = nullptr;
    for (auto c : {it, it == nodes.begin() ? nodes.end() : std::prev(it)}) {
      if (c == nodes.end()) continue;
      if (best == nullptr || std::llabs(c->stamp_ns - s.stamp_ns) < std::llabs(best->stamp_ns - s.stamp_ns)) best = &*c;
    }
    if (best == nullptr || std::llabs(best->stamp_ns - s.stamp_ns) > tolerance_ns) {
      throw core::Error(core::ErrorCode::kUnprocessable, "stamp_not_matched",
                        "no node of session " + session + " within " + std::to_string(tolerance_s) + " s of stamp " +
                            std::to_string(s.stamp_ns) + " ns");
    }
    // Several nodes may share a stamp (frames of several sensors): each gets the pose.
    for (auto c = std::lower_bound(nodes.begin(), nodes.end(), best->stamp_ns,
                                   [](const storage::NodePose& n, int64_t stamp) { return n.stamp_ns < stamp; });
         c != nodes.end() && c->stamp_ns == best->stamp_ns; ++c) {
      if (!taken.insert(c->node).second) {
        core::ThrowInvalid("ambiguous_stamp", "two poses of the correction match node " + std::to_string(c->node) +
                                                  " of session " + session);
      }
      out.push_back({session, c->node, c->stamp_ns, s.T_map_base});
    }
  }
}

json OutcomeJson(const CorrectionOutcome& o) {
  return {{"version", o.version},
          {"created_version", o.created_version},
          {"changed_leaves", o.changed_leaves},
          {"nodes_given", o.nodes_given},
          {"nodes_moved", o.nodes_moved},
          {"max_translation_m", o.max_translation_m},
          {"max_rotation_deg", o.max_rotation_rad * 180.0 / M_PI},
          {"from_version", o.from_version},
          {"frames_replayed", o.frames_replayed},
          {"frames_moved", o.frames_moved},
          {"corrections_merged", o.corrections_merged},
          {"seconds", o.seconds},
          {"rebuild_seconds", o.rebuild_seconds},
          {"commit_seconds", o.commit_seconds}};
}

}  // namespace mapfuse::api
