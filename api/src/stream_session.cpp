#include "stream_session.h"

#include "refusion.h"

#include <algorithm>
#include <cstdio>
#include <cmath>
#include <random>

#include "json_io.h"
#include "mapfuse/core/error.h"
#include "stream_codec.h"

namespace mapfuse::api {
namespace {

using Clock = std::chrono::steady_clock;
using core::ThrowInvalid;

[[noreturn]] void BadHello(const std::string& message) { ThrowInvalid("invalid_hello", message); }

core::Pose3 PoseJson(const json& v, const std::string& where) {
  if (!v.is_array() || v.size() != 7) BadHello(where + " must be [tx, ty, tz, qx, qy, qz, qw]");
  std::array<double, 7> a;
  for (int i = 0; i < 7; ++i) {
    if (!v[i].is_number()) BadHello(where + " must hold numbers");
    a[i] = v[i].get<double>();
  }
  try {
    return core::PoseFromArray(a);
  } catch (const core::Error& e) {
    BadHello(where + ": " + e.what());
  }
}

double Number(const json& object, const char* key, double fallback, const std::string& where) {
  const json* v = Member(object, key);
  if (v == nullptr) return fallback;
  if (!v->is_number() || !std::isfinite(v->get<double>())) BadHello(where + "." + key + " must be a finite number");
  return v->get<double>();
}

Eigen::Vector3f Vec3f(const json& v, const std::string& where) {
  if (!v.is_array() || v.size() != 3) BadHello(where + " must be [x, y, z]");
  Eigen::Vector3f out;
  for (int i = 0; i < 3; ++i) {
    if (!v[i].is_number() || !std::isfinite(v[i].get<double>())) BadHello(where + " must hold finite numbers");
    out[i] = static_cast<float>(v[i].get<double>());
  }
  return out;
}

const char* PoseSourceName(PoseSource source) {
  switch (source) {
    case PoseSource::kClient:
      return "client";
    case PoseSource::kOdometry:
      return "odometry";
    case PoseSource::kRbpf:
      return "rbpf";
    case PoseSource::kRgbdSlam:
      return "rgbd_slam";
  }
  return "client";
}

std::string NewSessionId(uint64_t counter) {
  static constexpr char kHex[] = "0123456789abcdef";
  std::random_device device;
  std::string id = "s-";
  uint64_t r = (static_cast<uint64_t>(device()) << 32) ^ device() ^ (counter * 0x9E3779B97F4A7C15ull);
  for (int i = 0; i < 12; ++i, r >>= 4) id.push_back(kHex[r & 15]);
  return id;
}

bool InBounds(const core::Points3f& points, const Eigen::Vector3f& origin, double resolution) {
  const float bound = static_cast<float>(resolution * 32767.0);
  if ((origin.cwiseAbs().array() >= bound).any()) return false;
  for (const auto& p : points)
    if ((p.cwiseAbs().array() >= bound).any()) return false;
  return true;
}

}  // namespace

SessionConfig ParseHello(const json& hello) {
  if (!hello.is_object()) BadHello("hello must be a JSON object");
  RejectUnknownKeys(hello, {"op", "protocol", "robot", "pose_source", "T_map_odom", "initial_pose", "sensors", "filters",
                            "commit", "queue", "resume", "pose_timeout_s", "record"},
                    "hello");
  SessionConfig c;
  if (const json* p = Member(hello, "protocol"); p != nullptr && !(p->is_number_integer() && p->get<int>() == 1)) {
    BadHello("protocol must be 1");
  }
  if (const json* r = Member(hello, "robot")) {
    if (!r->is_string() || r->get<std::string>().size() > 200) BadHello("robot must be a string of at most 200 bytes");
    c.robot = r->get<std::string>();
  }
  if (const json* ps = Member(hello, "pose_source")) {
    if (*ps == "client") {
      c.pose_source = PoseSource::kClient;
    } else if (*ps == "odometry") {
      c.pose_source = PoseSource::kOdometry;
    } else if (ps->is_object()) {
      const json* kind = Member(*ps, "kind");
      if (kind != nullptr && *kind == "rbpf") {
        c.pose_source = PoseSource::kRbpf;
        c.rbpf.emplace();
        c.rbpf->filter = ParseRbpfOptions(*ps);
      } else if (kind != nullptr && *kind == "rgbd_slam") {
        c.pose_source = PoseSource::kRgbdSlam;
        c.rgbd_slam = ParseRgbdSlamOptions(*ps);
      } else {
        BadHello("pose_source.kind must be \"rbpf\" or \"rgbd_slam\"");
      }
    } else {
      BadHello("pose_source must be \"client\", \"odometry\", {\"kind\": \"rbpf\", ...} or {\"kind\": \"rgbd_slam\", ...}");
    }
  }
  if (const json* ip = Member(hello, "initial_pose")) {
    if (c.pose_source == PoseSource::kRbpf) {
      c.rbpf->T_map_base_initial = PoseJson(*ip, "initial_pose");
    } else if (c.pose_source == PoseSource::kRgbdSlam) {
      c.rgbd_slam->T_map_base_initial = PoseJson(*ip, "initial_pose");
    } else {
      BadHello("initial_pose is for pose_source rbpf or rgbd_slam (odometry sessions give T_map_odom)");
    }
  }
  if (const json* t = Member(hello, "T_map_odom")) c.T_map_odom = PoseJson(*t, "T_map_odom");
  c.pose_timeout_s = Number(hello, "pose_timeout_s", c.pose_timeout_s, "hello");
  if (!(c.pose_timeout_s > 0 && c.pose_timeout_s <= 60)) BadHello("pose_timeout_s must be in (0, 60]");
  const json* sensors = Member(hello, "sensors");
  if (sensors == nullptr || !sensors->is_array() || sensors->empty() || sensors->size() > 64) {
    BadHello("sensors must be a non-empty array (at most 64)");
  }
  for (size_t i = 0; i < sensors->size(); ++i) {
    const json& s = (*sensors)[i];
    const std::string where = "sensors[" + std::to_string(i) + "]";
    if (!s.is_object()) BadHello(where + " must be an object");
    RejectUnknownKeys(s, {"id", "type", "name", "T_base_sensor", "intrinsics", "min_range_m", "max_range_m"}, where);
    SensorConfig sensor;
    const json* id = Member(s, "id");
    if (id == nullptr || !id->is_number_unsigned() || id->get<uint64_t>() > 65535) BadHello(where + ".id must be 0..65535");
    sensor.id = static_cast<uint16_t>(id->get<uint64_t>());
    const json* type = Member(s, "type");
    if (type == nullptr || !type->is_string()) BadHello(where + ".type is required");
    const std::string t = type->get<std::string>();
    if (t == "depth") {
      sensor.type = SensorType::kDepth;
    } else if (t == "laser") {
      sensor.type = SensorType::kLaser;
    } else if (t == "cloud") {
      sensor.type = SensorType::kCloud;
    } else if (t == "color") {
      sensor.type = SensorType::kColor;
    } else {
      BadHello(where + ".type must be depth, laser, cloud or color");
    }
    if (const json* n = Member(s, "name"); n != nullptr && n->is_string()) sensor.name = n->get<std::string>();
    if (const json* tb = Member(s, "T_base_sensor")) sensor.T_base_sensor = PoseJson(*tb, where + ".T_base_sensor");
    if (const json* k = Member(s, "intrinsics")) {
      if (!k->is_object()) BadHello(where + ".intrinsics must be an object");
      RejectUnknownKeys(*k, {"fx", "fy", "cx", "cy", "width", "height"}, where + ".intrinsics");
      sensor.intrinsics.fx = Number(*k, "fx", sensor.intrinsics.fx, where + ".intrinsics");
      sensor.intrinsics.fy = Number(*k, "fy", sensor.intrinsics.fy, where + ".intrinsics");
      sensor.intrinsics.cx = Number(*k, "cx", sensor.intrinsics.cx, where + ".intrinsics");
      sensor.intrinsics.cy = Number(*k, "cy", sensor.intrinsics.cy, where + ".intrinsics");
      const double w = Number(*k, "width", sensor.intrinsics.width, where + ".intrinsics");
      const double h = Number(*k, "height", sensor.intrinsics.height, where + ".intrinsics");
      if (w < 1 || w > 4096 || h < 1 || h > 4096) BadHello(where + ".intrinsics width/height must be 1..4096");
      sensor.intrinsics.width = static_cast<uint32_t>(w);
      sensor.intrinsics.height = static_cast<uint32_t>(h);
      try {
        core::Validate(sensor.intrinsics);
      } catch (const core::Error& e) {
        BadHello(where + ".intrinsics: " + e.what());
      }
      sensor.has_intrinsics = true;
    }
    if (sensor.type == SensorType::kDepth && !sensor.has_intrinsics) BadHello(where + ": a depth sensor needs intrinsics");
    sensor.min_range_m = Number(s, "min_range_m", 0.0, where);
    sensor.max_range_m = Number(s, "max_range_m", 0.0, where);
    if (sensor.min_range_m < 0 || sensor.max_range_m < 0 ||
        (sensor.max_range_m > 0 && sensor.max_range_m <= sensor.min_range_m)) {
      BadHello(where + ": ranges must be >= 0 and max_range_m > min_range_m");
    }
    if (!c.sensors.emplace(sensor.id, sensor).second) BadHello(where + ".id is used twice");
  }
  if (c.pose_source == PoseSource::kRbpf) {
    size_t lasers = 0;
    for (const auto& [id, sensor] : c.sensors) {
      if (sensor.type == SensorType::kLaser) {
        ++lasers;
        c.rbpf_laser = id;
      }
    }
    if (lasers != 1) BadHello("pose_source rbpf needs exactly one laser sensor (it has " + std::to_string(lasers) + ")");
  }
  if (c.pose_source == PoseSource::kRgbdSlam) {
    size_t depths = 0, colors = 0;
    for (const auto& [id, sensor] : c.sensors) {
      if (sensor.type == SensorType::kDepth) {
        ++depths;
        c.slam_depth = id;
      }
      colors += sensor.type == SensorType::kColor;
    }
    if (depths != 1 || colors != 1) {
      BadHello("pose_source rgbd_slam needs exactly one depth and one color sensor (it has " + std::to_string(depths) +
               " and " + std::to_string(colors) + ")");
    }
  }
  if (const json* f = Member(hello, "filters")) {
    if (!f->is_object()) BadHello("filters must be an object");
    RejectUnknownKeys(*f, {"pass_through", "statistical_outlier", "voxel_grid", "mls"}, "filters");
    if (const json* p = Member(*f, "pass_through")) {
      RejectUnknownKeys(*p, {"min", "max", "frame"}, "filters.pass_through");
      core::FilterOptions::PassThrough pt;
      const json* mn = Member(*p, "min");
      const json* mx = Member(*p, "max");
      if (mn == nullptr || mx == nullptr) BadHello("filters.pass_through needs min and max");
      pt.min = Vec3f(*mn, "filters.pass_through.min");
      pt.max = Vec3f(*mx, "filters.pass_through.max");
      if (const json* fr = Member(*p, "frame")) {
        if (*fr == "map") {
          pt.in_map_frame = true;
        } else if (*fr == "sensor") {
          pt.in_map_frame = false;
        } else {
          BadHello("filters.pass_through.frame must be map or sensor");
        }
      }
      c.filters.pass_through = pt;
    }
    if (const json* p = Member(*f, "statistical_outlier")) {
      RejectUnknownKeys(*p, {"mean_k", "stddev_mul"}, "filters.statistical_outlier");
      core::FilterOptions::StatisticalOutlier so;
      // Range first: casting 1e300 to int is undefined behaviour (hello_fuzz, UBSan).
      const double mean_k = Number(*p, "mean_k", so.mean_k, "filters.statistical_outlier");
      if (!(mean_k >= 1 && mean_k <= 1000)) BadHello("filters.statistical_outlier.mean_k must be in [1, 1000]");
      so.mean_k = static_cast<int>(mean_k);
      so.stddev_mul = Number(*p, "stddev_mul", so.stddev_mul, "filters.statistical_outlier");
      c.filters.statistical_outlier = so;
    }
    if (const json* p = Member(*f, "voxel_grid")) {
      RejectUnknownKeys(*p, {"leaf_size_m"}, "filters.voxel_grid");
      core::FilterOptions::VoxelGrid vg;
      vg.leaf_size_m = Number(*p, "leaf_size_m", vg.leaf_size_m, "filters.voxel_grid");
      c.filters.voxel_grid = vg;
    }
    if (const json* p = Member(*f, "mls")) {
      RejectUnknownKeys(*p, {"search_radius_m", "upsampling_radius_m", "upsampling_step_m"}, "filters.mls");
      core::FilterOptions::Mls mls;
      mls.search_radius_m = Number(*p, "search_radius_m", mls.search_radius_m, "filters.mls");
      mls.upsampling_radius_m = Number(*p, "upsampling_radius_m", mls.upsampling_radius_m, "filters.mls");
      mls.upsampling_step_m = Number(*p, "upsampling_step_m", mls.upsampling_step_m, "filters.mls");
      c.filters.mls = mls;
    }
    try {
      core::Validate(c.filters);
    } catch (const core::Error& e) {
      BadHello(e.what());
    }
  }
  if (const json* cm = Member(hello, "commit")) {
    if (!cm->is_object()) BadHello("commit must be an object");
    RejectUnknownKeys(*cm, {"every_frames", "every_s"}, "commit");
    const double frames = Number(*cm, "every_frames", c.commit_every_frames, "commit");
    c.commit_every_s = Number(*cm, "every_s", c.commit_every_s, "commit");
    if (frames < 1 || frames > 100000 || !(c.commit_every_s > 0 && c.commit_every_s <= 3600)) {
      BadHello("commit.every_frames must be 1..100000 and commit.every_s in (0, 3600]");
    }
    c.commit_every_frames = static_cast<uint32_t>(frames);
  }
  if (const json* rec = Member(hello, "record")) {
    if (!rec->is_object()) BadHello("record must be an object");
    RejectUnknownKeys(*rec, {"cell_m", "quantum_m"}, "record");
    c.record.cell_m = Number(*rec, "cell_m", c.record.cell_m, "record");
    c.record.quantum_m = Number(*rec, "quantum_m", c.record.quantum_m, "record");
    if (Member(*rec, "cell_m") != nullptr && !(c.record.cell_m >= 0 && c.record.cell_m <= 10)) {
      BadHello("record.cell_m must be in [0, 10] (0: keep every point)");
    }
    if (!(c.record.quantum_m >= 1e-4 && c.record.quantum_m <= 0.01)) BadHello("record.quantum_m must be in [0.0001, 0.01]");
  }
  if (const json* q = Member(hello, "queue")) {
    if (!q->is_object()) BadHello("queue must be an object");
    RejectUnknownKeys(*q, {"max_frames"}, "queue");
    const double max = Number(*q, "max_frames", c.queue_max_frames, "queue");
    if (max < 1 || max > 4096) BadHello("queue.max_frames must be 1..4096");
    c.queue_max_frames = static_cast<uint32_t>(max);
  }
  return c;
}

// ---------------------------------------------------------------- connection

namespace {

constexpr size_t kMaxTextBytes = 1 << 20;
constexpr int kMaxJsonDepth = 32;
constexpr size_t kMaxSessions = 256;
/// How long bye waits for the RBPF's last corrections to be re-fused (SettleCorrections).
constexpr double kByeCorrectionWaitS = 30.0;
/// How often a live RBPF session stores its grid (TakeRbpfGrid; always at the end).
constexpr double kGridSavePeriodS = 30.0;

// A close reason of at most 120 bytes that does not end inside a UTF-8 character.
std::string CloseReason(const std::string& text) {
  std::string r = text.substr(0, 120);
  if (text.size() > 120) {
    while (!r.empty() && (static_cast<unsigned char>(r.back()) & 0xC0) == 0x80) r.pop_back();
    if (!r.empty() && (static_cast<unsigned char>(r.back()) & 0x80)) r.pop_back();
  }
  return r;
}

class Connection : public StreamConnection {
 public:
  Connection(StreamHub& hub, int64_t map_id, std::shared_ptr<StreamSink> sink, std::string owner)
      : hub_(hub), map_id_(map_id), sink_(std::move(sink)), owner_(std::move(owner)) {}

