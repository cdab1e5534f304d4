// Private: streaming sessions (docs/protocol.md). Each session has its own worker thread that turns
// frames into points in the map frame, fuses them in batches through MapService::Modify (one
// version per commit) and acknowledges every frame with the version that holds it.
#pragma once

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <deque>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <set>
#include <string>
#include <thread>
#include <vector>

#include <nlohmann/json_fwd.hpp>

#include "mapfuse/api/metrics.h"
#include "mapfuse/api/stream.h"
#include "mapfuse/core/filters.h"
#include "mapfuse/core/pose.h"
#include "mapfuse/core/sensor.h"
#include "map_service.h"
#include "rbpf_pose_source.h"
#include "rgbd_slam_pose_source.h"
#include "stream_codec.h"
#include "trajectory.h"

namespace mapfuse::api {

struct CorrectionOutcome;  // refusion.h

enum class PoseSource { kClient, kOdometry, kRbpf, kRgbdSlam };
enum class SensorType { kDepth, kLaser, kCloud, kColor };

struct SensorConfig {
  uint16_t id = 0;
  SensorType type = SensorType::kCloud;
  std::string name;
  core::Pose3 T_base_sensor = core::Pose3::Identity();
  core::CameraIntrinsics intrinsics;
  bool has_intrinsics = false;
  double min_range_m = 0.0;
  double max_range_m = 0.0;  ///< 0: none
};

struct SessionConfig {
  std::string robot;
  PoseSource pose_source = PoseSource::kClient;
  core::Pose3 T_map_odom = core::Pose3::Identity();
  std::optional<RbpfSourceConfig> rbpf;  ///< pose_source rbpf: the filter's options and initial_pose
  uint16_t rbpf_laser = 0;               ///< pose_source rbpf: the laser sensor the filter reads
  std::optional<RgbdSlamSourceConfig> rgbd_slam;  ///< pose_source rgbd_slam: the tracker's options
  uint16_t slam_depth = 0;                        ///< pose_source rgbd_slam: its depth sensor
  std::map<uint16_t, SensorConfig> sensors;
  core::FilterOptions filters;
  bool pass_through_in_map = true;
  uint32_t commit_every_frames = 10;
  double commit_every_s = 1.0;
  uint32_t queue_max_frames = 64;
  double pose_timeout_s = 2.0;
  /// How frames are recorded relative to their node (docs/refusion.md); cell_m < 0 until the
  /// session knows its map: half the map resolution.
  core::RelativeScanOptions record{-1.0, 0.001};
};

/// Parses and validates a hello message (throws core::Error "invalid_hello").
SessionConfig ParseHello(const nlohmann::json& hello);

class Session;

/// All sessions of the server: creates them, finds them again for resume, ends them. Thread safe.
class StreamHub {
 public:
  StreamHub(MapService& service, double resume_grace_s = 60.0);
  ~StreamHub();

  /// A connection for map `map_id` whose first message has not arrived yet. `owner` names the
  /// client ("token:3", "addr:10.0.0.7") for the per-client session cap.
  std::shared_ptr<StreamConnection> Connect(int64_t map_id, std::shared_ptr<StreamSink> sink,
                                            std::string owner = {});
  /// Sessions one owner may hold at once (0: only the server-wide cap). Before any Connect.
  void SetMaxSessionsPerClient(size_t n) { max_sessions_per_client_ = n; }
  /// Bounds the fusion of each frame (api::Limits' scan budgets). Before any Connect.
  void SetFusionBudget(const core::FusionBudget& budget) { fusion_budget_ = budget; }
  const core::FusionBudget& fusion_budget() const { return fusion_budget_; }
  /// Each RBPF session's filter memory budget (RbpfSourceConfig::max_bytes). Before any Connect.
  void SetRbpfMaxBytes(double bytes) { rbpf_max_bytes_ = bytes; }

  MapService& service() { return service_; }
  /// Where pose_correction ops go (Api sets it before any Connect).
  void SetRefusion(class Refusion* refusion) { refusion_ = refusion; }
  class Refusion* refusion() const { return refusion_; }
  double resume_grace_s() const { return resume_grace_s_; }
  std::shared_ptr<Session> Create(int64_t map_id, SessionConfig config, const std::string& owner = {});
  std::shared_ptr<Session> Find(const std::string& id);
  /// Ends sessions whose connection has been gone longer than the grace period.
  void Reap();
  /// Every session drops its sink (the server's transport is stopping).
  void DetachAll();
  /// Ends the sessions of a deleted map (error map_not_found, close 4004).
  void CloseMap(int64_t map_id);
  /// Number of live sessions of a map (for the viewer / map listing).
  size_t LiveSessions(int64_t map_id);
  /// {"map_id", "live_sessions", "sessions": [Session::Describe...]} of a map's sessions.
  nlohmann::json SessionsJson(int64_t map_id, bool with_trajectory);
  /// Publishes the map's `sessions` event. Not with a session's mutex held.
  void PublishSessions(int64_t map_id);
  /// The counters of every session not yet finished, for the metrics (api/src/metrics.cpp).
  std::vector<SessionSample> Samples();

