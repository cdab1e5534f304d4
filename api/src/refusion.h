// Private: pose corrections and the re-fusion they cause (docs/refusion.md). A correction sets the
// poses of trajectory nodes; the map is rebuilt from the version before the earliest moved frame by
// replaying every later record in its original order at the current poses (exactly a fresh fusion of
// the same records), off the map's commit lock; then, under it, the frames committed meanwhile are
// replayed too and the difference is committed as one version (source kind "refusion") together
// with the new poses. Corrections for a map that arrive while one runs coalesce into the next run.
#pragma once

#include <condition_variable>
#include <cstdint>
#include <deque>
#include <functional>
#include <map>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include "mapfuse/core/error.h"
#include "map_service.h"

namespace mapfuse::api {

struct RefusionOptions {
  size_t max_nodes_per_correction = 200'000;  ///< over it: 413 "too_many_nodes"
  size_t max_pending_nodes = 1'000'000;       ///< per map, queued: 503 "refusion_busy"
  double retention_sweep_s = 30;              ///< how often maps' retention policies are applied
};

struct CorrectionOutcome {
  uint64_t version = 0;  ///< the map's version with the correction in it
  bool created_version = false;
  uint64_t changed_leaves = 0;
  size_t nodes_given = 0;
  size_t nodes_moved = 0;
  double max_translation_m = 0;
  double max_rotation_rad = 0;
  uint64_t from_version = 0;     ///< the rebuild started after this version
  size_t frames_replayed = 0;    ///< every record replayed (moved or not)
  size_t frames_moved = 0;       ///< records hanging from moved nodes
  size_t corrections_merged = 1; ///< corrections applied in this run (coalesced)
  double seconds = 0;
  double rebuild_seconds = 0;  ///< of which: the replay off the commit lock
  double commit_seconds = 0;   ///< of which: under the lock (catch-up, diff, commit)
  std::optional<core::Error> error;  ///< set if the correction was not applied
};

/// Thread safe. One worker thread runs the re-fusions of all maps, one at a time.
class Refusion {
 public:
  Refusion(MapService& service, RefusionOptions options = {});
  ~Refusion();
  Refusion(const Refusion&) = delete;
  Refusion& operator=(const Refusion&) = delete;

  /// Validates (finite poses, known nodes of this map, sizes; throws core::Error before queueing)
  /// and queues the correction; `done` is called from the worker once its version is committed, or
  /// with `error` set.
  void Submit(int64_t map_id, std::vector<storage::NodePose> poses, std::function<void(const CorrectionOutcome&)> done);
  /// Submit and wait.
  CorrectionOutcome Correct(int64_t map_id, std::vector<storage::NodePose> poses);

  /// Freezes an ended session (storage::Store::FreezeSession) on the worker, so that no re-fusion
  /// runs meanwhile; waits for it. Throws 409 "session_live" for a session still streaming (per
  /// `is_live`), kNotFound "session_not_found".
  storage::FreezeResult Freeze(int64_t map_id, const std::string& session);
  /// Tells whether a session is still streaming (StreamHub); sessions it calls live never freeze.
  void SetLiveCheck(std::function<bool(const std::string&)> is_live) { is_live_ = std::move(is_live); }

  /// Stops taking corrections; queued ones fail with 503 "shutting_down"; the running one finishes.
  void BeginShutdown();

 private:
  struct Pending {
    std::map<std::pair<std::string, uint64_t>, core::Pose3> poses;  ///< later corrections win
    std::vector<std::pair<size_t, std::function<void(const CorrectionOutcome&)>>> waiters;  ///< (nodes given, done)
  };
  void Run();
  void Sweep();  // the worker: freezes what the maps' retention policies say is due
  void ThrowIfFrozen(int64_t map_id, const std::map<std::pair<std::string, uint64_t>, core::Pose3>& poses);
  CorrectionOutcome Apply(int64_t map_id, const std::map<std::pair<std::string, uint64_t>, core::Pose3>& poses);

  MapService& service_;
  const RefusionOptions options_;
  std::mutex mutex_;
  std::condition_variable wake_;
  std::map<int64_t, Pending> pending_;  ///< by map; guarded by mutex_
  std::deque<int64_t> order_;           ///< maps in the order their first correction came
  std::deque<std::function<void(bool cancelled)>> freezes_;  ///< guarded by mutex_, run before corrections
  std::function<bool(const std::string&)> is_live_;
  bool stopping_ = false;
  std::thread worker_;
};

}  // namespace mapfuse::api

#include <nlohmann/json_fwd.hpp>

namespace mapfuse::api {

/// A pose given by stamp, to be matched against a session's nodes.
struct StampedPose {
  int64_t stamp_ns = 0;
  core::Pose3 T_map_base;
};

/// Parses the entries of a correction for `session` (docs/refusion.md): each {"node": N,
/// "T_map_base": [7]} or {"stamp_ns": S | "stamp": seconds, "T_map_base": [7]}. Throws 400
/// "invalid_correction" / "invalid_pose".
void ParseCorrectionEntries(const nlohmann::json& entries, const std::string& session,
                            std::vector<storage::NodePose>& by_node, std::vector<StampedPose>& by_stamp);
/// TUM text ("timestamp tx ty tz qx qy qz qw" per line, '#' comments): poses by stamp.
std::vector<StampedPose> ParseTum(const std::string& text);
/// Matches stamped poses to the session's nodes (nearest stamp within tolerance_s); 422
/// "stamp_not_matched" for one without a node that close, 400 "ambiguous_stamp" when two match
/// the same node.
void MatchStamps(storage::Store& store, int64_t map_id, const std::string& session,
                 const std::vector<StampedPose>& stamped, double tolerance_s, std::vector<storage::NodePose>& out);
/// The JSON answer for an outcome (no error).
nlohmann::json OutcomeJson(const CorrectionOutcome& outcome);

}  // namespace mapfuse::api