  void OnText(std::string_view text) override {
    if (text.size() > kMaxTextBytes) return Fail(1009, "text messages are limited to 1 MiB");
    // Control messages are shallow; refuse deep nesting (recursion in later processing).
    bool too_deep = false;
    const json message = json::parse(
        text,
        [&](int depth, json::parse_event_t, json&) {
          too_deep = too_deep || depth > kMaxJsonDepth;
          return !too_deep;
        },
        false);
    if (too_deep) return Fail(1002, "text message nested too deeply");
    if (!message.is_object() || !message.contains("op") || !message["op"].is_string()) {
      return Fail(1002, "text messages must be JSON objects with an op");
    }
    const std::string op = message["op"];
    if (!session_) {
      if (op != "hello") return Fail(1002, "the first message must be hello");
      return Hello(message);
    }
    if (op == "stats" || op == "flush" || op == "bye") return session_->OnControl(op);
    if (op == "pose_correction") return session_->OnPoseCorrection(message);
    if (op == "hello") {
      sink_->SendText(json{{"op", "error"}, {"code", "invalid_hello"}, {"message", "hello was already sent"}}.dump());
      return;
    }
    Fail(1002, "unknown op '" + op + "'");
  }

  void OnBinary(std::string_view bytes) override {
    if (!session_) return Fail(1002, "the first message must be hello");
    std::string why;
    const std::optional<FrameHeader> header = ReadHeader(bytes, why);
    if (!header) return Fail(1002, why);
    session_->OnFrame(*header, std::string(bytes));
  }