 private:
  MapService& service_;
  class Refusion* refusion_ = nullptr;
  double resume_grace_s_;
  core::FusionBudget fusion_budget_;
  double rbpf_max_bytes_ = kRbpfSessionMaxBytes;
  std::mutex mutex_;
  std::map<std::string, std::shared_ptr<Session>> sessions_;
  std::map<std::string, std::string> owners_;  // session id -> owner, for the per-client cap (mutex_)
  size_t max_sessions_per_client_ = 0;
  uint64_t next_id_ = 1;
  std::mutex reaper_mutex_;
  std::condition_variable reaper_wake_;
  bool reaper_stop_ = false;
  std::thread reaper_;
};

/// One robot's session. Frames are queued by the connection thread and processed by the worker.
class Session : public std::enable_shared_from_this<Session> {
 public:
  Session(StreamHub& hub, std::string id, int64_t map_id, SessionConfig config);
  ~Session();

  void Start();
  /// Stops the worker after committing what is pending; the stored session gets its end time.
  void Stop();

  const std::string& id() const { return id_; }
  int64_t map_id() const { return map_id_; }

  /// Attaches a (new) connection: sends the welcome, then re-sends the acks after `last_acked`.
  void Attach(std::shared_ptr<StreamSink> sink, std::optional<uint64_t> last_acked);
  void Detach(const StreamSink* sink);
  /// Drops the sink whatever it is, and takes no more frames.
  void DetachSink();
  bool Expired(std::chrono::steady_clock::time_point now, double grace_s);
  bool finished();

  /// Connection thread: a binary frame with its header (read by the connection) / a control op.
  void OnFrame(const FrameHeader& header, std::string bytes);
  void OnControl(const std::string& op);
  /// Connection thread: a pose_correction op (docs/protocol.md). Answered later, from the
  /// re-fusion's thread, with correction_applied or an error naming the correction.
  void OnPoseCorrection(const nlohmann::json& message);
  /// The resume token handed out in welcome (constant-length comparison).
  bool TokenMatches(const std::string& token);
  /// The map is gone: tell the client, close, stop taking frames.
  void OnMapDeleted();
  /// Any thread: id, robot, state, counters, current pose and (optionally) the downsampled trail.
  nlohmann::json Describe(bool with_trajectory);
  /// Any thread: the counters the metrics report.
  SessionSample Sample();
  /// Any thread: the RBPF's best grid as last taken (at most every grid_period_s, and at the end),
  /// with the scans the filter had processed then; null for a session whose pose source is not rbpf
  /// or before its first scan.
  std::shared_ptr<const core::Grid2d> RbpfGrid(size_t* scans = nullptr);

 private:
  /// Attach without the announcement (mutex_ taken inside).
  void AttachLocked(std::shared_ptr<StreamSink> sink, std::optional<uint64_t> last_acked);
  struct Item {
    enum Kind { kFrame, kFlush, kBye, kShutdown } kind = kFrame;
    std::string bytes;
    uint64_t seq = 0;
    std::chrono::steady_clock::time_point arrived;
    FrameHeader header;  // kFrame only
  };
  struct Ready {  // a frame turned into points in the map frame, waiting for the next commit
    uint64_t seq = 0;
    std::chrono::steady_clock::time_point arrived;
    core::Points3f points_map;
    Eigen::Vector3f origin_map = Eigen::Vector3f::Zero();
    double max_range_m = -1.0;
    bool fuses = true;  ///< false: odometry, colour, intrinsics (acked, nothing to insert)
    int64_t stamp_ns = 0;
    core::Pose3 T_map_base = core::Pose3::Identity();
    std::shared_ptr<const core::RelativeScan> relative;  ///< what the log stores (points_map derive from it)
    std::optional<double> n_eff;  ///< pose_source rbpf, a scan the filter updated on: N_eff after it
    /// pose_source rgbd_slam, a depth frame: "tracked", "relocalised" or "tracking_lost" (not fused)
    const char* tracking = nullptr;
    int inliers = 0;
    bool loop_closed = false;  ///< rgbd_slam: a loop closed at this frame (a correction follows)
  };
  struct Waiting {  // a frame waiting for odometry (or, rgbd_slam, its colour image) at its stamp
    Item item;
    int64_t stamp_ns = 0;
    std::chrono::steady_clock::time_point since;  ///< when the worker first found it must wait
  };