  void OnServerShutdown() override {
    std::shared_ptr<Session> session;
    {
      std::lock_guard lock(mutex_);
      session = session_;
    }
    if (session) {
      session->OnControl("shutdown");
    } else {
      sink_->Close(1001, "server shutting down");
    }
  }

  void OnClosed() override {
    if (session_) session_->Detach(sink_.get());
    closed_ = true;
  }

 private:
  void Fail(uint16_t code, const std::string& reason) {
    sink_->SendText(json{{"op", "error"}, {"code", code == 1002 ? "protocol_error" : "invalid_hello"},
                         {"message", reason}}.dump());
    sink_->Close(code, CloseReason(reason));
  }

  void Hello(const json& message) {
    try {
      std::optional<uint64_t> last_acked;
      if (const json* resume = Member(message, "resume")) {
        if (!resume->is_object() || !resume->contains("session") || !(*resume)["session"].is_string()) {
          BadHello("resume must be {\"session\": \"...\", \"last_acked_seq\": N}");
        }
        auto session = hub_.Find((*resume)["session"].get<std::string>());
        const json* token = Member(*resume, "token");
        if (!session || session->map_id() != map_id_ || token == nullptr || !token->is_string() ||
            !session->TokenMatches(token->get<std::string>())) {
          BadHello("no session to resume with that id and token on this map");
        }
        if (const json* la = Member(*resume, "last_acked_seq")) {
          if (!la->is_number_unsigned()) BadHello("resume.last_acked_seq must be a non-negative integer");
          last_acked = la->get<uint64_t>();
        } else {
          last_acked = 0;
        }
        std::lock_guard lock(mutex_);
        session_ = session;
      } else {
        auto created = hub_.Create(map_id_, ParseHello(message), owner_);
        std::lock_guard lock(mutex_);
        session_ = created;
      }
      session_->Attach(sink_, last_acked);
    } catch (const core::Error& e) {
      {
        std::lock_guard lock(mutex_);
        session_.reset();
      }
      sink_->SendText(json{{"op", "error"}, {"code", e.reason()}, {"message", e.what()}}.dump());
      sink_->Close(e.code() == core::ErrorCode::kNotFound ? 4004 : e.reason() == "too_many_sessions" ? 1013 : 1008,
                   CloseReason(e.what()));
    } catch (const std::exception& e) {  // e.g. no thread could be started for the session
      {
        std::lock_guard lock(mutex_);
        session_.reset();
      }
      sink_->SendText(json{{"op", "error"}, {"code", "internal"}, {"message", "the session could not start"}}.dump());
      sink_->Close(1011, "internal error");
    }
  }

  StreamHub& hub_;
  const int64_t map_id_;
  std::shared_ptr<StreamSink> sink_;
  const std::string owner_;  // who connected, for the per-client session cap
  std::mutex mutex_;  // session_ is read by OnServerShutdown from another thread
  std::shared_ptr<Session> session_;
  bool closed_ = false;
};

}  // namespace

// ---------------------------------------------------------------- hub

StreamHub::StreamHub(MapService& service, double resume_grace_s) : service_(service), resume_grace_s_(resume_grace_s) {
  // No session survives a restart: those the store still holds as open ended with the last server.
  service_.store().EndOpenSessions(std::chrono::duration_cast<std::chrono::milliseconds>(
                                       std::chrono::system_clock::now().time_since_epoch())
                                       .count());
  // Ending a session joins its worker, which may be busy for a while: never on an io thread.
  reaper_ = std::thread([this] {
    std::unique_lock lock(reaper_mutex_);
    while (!reaper_stop_) {
      reaper_wake_.wait_for(lock, std::chrono::seconds(1));
      if (reaper_stop_) break;
      lock.unlock();
      Reap();
      lock.lock();
    }
  });
}

StreamHub::~StreamHub() {
  {
    std::lock_guard lock(reaper_mutex_);
    reaper_stop_ = true;
  }
  reaper_wake_.notify_all();
  reaper_.join();
  std::map<std::string, std::shared_ptr<Session>> sessions;
  {
    std::lock_guard lock(mutex_);
    sessions.swap(sessions_);
  }
  for (auto& [id, session] : sessions) session->Stop();
}

std::shared_ptr<StreamConnection> StreamHub::Connect(int64_t map_id, std::shared_ptr<StreamSink> sink,
                                                     std::string owner) {
  return std::make_shared<Connection>(*this, map_id, std::move(sink), std::move(owner));
}

std::shared_ptr<Session> StreamHub::Create(int64_t map_id, SessionConfig config, const std::string& owner) {
  (void)service_.Get(map_id);  // 404 if the map went away
  if (config.rbpf) {
    config.rbpf->max_bytes = rbpf_max_bytes_;
    const double worst = RbpfWorstUpdateBytes(config.rbpf->filter);
    if (worst > rbpf_max_bytes_ / 2) {
      const rbpf::RbpfOptions& o = config.rbpf->filter;
      char text[360];
      std::snprintf(text, sizeof text,
                    "pose_source: %d particles at resolution_m %g with max_usable_range_m %g may need %.0f MiB in "
                    "one update, over half the session's %.0f MiB filter budget (--max-rbpf-session-bytes): fewer "
                    "particles, a coarser grid or a shorter range",
                    o.particles, o.resolution_m, o.max_usable_range_m, worst / (1024 * 1024),
                    rbpf_max_bytes_ / (1024 * 1024));
      throw core::Error(core::ErrorCode::kInvalidArgument, "invalid_hello", text);
    }
  }
  std::shared_ptr<Session> session;
  {
    std::lock_guard lock(mutex_);
    if (sessions_.size() >= kMaxSessions) {
      throw core::Error(core::ErrorCode::kConflict, "too_many_sessions",
                        "the server has " + std::to_string(kMaxSessions) + " sessions; try again later");
    }
    // Issue 9: one client (token, or address with auth off) must not hold every session.
    if (max_sessions_per_client_ > 0 && !owner.empty()) {
      size_t held = 0;
      for (const auto& [session_id, session_owner] : owners_) held += session_owner == owner ? 1 : 0;
      if (held >= max_sessions_per_client_) {
        throw core::Error(core::ErrorCode::kConflict, "too_many_sessions",
                          "this client holds " + std::to_string(held) + " sessions, the most one client may (" +
                              "--max-sessions-per-client); end one or try again later");
      }
    }
    std::string id = NewSessionId(next_id_++);
    session = std::make_shared<Session>(*this, id, map_id, std::move(config));
    sessions_.emplace(id, session);
    if (!owner.empty()) owners_.emplace(id, owner);
  }
  session->Start();
  return session;  // announced by Session::Attach, once it is connected
}

std::shared_ptr<Session> StreamHub::Find(const std::string& id) {
  std::lock_guard lock(mutex_);
  auto it = sessions_.find(id);
  return it == sessions_.end() ? nullptr : it->second;
}

void StreamHub::Reap() {
  std::vector<std::shared_ptr<Session>> ended;
  {
    std::lock_guard lock(mutex_);
    const auto now = Clock::now();
    for (auto it = sessions_.begin(); it != sessions_.end();) {
      if (it->second->Expired(now, resume_grace_s_) || it->second->finished()) {
        ended.push_back(it->second);
        owners_.erase(it->first);
        it = sessions_.erase(it);
      } else {
        ++it;
      }
    }
  }
  std::set<int64_t> maps;
  for (auto& session : ended) {
    session->Stop();
    maps.insert(session->map_id());
  }
  for (int64_t map_id : maps) PublishSessions(map_id);
}

void StreamHub::PublishSessions(int64_t map_id) {
  // Never with a session's mutex held: SessionsJson takes the hub's and every session's.
  service_.feed().Publish(map_id, "sessions", SessionsJson(map_id, false).dump());
}

json StreamHub::SessionsJson(int64_t map_id, bool with_trajectory) {
  std::vector<std::shared_ptr<Session>> sessions;
  {
    std::lock_guard lock(mutex_);
    for (const auto& [id, session] : sessions_)
      if (session->map_id() == map_id) sessions.push_back(session);
  }
  json list = json::array();
  size_t live = 0;
  for (auto& session : sessions) {
    list.push_back(session->Describe(with_trajectory));
    live += !list.back().value("finished", false);
  }
  return {{"map_id", map_id}, {"live_sessions", live}, {"sessions", list}};
}

void StreamHub::DetachAll() {
  std::vector<std::shared_ptr<Session>> sessions;
  {
    std::lock_guard lock(mutex_);
    for (const auto& [id, session] : sessions_) sessions.push_back(session);
  }
  for (auto& session : sessions) session->DetachSink();
}

void StreamHub::CloseMap(int64_t map_id) {
  std::vector<std::shared_ptr<Session>> sessions;
  {
    std::lock_guard lock(mutex_);
    for (const auto& [id, session] : sessions_)
      if (session->map_id() == map_id) sessions.push_back(session);
  }
  for (auto& session : sessions) session->OnMapDeleted();
}

size_t StreamHub::LiveSessions(int64_t map_id) {
  std::lock_guard lock(mutex_);
  size_t n = 0;
  for (const auto& [id, session] : sessions_) n += session->map_id() == map_id && !session->finished();
  return n;
}

std::vector<SessionSample> StreamHub::Samples() {
  std::vector<std::shared_ptr<Session>> sessions;
  {
    std::lock_guard lock(mutex_);
    for (const auto& [id, session] : sessions_) sessions.push_back(session);
  }
  std::vector<SessionSample> samples;
  for (auto& session : sessions) {
    if (!session->finished()) samples.push_back(session->Sample());
  }
  return samples;
}

// ---------------------------------------------------------------- session

Session::Session(StreamHub& hub, std::string id, int64_t map_id, SessionConfig config)
    : hub_(hub), id_(std::move(id)), map_id_(map_id), config_(std::move(config)) {
  std::random_device device;
  static constexpr char kHex[] = "0123456789abcdef";
  for (int i = 0; i < 32; ++i) token_.push_back(kHex[device() & 15]);
}

Session::~Session() { Stop(); }

void Session::Start() {
  const storage::MapRecord record = hub_.service().Get(map_id_);
  version_ = record.version;
  resolution_m_ = record.resolution_m;
  if (config_.record.cell_m < 0) config_.record.cell_m = resolution_m_ / 2;
  started_ms_ = std::chrono::duration_cast<std::chrono::milliseconds>(
                    std::chrono::system_clock::now().time_since_epoch())
                    .count();
  if (config_.rgbd_slam) {
    const SensorConfig& camera = config_.sensors.at(config_.slam_depth);
    slam_ = std::make_unique<RgbdSlamPoseSource>(*config_.rgbd_slam, camera.T_base_sensor, camera.intrinsics);
  }
  if (config_.rbpf) {
    rbpf_ = std::make_unique<RbpfPoseSource>(*config_.rbpf, config_.sensors.at(config_.rbpf_laser).T_base_sensor);
  }
  hub_.service().store().SaveSession(map_id_, StoredRecord(std::nullopt));
  worker_ = std::thread([this] { Run(); });
}

storage::SessionRecord Session::StoredRecord(std::optional<int64_t> ended_ms) const {
  storage::SessionRecord r;
  r.id = id_;
  r.robot = config_.robot;
  r.pose_source = PoseSourceName(config_.pose_source);
  r.started_ms = started_ms_;
  r.ended_ms = ended_ms;
  return r;
}

void Session::Stop() {
  {
    std::lock_guard lock(mutex_);
    stopping_ = true;
  }
  wake_.notify_all();
  if (worker_.joinable() && worker_.get_id() != std::this_thread::get_id()) worker_.join();
  if (started_ms_ != 0 && !end_saved_.exchange(true)) {
    try {
      const int64_t now = std::chrono::duration_cast<std::chrono::milliseconds>(
                              std::chrono::system_clock::now().time_since_epoch())
                              .count();
      hub_.service().store().SaveSession(map_id_, StoredRecord(now));
    } catch (const core::Error&) {
      // The map was deleted (its sessions with it), or the store failed: the end time is lost,
      // nothing else.
    }
  }
}

void Session::Attach(std::shared_ptr<StreamSink> sink, std::optional<uint64_t> last_acked) {
  AttachLocked(std::move(sink), last_acked);
  hub_.PublishSessions(map_id_);  // a new session, or a resumed one connected again
}

void Session::AttachLocked(std::shared_ptr<StreamSink> sink, std::optional<uint64_t> last_acked) {
  std::lock_guard lock(mutex_);
  if (sink_ && sink_ != sink) sink_->Close(4000, "the session was resumed on another connection");
  sink_ = std::move(sink);
  sink_->SendText(json{{"op", "welcome"},
                       {"protocol", 1},
                       {"session", id_},
                       {"token", token_},
                       {"map_id", map_id_},
                       {"version", version_},
                       {"next_seq", last_received_ + 1},
                       {"resend", json(rejected_seqs_)},
                       {"resume_grace_s", hub_.resume_grace_s()}}
                      .dump());
  // After the welcome, what the client missed while it was away: acks and frame errors (a
  // queue_full among them means "send that one again").
  if (last_acked) {
    for (const auto& [seq, version] : recent_acks_) {
      if (seq > *last_acked) sink_->SendText(json{{"op", "ack"}, {"seq", seq}, {"version", version}}.dump());
    }
    for (const auto& [seq, text] : recent_errors_) {
      if (seq > *last_acked) sink_->SendText(text);
    }
  }
}

void Session::SendFrameError(uint64_t seq, const std::string& code, const std::string& message) {
  // mutex_ held
  ++errors_;
  in_flight_.erase(seq);
  std::string text = json{{"op", "error"}, {"seq", seq}, {"code", code}, {"message", message}}.dump();
  recent_errors_.emplace_back(seq, text);
  if (recent_errors_.size() > 8192) recent_errors_.pop_front();
  Send(std::move(text));
}

bool Session::TokenMatches(const std::string& token) {
  std::lock_guard lock(mutex_);
  return token.size() == token_.size() && token == token_;
}

void Session::OnMapDeleted() {
  std::lock_guard lock(mutex_);
  Send(json{{"op", "error"}, {"code", "map_not_found"}, {"message", "the map was deleted"}}.dump());
  if (sink_) sink_->Close(4004, "the map was deleted");
  sink_.reset();
  shutting_down_ = true;
  stopping_ = true;
  queue_.clear();
  queued_bytes_ = 0;
  wake_.notify_all();
}

void Session::DetachSink() {
  std::lock_guard lock(mutex_);
  sink_.reset();
  shutting_down_ = true;
}

void Session::Detach(const StreamSink* sink) {
  {
    std::lock_guard lock(mutex_);
    if (sink_.get() != sink) return;  // a newer connection took over
    sink_.reset();
    detached_at_ = Clock::now();
  }
  hub_.PublishSessions(map_id_);  // watchers see it disconnected now, not when it is reaped
}

bool Session::Expired(Clock::time_point now, double grace_s) {
  std::lock_guard lock(mutex_);
  return !sink_ && !finished_ && detached_at_ != Clock::time_point{} &&
         std::chrono::duration<double>(now - detached_at_).count() > grace_s;
}

bool Session::finished() {
  std::lock_guard lock(mutex_);
  return finished_;
}

void Session::Send(std::string text) {
  // mutex_ held by the caller
  if (sink_) sink_->SendText(std::move(text));
}

void Session::OnFrame(const FrameHeader& header, std::string bytes) {
  std::lock_guard lock(mutex_);
  if (finished_ || shutting_down_) {
    return SendFrameError(header.seq, shutting_down_ ? "shutting_down" : "session_ended",
                          "the session takes no more frames; the frame was not fused");
  }
  const bool resend_of_rejected = rejected_seqs_.count(header.seq) > 0;
  if (header.seq <= last_received_ && !resend_of_rejected) {
    // Already received (a resend after a resume): acknowledge again if committed, never re-fuse.
    for (const auto& [seq, version] : recent_acks_) {
      if (seq == header.seq) return Send(json{{"op", "ack"}, {"seq", seq}, {"version", version}}.dump());
    }
    if (in_flight_.count(header.seq)) return;  // still in the pipeline: its ack will come
    return SendFrameError(header.seq, "out_of_order",
                          "sequence number " + std::to_string(header.seq) + " is not above " +
                              std::to_string(last_received_));
  }
  // Frames waiting for a pose or a commit count too: the whole pipeline is bounded, in frames and
  // in bytes.
  if (queue_.size() + in_pipeline_.load() >= config_.queue_max_frames ||
      queued_bytes_ + bytes.size() > kMaxQueuedBytes) {
    ++rejected_;
    // Remember it, bounded: its resend is accepted even if later frames got in meanwhile.
    rejected_seqs_.insert(header.seq);
    if (rejected_seqs_.size() > 4 * static_cast<size_t>(config_.queue_max_frames) + 1024) {
      rejected_seqs_.erase(rejected_seqs_.begin());
    }
    return SendFrameError(header.seq, "queue_full", "the session's queue is full; send the frame again later");
  }
  rejected_seqs_.erase(header.seq);
  last_received_ = std::max(last_received_, header.seq);
  in_flight_.insert(header.seq);
  ++received_;
  queued_bytes_ += bytes.size();
  queue_.push_back({Item::kFrame, std::move(bytes), header.seq, Clock::now(), header});
  wake_.notify_one();
}

void Session::OnControl(const std::string& op) {
  std::lock_guard lock(mutex_);
  if (op == "stats") {
    Send(StatsJson());
    return;
  }
  if (finished_) return;
  if (op == "shutdown") shutting_down_ = true;
  // One pending flush is enough: coalesce repeats.
  if (op == "flush" && !queue_.empty() && queue_.back().kind == Item::kFlush) return;
  queue_.push_back({op == "bye" ? Item::kBye : op == "shutdown" ? Item::kShutdown : Item::kFlush, {}, 0, Clock::now(), {}});
  wake_.notify_one();
}

void Session::OnPoseCorrection(const json& message) {
  std::string correction_id;
  auto fail = [&](const core::Error& e) {
    std::lock_guard lock(mutex_);
    ++errors_;
    Send(json{{"op", "error"}, {"code", e.reason()}, {"message", e.what()}, {"correction", correction_id}}.dump());
  };
  try {
    RejectUnknownKeys(message, {"op", "id", "session", "nodes", "stamp_tolerance_s"}, "pose_correction");
    if (const json* id = Member(message, "id")) {
      if (!id->is_string() || id->get<std::string>().size() > 64) {
        ThrowInvalid("invalid_correction", "pose_correction.id must be a string of at most 64 bytes");
      }
      correction_id = id->get<std::string>();
    }
    std::string session = id_;
    if (const json* s = Member(message, "session")) {
      if (!s->is_string()) ThrowInvalid("invalid_correction", "pose_correction.session must be a session id");
      session = s->get<std::string>();
      (void)hub_.service().store().GetSession(map_id_, session);  // 404 for another map's session
    }
    const json* nodes = Member(message, "nodes");
    if (nodes == nullptr) ThrowInvalid("invalid_correction", "pose_correction needs nodes");
    double tolerance_s = 0.001;
    tolerance_s = Number(message, "stamp_tolerance_s", tolerance_s, "pose_correction");
    std::vector<storage::NodePose> by_node;
    std::vector<StampedPose> by_stamp;
    ParseCorrectionEntries(*nodes, session, by_node, by_stamp);
    MatchStamps(hub_.service().store(), map_id_, session, by_stamp, tolerance_s, by_node);
    if (hub_.refusion() == nullptr) throw core::Error(core::ErrorCode::kUnavailable, "unavailable", "corrections are not served");
    std::weak_ptr<Session> weak = weak_from_this();
    hub_.refusion()->Submit(map_id_, std::move(by_node), [weak, correction_id](const CorrectionOutcome& outcome) {
      auto self = weak.lock();
      if (!self) return;
      self->AnswerCorrection(correction_id, outcome);
    });
  } catch (const core::Error& e) {
    fail(e);
  }
}

void Session::AnswerCorrection(const std::string& correction_id, const CorrectionOutcome& outcome) {
  std::lock_guard lock(mutex_);
  if (outcome.error) {
    ++errors_;
    Send(json{{"op", "error"}, {"code", outcome.error->reason()}, {"message", outcome.error->what()},
              {"correction", correction_id}}
             .dump());
    return;
  }
  json answer = OutcomeJson(outcome);
  answer["op"] = "correction_applied";
  answer["id"] = correction_id;
  Send(answer.dump());
}

std::string Session::StatsJson() {
  std::vector<double> l(latencies_ms_.begin(), latencies_ms_.end());
  std::sort(l.begin(), l.end());
  auto pct = [&](double q) { return l.empty() ? 0.0 : l[std::min(l.size() - 1, static_cast<size_t>(q * l.size()))]; };
  return json{{"op", "stats"},
              {"session", id_},
              {"received", received_},
              {"queued", queue_.size() + in_pipeline_.load()},
              {"fused", fused_},
              {"acked", acked_},
              {"rejected", rejected_},
              {"errors", errors_},
              {"version", version_},
              {"latency_ms", {{"p50", pct(0.5)}, {"p99", pct(0.99)}}}}
      .dump();
}

void Session::Run() {
  for (;;) {
    Item item;
    {
      std::unique_lock lock(mutex_);
      const auto deadline = batch_.empty() ? Clock::now() + std::chrono::milliseconds(200)
                                           : batch_started_ + std::chrono::duration_cast<Clock::duration>(
                                                                  std::chrono::duration<double>(config_.commit_every_s));
      wake_.wait_until(lock, deadline, [&] { return stopping_ || !queue_.empty(); });
      if (queue_.empty()) {
        const bool stop = stopping_;
        lock.unlock();
        RetryWaiting(/*timeout_only=*/true);
        if (!batch_.empty() && (stop || Clock::now() >= deadline)) Commit();
        if (stop) break;
        continue;
      }
      item = std::move(queue_.front());
      queue_.pop_front();
      queued_bytes_ -= item.bytes.size();
      // The frame in hand still counts against the queue limit until it is in the batch or waiting.
      if (item.kind == Item::kFrame) in_pipeline_.fetch_add(1);
    }
    struct Recount {  // whatever Process did: the pipeline holds the batch and the waiting frames
      Session& s;
      ~Recount() { s.in_pipeline_ = s.batch_.size() + s.waiting_.size(); }
    } recount{*this};
    try {
      Process(item);
    } catch (const std::exception& e) {
      // Not a bad frame (those are core::Errors, answered in Process): memory, a library. The frame
      // is answered and the session goes on.
      SendError(item.seq != 0 ? std::optional<uint64_t>(item.seq) : std::nullopt, "internal",
                std::string("the frame could not be processed: ") + e.what());
    }
  }
  // Stopping: whatever still waits for a pose cannot get one any more.
  for (auto& w : waiting_) SendError(w.item.seq, "no_pose", "the session ended before odometry at this stamp arrived");
  waiting_.clear();
  if (!batch_.empty()) Commit();
  if (rbpf_) TakeRbpfGrid(true);
  std::lock_guard lock(mutex_);
  finished_ = true;
}

void Session::Process(Item& item) {
  if (item.kind == Item::kFlush || item.kind == Item::kBye || item.kind == Item::kShutdown) {
    RetryWaiting(false);
    Commit();
    if (item.kind == Item::kBye && rbpf_) {
      SettleCorrections(kByeCorrectionWaitS);
      TakeRbpfGrid(true);  // stored before bye is answered
    }
    if (item.kind == Item::kBye && slam_) SettleCorrections(kByeCorrectionWaitS);
    {
      std::lock_guard lock(mutex_);
      if (item.kind == Item::kShutdown) {
        Send(json{{"op", "bye"}, {"version", version_}, {"reason", "server_shutdown"}}.dump());
        if (sink_) sink_->Close(1001, "server shutting down");
        sink_.reset();
        return;
      }
      Send(json{{"op", item.kind == Item::kBye ? "bye" : "flushed"}, {"version", version_}}.dump());
      if (item.kind != Item::kBye) return;
      if (sink_) sink_->Close(1000, "bye");
      sink_.reset();
      finished_ = true;
      stopping_ = true;
    }
    hub_.PublishSessions(map_id_);  // finished: watchers see it now, not when it is reaped
    return;
  }
  Ready ready;
  std::optional<int64_t> wait_for;
  try {
    if (!Prepare(item, ready, wait_for)) {
      const int64_t stamp = wait_for.value_or(0);
      waiting_.push_back({std::move(item), stamp, Clock::now()});
      in_pipeline_ = batch_.size() + waiting_.size();
      return;
    }
  } catch (const core::Error& e) {
    SendError(item.seq, e.reason(), e.what());
    return;
  }
  if (batch_.empty()) batch_started_ = Clock::now();
  const bool was_odometry = !ready.fuses;
  batch_.push_back(std::move(ready));
  if (was_odometry && !waiting_.empty()) RetryWaiting(false);
  in_pipeline_ = batch_.size() + waiting_.size();
  size_t fusing = 0;
  for (const auto& r : batch_) fusing += r.fuses;
  // Frames that change nothing (odometry, colour, intrinsics) need no commit: with no fused frame
  // ahead of them they are acknowledged at once, so they do not fill the client's window.
  if (fusing == 0 || fusing >= config_.commit_every_frames || batch_.size() >= config_.queue_max_frames ||
      std::chrono::duration<double>(Clock::now() - batch_started_).count() >= config_.commit_every_s) {
    Commit();
  }
}

bool Session::Prepare(const Item& item, Ready& ready, std::optional<int64_t>& wait_for) {
  const FrameHeader& header = item.header;
  ready.seq = item.seq;
  ready.arrived = item.arrived;
  const std::string_view payload = Payload(header, item.bytes);
  if (header.type == FrameType::kOdometry) {
    if (config_.pose_source == PoseSource::kClient) {
      // Accepted and acknowledged; a client-pose session has no use for it.
      (void)DecodeOdometry(payload);
    } else {
      odometry_.Add(header.stamp_ns, DecodeOdometry(payload));
    }
    ready.fuses = false;
    return true;
  }
  if (header.type < FrameType::kDepth || header.type > FrameType::kIntrinsics) {
    ThrowInvalid("unknown_type", "unknown frame type " + std::to_string(static_cast<int>(header.type)));
  }
  auto sensor_it = config_.sensors.find(header.sensor_id);
  if (sensor_it == config_.sensors.end()) {
    ThrowInvalid("unknown_sensor", "sensor " + std::to_string(header.sensor_id) + " is not in hello");
  }
  SensorConfig& sensor = sensor_it->second;
  if (header.type == FrameType::kIntrinsics) {
    sensor.intrinsics = DecodeIntrinsics(payload);
    sensor.has_intrinsics = true;
    ready.fuses = false;
    return true;
  }
  if (header.type == FrameType::kColor) {
    if (slam_) {
      slam_->AddColor(header.stamp_ns, payload);  // the tracker's grey image (retried waiting depth frames find it)
    } else {
      ValidateColor(payload);
    }
    ready.fuses = false;
    return true;
  }
  const bool type_matches = (header.type == FrameType::kDepth && sensor.type == SensorType::kDepth) ||
                            (header.type == FrameType::kLaser && sensor.type == SensorType::kLaser) ||
                            (header.type == FrameType::kCloud && sensor.type == SensorType::kCloud);
  if (!type_matches) ThrowInvalid("invalid_frame", "frame type does not match sensor " + std::to_string(sensor.id));

  // The pose of the base at the frame's stamp.
  core::Pose3 T_map_base;
  std::optional<core::LaserScan> rbpf_laser_scan;  // decoded once when the filter reads it
  std::optional<DepthImage> slam_depth;  // decoded once when the tracker reads it
  if (config_.pose_source == PoseSource::kClient) {
    const auto pose = ReadPose(header, item.bytes);
    if (!pose) ThrowInvalid("missing_pose", "pose_source client: every sensor frame needs a pose block");
    T_map_base = *pose;
  } else if (config_.pose_source == PoseSource::kRgbdSlam) {
    if (header.type != FrameType::kDepth || sensor.id != config_.slam_depth) {
      ThrowInvalid("invalid_frame", "pose_source rgbd_slam fuses its depth sensor's frames only");
    }
    switch (slam_->FindColor(header.stamp_ns)) {
      case RgbdSlamPoseSource::ColorLookup::kFound:
        break;
      case RgbdSlamPoseSource::ColorLookup::kMissing:
        ThrowInvalid("missing_color", "no colour image within max_color_diff_s of the depth frame's stamp");
      case RgbdSlamPoseSource::ColorLookup::kNotYet:
        wait_for = header.stamp_ns;
        return false;
    }
    slam_depth = DecodeDepth(payload, sensor.intrinsics);
    RgbdTrackOutcome outcome;
    const std::optional<core::Pose3> pose =
        slam_->OnDepth(item.seq, header.stamp_ns, slam_depth->pixels, slam_depth->depth_scale, outcome);
    ready.inliers = outcome.inliers;
    if (!pose) {
      // Not trusted: acknowledged as such and not fused at a guessed pose.
      ready.fuses = false;
      ready.tracking = "tracking_lost";
      return true;
    }
    ready.tracking = outcome.relocalised ? "relocalised" : "tracked";
    ready.loop_closed = outcome.loop_closed;
    if (outcome.loop_closed) correction_due_ = true;
    T_map_base = *pose;
  } else {
    core::Pose3 T_odom_base;
    switch (odometry_.At(header.stamp_ns, T_odom_base)) {
      case core::OdometryBuffer::Lookup::kOk:
        break;
      case core::OdometryBuffer::Lookup::kTooOld:
        ThrowInvalid("no_pose", "the frame is older than the odometry kept");
      case core::OdometryBuffer::Lookup::kNotYet:
      case core::OdometryBuffer::Lookup::kEmpty:
        wait_for = header.stamp_ns;
        return false;
    }
    if (config_.pose_source == PoseSource::kRbpf) {
      if (header.type == FrameType::kLaser && sensor.id == config_.rbpf_laser) {
        // The filter's pose for this scan (it throws, unchanged, for a scan it refuses).
        rbpf_laser_scan = DecodeLaser(payload);
        RbpfScanOutcome outcome;
        T_map_base = rbpf_->OnScan(item.seq, header.stamp_ns, T_odom_base, *rbpf_laser_scan, outcome);
        if (outcome.updated) ready.n_eff = outcome.n_eff;  // no weighting between updates: no N_eff
        if (outcome.trajectory_changed) correction_due_ = true;
        if (outcome.updated) TakeRbpfGrid(false);
      } else {
        T_map_base = rbpf_->OnFrame(item.seq, header.stamp_ns, T_odom_base);
      }
    } else {
      T_map_base = config_.T_map_odom * T_odom_base;
    }
  }
  {
    std::lock_guard pose_lock(pose_mutex_);
    trajectory_.Add(header.stamp_ns, T_map_base);
  }
  const core::Pose3 T_map_sensor = T_map_base * sensor.T_base_sensor;

  core::Points3f points_sensor;
  double max_range = sensor.max_range_m > 0 ? sensor.max_range_m : -1.0;
  if (header.type == FrameType::kDepth) {
    const DepthImage depth = slam_depth ? std::move(*slam_depth) : DecodeDepth(payload, sensor.intrinsics);
    core::DepthOptions options;
    options.min_range_m = sensor.min_range_m;
    options.max_range_m = sensor.max_range_m;
    points_sensor = core::BackProject(depth.pixels.data(), depth.width, depth.height, sensor.intrinsics,
                                      depth.depth_scale, options);
  } else if (header.type == FrameType::kLaser) {
    core::ScanPoints scan =
        core::LaserToPoints(rbpf_laser_scan ? *rbpf_laser_scan : DecodeLaser(payload), sensor.max_range_m);
    points_sensor = std::move(scan.points_sensor);
    max_range = scan.max_range_m;
  } else {
    points_sensor = DecodeCloud(payload);
    if (sensor.min_range_m > 0) {
      std::erase_if(points_sensor, [&](const Eigen::Vector3f& p) { return p.norm() < sensor.min_range_m; });
    }
  }
  const auto& pt = config_.filters.pass_through;
  if (pt && !pt->in_map_frame) points_sensor = core::PassThrough(points_sensor, pt->min, pt->max);
  // The frame is recorded in its sensor frame (docs/refusion.md). Filters that work in the map frame
  // (a map-frame box, outlier removal, voxel grid, MLS) run at the pose the frame arrived with and
  // their output is taken back to the sensor frame; without them the sensor-frame points are
  // recorded as they are, so a record does not depend on the pose it first had.
  const auto& f = config_.filters;
  const bool map_frame_filters = (pt && pt->in_map_frame) || f.statistical_outlier || f.voxel_grid || f.mls;
  if (map_frame_filters) {
    core::Points3f points_map = core::Transform(points_sensor, T_map_sensor);
    if (pt && pt->in_map_frame) points_map = core::PassThrough(points_map, pt->min, pt->max);
    points_map = core::ApplyCloudFilters(points_map, config_.filters);
    points_sensor = core::Transform(points_map, T_map_sensor.inverse());
  } else {
    std::erase_if(points_sensor, [](const Eigen::Vector3f& p) { return !p.allFinite(); });
  }
  auto relative = std::make_shared<const core::RelativeScan>(
      core::MakeRelativeScan(points_sensor, sensor.T_base_sensor, max_range, config_.record));
  ready.points_map = core::PointsInMap(*relative, T_map_base);
  ready.origin_map = core::OriginInMap(*relative, T_map_base);
  if (!InBounds(ready.points_map, ready.origin_map, resolution_m_)) {
    ThrowInvalid("out_of_bounds", "points or sensor origin outside the map's representable volume");
  }
  ready.max_range_m = max_range;
  ready.stamp_ns = header.stamp_ns;
  ready.T_map_base = T_map_base;
  ready.relative = std::move(relative);
  ready.fuses = true;
  return true;
}

void Session::RetryWaiting(bool timeout_only) {
  const auto now = Clock::now();
  while (!waiting_.empty()) {
    Waiting& w = waiting_.front();
    // Timed out from when it began to wait, not from its arrival: a backlog in the queue is not
    // the odometry's (or colour image's) fault.
    if (std::chrono::duration<double>(now - w.since).count() > config_.pose_timeout_s) {
      if (slam_) {
        SendError(w.item.seq, "missing_color", "no colour image at the depth frame's stamp arrived within pose_timeout_s");
      } else {
        SendError(w.item.seq, "no_pose", "no odometry at the frame's stamp arrived within pose_timeout_s");
      }
      waiting_.pop_front();
      continue;
    }
    if (timeout_only) return;
    Ready ready;
    std::optional<int64_t> wait_for;
    try {
      if (!Prepare(w.item, ready, wait_for)) return;  // still waiting: later frames wait behind it
    } catch (const core::Error& e) {
      SendError(w.item.seq, e.reason(), e.what());
      waiting_.pop_front();
      continue;
    }
    if (batch_.empty()) batch_started_ = Clock::now();
    batch_.push_back(std::move(ready));
    waiting_.pop_front();
  }
}

void Session::Commit() {
  if (batch_.empty()) return;
  std::vector<Ready> batch;
  batch.swap(batch_);
  in_pipeline_ = waiting_.size();
  uint64_t version;
  bool any = false;
  for (const auto& r : batch) any = any || r.fuses;
  std::vector<std::pair<uint64_t, core::Error>> refused;  // frames over the fusion budget
  if (any) {
    const json source = {{"kind", "stream"},
                         {"robot", config_.robot},
                         {"session", id_},
                         {"seq_from", batch.front().seq},
                         {"seq_to", batch.back().seq},
                         {"frames", batch.size()}};
    try {
      std::vector<core::RecordedScan> measured;
      const auto result = hub_.service().Modify(
          map_id_, source.dump(),
          [&](core::OccupancyMap& map) {
            core::ChangeSet all;
            measured.clear();  // (a retry after a throw starts afresh)
            refused.clear();
            for (const auto& r : batch) {
              if (!r.fuses) continue;
              // Bounds and values were checked in Prepare, so only the fusion budget can refuse a
              // frame here, and it does so before the frame changes the map: the others still fuse.
              core::ChangeSet changes;
              try {
                changes = map.InsertPointCloud(r.points_map, r.origin_map, r.max_range_m, &measured.emplace_back(),
                                               hub_.fusion_budget());
                measured.back().node = core::RecordedScan::Node{id_, r.seq, r.stamp_ns, r.T_map_base};
                measured.back().relative = r.relative;
              } catch (const core::Error& e) {
                if (e.code() != core::ErrorCode::kPayloadTooLarge && e.code() != core::ErrorCode::kUnprocessable) throw;
                measured.pop_back();
                refused.emplace_back(r.seq, e);
                continue;
              }
              all = all.empty() ? std::move(changes) : core::Compose(all, changes);
            }
            return all;
          },
          &measured);
      version = result.version;
    } catch (const core::Error& e) {
      for (const auto& r : batch) {
        SendError(r.seq, e.code() == core::ErrorCode::kNotFound ? "map_not_found" : "storage_error",
                  "the commit failed; the frame is not in the map");
      }
      if (e.code() == core::ErrorCode::kNotFound) {
        std::lock_guard lock(mutex_);
        if (sink_) sink_->Close(4004, "the map was deleted");
        stopping_ = true;
      }
      return;
    }
  } else {
    try {
      version = hub_.service().LatestVersion(map_id_);
    } catch (const core::Error&) {
      version = version_;
    }
  }
  for (const auto& [seq, error] : refused) SendError(seq, error.reason(), error.what());
  auto was_refused = [&](uint64_t seq) {
    return std::any_of(refused.begin(), refused.end(), [&](const auto& f) { return f.first == seq; });
  };
  PublishPose();
  {
    std::lock_guard lock(mutex_);
    version_ = std::max(version_, version);
    for (const auto& r : batch) {
      if (was_refused(r.seq)) continue;
      fused_ += r.fuses;
      SendAck(r, version);
    }
  }
  if (rbpf_ || slam_) {
    for (const auto& r : batch) {
      if (!r.fuses || was_refused(r.seq)) continue;
      if (rbpf_) rbpf_->MarkCommitted(r.seq);
      if (slam_) slam_->MarkCommitted(r.seq);
    }
    MaybeSendCorrection();
  }
}

namespace {

json PointsJson(const std::vector<Trajectory::Point>& points, size_t from) {
  json list = json::array();
  for (size_t i = from; i < points.size(); ++i) {
    const auto& p = points[i].position_m;
    list.push_back({p[0], p[1], p[2]});
  }
  return list;
}

json CurrentJson(const std::optional<Trajectory::Current>& current) {
  if (!current) return nullptr;
  return {{"T_map_base", current->pose}, {"stamp_ns", current->stamp_ns}};
}

}  // namespace

void Session::PublishPose() {
  json event;
  {
    std::lock_guard pose_lock(pose_mutex_);
    if (!trajectory_.current()) return;
    const auto& points = trajectory_.points();
    // After a thinning the indices changed: send the whole trail again.
    const bool full = trajectory_.generation() != pose_sent_generation_ || pose_sent_points_ > points.size();
    const size_t from = full ? 0 : pose_sent_points_;
    event = {{"session", id_},
             {"robot", config_.robot},
             {"pose", CurrentJson(trajectory_.current())},
             {"trajectory_from", from},
             {"trajectory", PointsJson(points, from)},
             {"trajectory_points", points.size()}};
    pose_sent_generation_ = trajectory_.generation();
    pose_sent_points_ = points.size();
  }
  hub_.service().feed().Publish(map_id_, "pose", event.dump());
}

SessionSample Session::Sample() {
  std::lock_guard lock(mutex_);
  return {map_id_, id_, received_, fused_, rejected_, errors_, queue_.size() + in_pipeline_.load(), sink_ != nullptr};
}

json Session::Describe(bool with_trajectory) {
  json j;
  {
    std::lock_guard lock(mutex_);
    j = {{"id", id_},
         {"robot", config_.robot},
         {"map_id", map_id_},
         {"pose_source", PoseSourceName(config_.pose_source)},
         {"connected", sink_ != nullptr},
         {"finished", finished_},
         {"frames_received", received_},
         {"frames_fused", fused_},
         {"version", version_}};
  }
  std::lock_guard pose_lock(pose_mutex_);
  j["pose"] = CurrentJson(trajectory_.current());
  j["poses_seen"] = trajectory_.poses_seen();
  j["trajectory_points"] = trajectory_.points().size();
  j["trajectory_step_m"] = trajectory_.step_m();
  if (with_trajectory) j["trajectory"] = PointsJson(trajectory_.points(), 0);
  return j;
}

void Session::SendAck(const Ready& r, uint64_t version) {
  // mutex_ held
  ++acked_;
  in_flight_.erase(r.seq);
  recent_acks_.emplace_back(r.seq, version);
  if (recent_acks_.size() > 8192) recent_acks_.pop_front();
  latencies_ms_.push_back(std::chrono::duration<double, std::milli>(Clock::now() - r.arrived).count());
  if (latencies_ms_.size() > 1000) latencies_ms_.pop_front();
  json ack = {{"op", "ack"}, {"seq", r.seq}, {"version", version}};
  if (config_.pose_source == PoseSource::kRbpf && r.fuses) {
    // Where the server fused the frame (docs/protocol.md#rbpf); a later correction may move it.
    const auto a = core::PoseToArray(r.T_map_base);
    ack["T_map_base"] = json(std::vector<double>(a.begin(), a.end()));
    if (r.n_eff) ack["n_eff"] = *r.n_eff;
  }
  if (config_.pose_source == PoseSource::kRgbdSlam && r.tracking != nullptr) {
    ack["tracking"] = r.tracking;
    ack["inliers"] = r.inliers;
    if (r.loop_closed) ack["loop_closed"] = true;
    if (r.fuses) {
      const auto a = core::PoseToArray(r.T_map_base);
      ack["T_map_base"] = json(std::vector<double>(a.begin(), a.end()));
    }
  }
  Send(ack.dump());
}

void Session::TakeRbpfGrid(bool force) {
  const auto now = Clock::now();
  if (!force && std::chrono::duration<double>(now - rbpf_grid_taken_).count() < config_.rbpf->grid_period_s) return;
  const size_t scans = rbpf_->scans();
  // Already taken and stored at these scans (bye stores it, then the end of Run asks again). Only
  // this thread writes rbpf_grid_scans_, so it reads it without the lock.
  if (scans != 0 && scans == rbpf_grid_scans_ && scans == rbpf_grid_saved_scans_) return;
  rbpf_grid_taken_ = now;
  auto grid = std::make_shared<const core::Grid2d>(rbpf_->Grid());
  {
    std::lock_guard lock(grid_mutex_);
    rbpf_grid_ = grid;
    rbpf_grid_scans_ = scans;
  }
  // Stored at the end and every kGridSavePeriodS meanwhile, so that the grid outlives the session
  // and a crash loses at most that much of it (GET .../grid answers from the store then).
  if (scans == 0 || scans == rbpf_grid_saved_scans_ ||
      (!force && std::chrono::duration<double>(now - rbpf_grid_saved_).count() < kGridSavePeriodS)) {
    return;
  }
  rbpf_grid_saved_ = now;
  rbpf_grid_saved_scans_ = scans;
  try {
    hub_.service().store().SaveSessionGrid(map_id_, id_, *grid, scans);
  } catch (const core::Error&) {
    // The map was deleted, or the store failed: the live grid is still served; the stored one is
    // older or missing.
  }
}

std::shared_ptr<const core::Grid2d> Session::RbpfGrid(size_t* scans) {
  std::lock_guard lock(grid_mutex_);
  if (scans != nullptr) *scans = rbpf_grid_scans_;
  return rbpf_grid_;
}

void Session::SettleCorrections(double max_wait_s) {
  if ((!rbpf_ && !slam_) || hub_.refusion() == nullptr) return;
  const auto deadline = Clock::now() + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(max_wait_s));
  auto idle = [&] {
    while (correction_in_flight_.load() && Clock::now() < deadline) {
      std::this_thread::sleep_for(std::chrono::milliseconds(5));
    }
    return !correction_in_flight_.load();
  };
  if (!idle()) return;
  correction_due_ = true;  // compare every committed frame with the final trajectory
  MaybeSendCorrection();
  (void)idle();
}