  void Run();
  void Process(Item& item);
  void PublishPose();  // worker thread: a "pose" event with the trail points kept since the last one
  // Turns a frame into a Ready entry, or throws core::Error for a per-frame error.
  bool Prepare(const Item& item, Ready& ready, std::optional<int64_t>& wait_for_stamp);
  void RetryWaiting(bool timeout_only);
  void Commit();
  void SendAck(const Ready& ready, uint64_t version);  // mutex_ held
  // Re-fusion thread: tells the client how correction `correction_id` ended (correction_applied or
  // an error naming it).
  void AnswerCorrection(const std::string& correction_id, const CorrectionOutcome& outcome);
  // Worker thread, after a commit: sends the RBPF's corrected trajectory when it moved (one at a time).
  void MaybeSendCorrection();
  /// At bye: waits (at most max_wait_s) for the correction in flight, then sends and waits for a
  /// last one if the best trajectory still differs from what was fused, so that the map after bye
  /// follows the filter's final trajectory.
  void SettleCorrections(double max_wait_s);
  void TakeRbpfGrid(bool force);  // worker thread
  void SendError(std::optional<uint64_t> seq, const std::string& code, const std::string& message);
  void SendFrameError(uint64_t seq, const std::string& code, const std::string& message);  // mutex_ held
  void Send(std::string text);
  std::string StatsJson();
  storage::SessionRecord StoredRecord(std::optional<int64_t> ended_ms) const;

  StreamHub& hub_;
  const std::string id_;
  const int64_t map_id_;
  int64_t started_ms_ = 0;
  std::atomic<bool> end_saved_{false};
  SessionConfig config_;  // sensors' intrinsics change with intrinsics frames (worker thread only)
  core::OdometryBuffer odometry_;

  std::mutex mutex_;  // guards everything below that the connection thread touches
  std::condition_variable wake_;
  std::deque<Item> queue_;
  bool stopping_ = false;
  bool finished_ = false;
  bool shutting_down_ = false;
  size_t queued_bytes_ = 0;
  static constexpr size_t kMaxQueuedBytes = 256u << 20;
  std::shared_ptr<StreamSink> sink_;
  std::chrono::steady_clock::time_point detached_at_;
  uint64_t last_received_ = 0;
  std::set<uint64_t> in_flight_;      // received, neither acked nor rejected yet
  std::set<uint64_t> rejected_seqs_;  // refused with queue_full, may come again
  std::deque<std::pair<uint64_t, uint64_t>> recent_acks_;       // (seq, version), for resume
  std::deque<std::pair<uint64_t, std::string>> recent_errors_;  // (seq, message), for resume
  std::string token_;                                           // secret for resume
  uint64_t received_ = 0, fused_ = 0, acked_ = 0, rejected_ = 0, errors_ = 0;
  std::deque<double> latencies_ms_;
  uint64_t version_ = 0;

  std::atomic<size_t> in_pipeline_{0};  // batch + waiting, for stats
  double resolution_m_ = 0.05;

  std::mutex pose_mutex_;  // guards trajectory_ and the pose_sent_ pair (worker writes, any thread reads)
  Trajectory trajectory_;
  uint64_t pose_sent_generation_ = 0;
  size_t pose_sent_points_ = 0;

  // worker thread only
  std::unique_ptr<RbpfPoseSource> rbpf_;
  std::unique_ptr<RgbdSlamPoseSource> slam_;  // pose_source rgbd_slam
  bool correction_due_ = false;
  size_t rbpf_first_changed_scan_ = SIZE_MAX;
  uint64_t corrections_sent_ = 0;
  std::chrono::steady_clock::time_point rbpf_grid_taken_;
  std::chrono::steady_clock::time_point rbpf_grid_saved_;  ///< last SaveSessionGrid
  size_t rbpf_grid_saved_scans_ = 0;                       ///< the scans of that grid
  std::atomic<bool> correction_in_flight_{false};
  std::mutex grid_mutex_;  // guards the two below
  std::shared_ptr<const core::Grid2d> rbpf_grid_;
  size_t rbpf_grid_scans_ = 0;

  std::vector<Ready> batch_;
  std::deque<Waiting> waiting_;
  std::chrono::steady_clock::time_point batch_started_;
  std::thread worker_;
};

}  // namespace mapfuse::api