void Session::MaybeSendCorrection() {
  if ((!rbpf_ && !slam_) || !correction_due_ || correction_in_flight_.load() || hub_.refusion() == nullptr) {
    return;
  }
  std::vector<storage::NodePose> poses = rbpf_ ? rbpf_->CorrectedPoses(id_) : slam_->CorrectedPoses(id_);
  correction_due_ = false;
  if (poses.empty()) return;
  correction_in_flight_ = true;
  const std::string correction_id = (rbpf_ ? "rbpf-" : "slam-") + std::to_string(++corrections_sent_);
  std::weak_ptr<Session> weak = weak_from_this();
  try {
    hub_.refusion()->Submit(map_id_, std::move(poses), [weak, correction_id](const CorrectionOutcome& outcome) {
      auto self = weak.lock();
      if (!self) return;
      self->correction_in_flight_ = false;
      self->AnswerCorrection(correction_id, outcome);
    });
  } catch (const core::Error& e) {
    // Refused before queueing (a re-fusion busy with too much, shutting down): tried again after
    // the next scan that moves the trajectory.
    correction_in_flight_ = false;
    SendError(std::nullopt, e.reason(), std::string(rbpf_ ? "rbpf" : "slam") + " correction not sent: " + e.what());
  }
}

void Session::SendError(std::optional<uint64_t> seq, const std::string& code, const std::string& message) {
  std::lock_guard lock(mutex_);
  if (seq) return SendFrameError(*seq, code, message);
  ++errors_;
  Send(json{{"op", "error"}, {"code", code}, {"message", message}}.dump());
}

}  // namespace mapfuse::api
