// Re-fusion after pose corrections (issue 10, docs/refusion.md), end to end against a real
// mapfused over the streaming protocol and the REST trajectory route.
//   build/bench/refusion_bench [depth_frames=1000] [laser_scans=10000]
// Datasets under $MAPFUSE_DATA_DIR (default: shared/data beside the repo): open3d-tum-frame/TUM_depth.png,
// carmen-corrected/intel-corrected.log.gz, pcl-office/office1.pcd (freiburg-079 too, if present).
// Parts, each printing its figures:
//   1. depth, 5 cm map: the real TUM depth image streamed as every frame along a synthetic
//      trajectory at drifted poses (record cell 5 cm), then one PUT of the true poses of every node;
//      stored bytes per frame, and the bytes of the record alone (computed here with the core API);
//   2. laser, 10 cm map: the Intel log at noisy poses (seeded, sigma 5 cm and 1 deg), corrected
//      with the log's own poses as TUM text;
//   3. the latency of a correction while two other robots stream laser scans at 10 Hz into the map,
//      and whether their acks kept coming;
//   4. record sizes (office1.pcd, laser scans) and the database growth per hour they imply.
// Prints figures, never asserts timings. Any error status, error op or out-of-order ack: printed,
// exit code 1.
#include <opencv2/imgcodecs.hpp>
#include <pcl/io/pcd_io.h>
#include <pcl/point_types.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <functional>
#include <mutex>
#include <nlohmann/json.hpp>
#include <numbers>
#include <optional>
#include <random>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include "mapfuse/core/pose.h"
#include "mapfuse/core/relative_scan.h"
#include "mapfuse/core/sensor.h"
#include "mapfuse/storage/store.h"
#include "mapfuse/tools/carmen.h"
#include "mapfuse/tools/protocol.h"
#include "testing/http_client.h"
#include "testing/server_process.h"
#include "testing/ws_client.h"

using nlohmann::json;
using Clock = std::chrono::steady_clock;
namespace core = mapfuse::core;
namespace tools = mapfuse::tools;
namespace testing = mapfuse::testing;

namespace {

constexpr double kDeg = std::numbers::pi / 180.0;
constexpr uint32_t kCommitEveryFrames = 10;
// Frames sent and not yet acknowledged. A frame is acknowledged only once its commit is durable, so
// a window below commit.every_frames would wait commit.every_s (1 s) for every commit: two commits'
// worth keeps the pipeline full and stays well inside queue.max_frames (64).
constexpr int kWindow = 2 * kCommitEveryFrames;
constexpr double kLaserMaxRangeM = 30.0;  // as `mapfuse replay carmen`
constexpr double kLaserHeightM = 0.3;

struct BenchError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

[[noreturn]] void Fail(const std::string& what) { throw BenchError(what); }

double Seconds(Clock::time_point from, Clock::time_point to = Clock::now()) {
  return std::chrono::duration<double>(to - from).count();
}

std::filesystem::path DataFile(const std::string& relative, bool required = true) {
  std::filesystem::path dir = MAPFUSE_BENCH_DATA_DIR;
  if (const char* env = std::getenv("MAPFUSE_DATA_DIR"); env != nullptr && *env != '\0') dir = env;
  std::filesystem::path path = dir / relative;
  if (required && !std::filesystem::exists(path)) {
    Fail("dataset " + relative + " not found under " + dir.string() + "; set MAPFUSE_DATA_DIR");
  }
  return path;
}

json Expect(const testing::HttpResponse& r, int status, const std::string& what) {
  if (r.status != status) {
    Fail(what + ": HTTP " + std::to_string(r.status) + " (expected " + std::to_string(status) + "): " +
         r.body.substr(0, 500));
  }
  json j = json::parse(r.body, nullptr, false);
  if (j.is_discarded()) Fail(what + ": the answer is not JSON: " + r.body.substr(0, 200));
  return j;
}

std::string MapPath(int64_t map, const std::string& rest = {}) { return "/v1/maps/" + std::to_string(map) + rest; }

int64_t CreateMap(testing::HttpClient& http, const std::string& name, double resolution_m) {
  const json m = Expect(http.Post("/v1/maps", json{{"name", name}, {"resolution_m", resolution_m}}.dump()), 201,
                        "POST /v1/maps");
  return m.at("id").get<int64_t>();
}

uint64_t StoredBytes(testing::HttpClient& http, int64_t map) {
  const json m = Expect(http.Get(MapPath(map)), 200, "GET " + MapPath(map));
  return m.at("stats").at("stored_bytes").get<uint64_t>();
}

json ReceiveJson(testing::WsClient& ws, const std::string& what) {
  std::optional<testing::WsMessage> m = ws.Receive();
  if (!m) Fail(what + ": the server closed the stream (close code " + std::to_string(ws.close_code()) + ")");
  if (!m->text) Fail(what + ": unexpected binary message");
  json j = json::parse(m->data, nullptr, false);
  if (!j.is_object()) Fail(what + ": not a JSON object: " + m->data.substr(0, 200));
  if (j.value("op", "") == "error") Fail(what + ": " + m->data);
  return j;
}

int64_t StampNs(int i) { return 1'000'000'000LL + static_cast<int64_t>(i) * 100'000'000LL; }

std::string TumStamp(int64_t ns) {
  char b[48];
  std::snprintf(b, sizeof b, "%lld.%09lld", static_cast<long long>(ns / 1'000'000'000LL),
                static_cast<long long>(ns % 1'000'000'000LL));
  return b;
}

tools::FrameMeta Meta(uint64_t seq, int64_t stamp_ns, const core::Pose3& T_map_base) {
  tools::FrameMeta meta;
  meta.sensor_id = 0;
  meta.seq = seq;
  meta.stamp_ns = stamp_ns;
  meta.T_map_base = core::PoseToArray(T_map_base);
  return meta;
}

// ---------------------------------------------------------------- one session, as fast as acks allow

struct Streamed {
  std::string session;
  double seconds = 0;
  uint64_t version = 0;  // of the last ack
};

// Streams `count` frames (frame(i) is the whole message of seq i + 1) with at most kWindow
// unacknowledged, flushes after the last, waits for every ack (in order) and ends with bye.
Streamed StreamAll(uint16_t port, int64_t map, const json& hello, int count,
                   const std::function<std::string(int)>& frame) {
  testing::WsClient ws(port, MapPath(map, "/stream"), "mapfuse.v1", 600);
  ws.SendText(hello.dump());
  const json welcome = ReceiveJson(ws, "hello");
  if (welcome.value("op", "") != "welcome") Fail("hello: expected welcome, got " + welcome.dump());
  Streamed out;
  out.session = welcome.value("session", "");
  const auto start = Clock::now();
  int sent = 0, acked = 0;
  bool flushed = false;
  while (acked < count) {
    while (sent < count && sent - acked < kWindow) {
      ws.SendBinary(frame(sent));
      ++sent;
    }
    if (sent == count && !flushed) {
      ws.SendText(R"({"op":"flush"})");
      flushed = true;
    }
    const json j = ReceiveJson(ws, "stream of map " + std::to_string(map));
    if (j.value("op", "") != "ack") continue;  // flushed, stats
    const int seq = j.value("seq", 0);
    if (seq != acked + 1) Fail("ack of seq " + std::to_string(seq) + " where " + std::to_string(acked + 1) + " was due");
    ++acked;
    out.version = j.value("version", uint64_t{0});
  }
  out.seconds = Seconds(start);
  ws.SendText(R"({"op":"bye"})");
  for (;;) {
    const json j = ReceiveJson(ws, "bye");
    if (j.value("op", "") == "bye") break;
  }
  return out;
}

struct Outcome {
  json answer;
  double seconds = 0;  // send to answer, at the client
};

Outcome PutTrajectory(uint16_t port, int64_t map, const std::string& session, const std::string& body,
                      const std::string& type) {
  testing::HttpClient http(port, 3600);
  const auto t0 = Clock::now();
  const auto r = http.Put(MapPath(map, "/sessions/" + session + "/trajectory"), body, type);
  Outcome o;
  o.seconds = Seconds(t0);
  o.answer = Expect(r, 200, "PUT trajectory of session " + session);
  return o;
}

json NodesJson(const std::vector<core::Pose3>& poses) {
  json nodes = json::array();
  for (size_t i = 0; i < poses.size(); ++i) {
    nodes.push_back({{"node", i + 1}, {"T_map_base", core::PoseToArray(poses[i])}});
  }
  return json{{"nodes", std::move(nodes)}};
}

std::string TumText(const std::vector<core::Pose3>& poses) {
  std::string text = "# timestamp tx ty tz qx qy qz qw\n";
  char b[256];
  for (size_t i = 0; i < poses.size(); ++i) {
    const auto p = core::PoseToArray(poses[i]);
    std::snprintf(b, sizeof b, "%s %.17g %.17g %.17g %.17g %.17g %.17g %.17g\n", TumStamp(StampNs(static_cast<int>(i))).c_str(),
                  p[0], p[1], p[2], p[3], p[4], p[5], p[6]);
    text += b;
  }
  return text;
}

void PrintOutcome(const char* what, const Outcome& o, int frames, const char* unit) {
  const json& a = o.answer;
  const int replayed = a.value("frames_replayed", 0);
  std::printf("  %s: %d %s re-fused (%d moved, %d nodes moved, max %.3f m / %.2f deg) in %.2f s = %.0f %s/s; "
              "changed_leaves %llu, server seconds %.2f (rebuild %.2f, commit %.2f), from_version %llu, new version %llu\n",
              what, replayed, unit, a.value("frames_moved", 0), a.value("nodes_moved", 0),
              a.value("max_translation_m", 0.0), a.value("max_rotation_deg", 0.0), o.seconds,
              o.seconds > 0 ? replayed / o.seconds : 0.0, unit,
              static_cast<unsigned long long>(a.value("changed_leaves", uint64_t{0})), a.value("seconds", 0.0),
              a.value("rebuild_seconds", 0.0), a.value("commit_seconds", 0.0),
              static_cast<unsigned long long>(a.value("from_version", uint64_t{0})),
              static_cast<unsigned long long>(a.value("version", uint64_t{0})));
  if (replayed < frames) {
    std::printf("  (note: %d %s in the map, %d replayed)\n", frames, unit, replayed);
  }
}

// ---------------------------------------------------------------- records, computed locally

struct RecordSize {
  size_t points_in = 0;
  size_t points_kept = 0;
  size_t encoded = 0;
  size_t stored = 0;  // zstd 3, as Store stores it
};

RecordSize Record(const core::Points3f& points_sensor, const core::Pose3& T_base_sensor, double max_range_m,
                  double cell_m) {
  core::RelativeScanOptions options;
  options.cell_m = cell_m;
  const core::RelativeScan scan = core::MakeRelativeScan(points_sensor, T_base_sensor, max_range_m, options);
  const std::string encoded = core::EncodeRelativeScan(scan);
  return {points_sensor.size(), scan.points.size(), encoded.size(), mapfuse::storage::Store::Compress(encoded, 3).size()};
}

void PrintRecord(const char* what, const RecordSize& r) {
  std::printf("  %-46s %7zu points -> %6zu kept, encoded %7zu B, zstd %7zu B (%.2f B/kept point)\n", what, r.points_in,
              r.points_kept, r.encoded, r.stored, r.points_kept ? static_cast<double>(r.stored) / r.points_kept : 0.0);
}

// The points the server records for a CARMEN scan (LaserToPoints, non-finite dropped) and its range.
core::ScanPoints LaserPoints(const tools::CarmenLaser& l) {
  const tools::BeamGeometry beams = tools::CarmenBeamGeometry(l.ranges_m.size());
  core::LaserScan scan;
  scan.angle_min = static_cast<float>(beams.angle_min_rad);
  scan.angle_increment = static_cast<float>(beams.angle_increment_rad);
  scan.range_min = 0.01f;
  scan.range_max = static_cast<float>(kLaserMaxRangeM);
  scan.ranges = l.ranges_m;
  core::ScanPoints p = core::LaserToPoints(scan, kLaserMaxRangeM);
  std::erase_if(p.points_sensor, [](const Eigen::Vector3f& q) { return !q.allFinite(); });
  return p;
}

core::Pose3 LaserMount() {
  core::Pose3 T = core::Pose3::Identity();
  T.translation() = Eigen::Vector3d(0, 0, kLaserHeightM);
  return T;
}

std::vector<tools::CarmenLaser> Scans(const std::filesystem::path& log) {
  std::vector<tools::CarmenLaser> scans;
  for (const auto& m : tools::ReadCarmenLog(log).messages) {
    if (m.kind == tools::CarmenMessage::Kind::kLaser) scans.push_back(m.laser);
  }
  if (scans.empty()) Fail(log.string() + " has no FLASER line");
  return scans;
}

std::string LaserFrame(uint64_t seq, int64_t stamp_ns, const core::Pose3& T_map_base, const tools::CarmenLaser& l) {
  const tools::BeamGeometry beams = tools::CarmenBeamGeometry(l.ranges_m.size());
  tools::LaserScan scan;
  scan.angle_min_rad = static_cast<float>(beams.angle_min_rad);
  scan.angle_increment_rad = static_cast<float>(beams.angle_increment_rad);
  scan.range_min_m = 0.01f;
  scan.range_max_m = static_cast<float>(kLaserMaxRangeM);
  scan.ranges_m = l.ranges_m;
  return tools::EncodeLaserScan(Meta(seq, stamp_ns, T_map_base), scan);
}

json LaserHello(const std::string& robot, uint32_t commit_every_frames) {
  return {{"op", "hello"},
          {"protocol", 1},
          {"robot", robot},
          {"pose_source", "client"},
          {"sensors",
           {{{"id", 0},
             {"type", "laser"},
             {"T_base_sensor", {0, 0, kLaserHeightM, 0, 0, 0, 1}},
             {"max_range_m", kLaserMaxRangeM}}}},
          {"commit", {{"every_frames", commit_every_frames}, {"every_s", 1.0}}},
          {"queue", {{"max_frames", 64}}}};
}

// ---------------------------------------------------------------- a robot streaming at a fixed rate

// Streams laser scans at `rate_hz` (true poses, the log from `offset` on) until Stop(). A sender
// thread keeps the schedule (holding back while 32 frames are unacknowledged); a reader thread
// takes every message as it arrives and records each ack's time and send-to-ack latency.
class Robot {
 public:
  struct Ack {
    Clock::time_point at;
    double latency_ms;
  };

  Robot(uint16_t port, int64_t map, std::string name, const std::vector<tools::CarmenLaser>& scans, size_t offset,
        double rate_hz)
      : ws_(port, MapPath(map, "/stream"), "mapfuse.v1", 120), name_(std::move(name)), scans_(scans),
        offset_(offset), rate_hz_(rate_hz) {
    ws_.SendText(LaserHello(name_, 1).dump());
    const json welcome = ReceiveJson(ws_, name_ + " hello");
    if (welcome.value("op", "") != "welcome") Fail(name_ + ": expected welcome, got " + welcome.dump());
    sender_ = std::thread([this] { Guard([this] { Send(); }); });
    reader_ = std::thread([this] { Guard([this] { Read(); }); });
  }

  ~Robot() {
    stop_ = true;
    if (sender_.joinable()) sender_.join();
    if (reader_.joinable()) reader_.join();
  }

  // Stops sending, waits for every ack, says bye. Throws what went wrong in the threads.
  void Stop() {
    stop_ = true;
    sender_.join();
    reader_.join();
    if (!error_.empty()) Fail(name_ + ": " + error_);
    ws_.SendText(R"({"op":"bye"})");
    for (;;) {
      const json j = ReceiveJson(ws_, name_ + " bye");
      if (j.value("op", "") == "bye") break;
    }
  }

  [[nodiscard]] const std::string& name() const { return name_; }
  [[nodiscard]] int held_back() const { return held_back_; }
  [[nodiscard]] int sent() const { return sent_; }
  [[nodiscard]] std::string error() {
    std::lock_guard lock(mutex_);
    return error_;
  }
  [[nodiscard]] std::vector<Ack> acks() {
    std::lock_guard lock(mutex_);
    return acks_;
  }

 private:
  void Guard(const std::function<void()>& f) {
    try {
      f();
    } catch (const std::exception& e) {
      std::lock_guard lock(mutex_);
      if (error_.empty()) error_ = e.what();
      stop_ = true;
      sending_done_ = true;
    }
  }

  void Send() {
    const auto start = Clock::now();
    for (int n = 1; !stop_; ++n) {
      std::this_thread::sleep_until(
          start + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>((n - 1) / rate_hz_)));
      bool held = false;
      while (!stop_ && n - 1 - acked_.load() >= 32) {
        held = true;
        std::this_thread::sleep_for(std::chrono::milliseconds(1));
      }
      if (stop_) break;
      if (held) ++held_back_;
      const tools::CarmenLaser& l = scans_[(offset_ + n - 1) % scans_.size()];
      const std::string frame =
          LaserFrame(n, StampNs(n - 1), core::PoseFromPlanar(l.x_m, l.y_m, l.theta_rad), l);
      {
        std::lock_guard lock(mutex_);
        sent_at_.push_back(Clock::now());
      }
      ws_.SendBinary(frame);
      sent_ = n;
    }
    sending_done_ = true;  // before the flush: its answer may come at once
    ws_.SendText(R"({"op":"flush"})");
  }

  void Read() {
    bool flushed = false;
    while (!(sending_done_ && flushed && acked_.load() == sent_.load())) {
      const json j = ReceiveJson(ws_, name_);
      const std::string op = j.value("op", "");
      if (op == "flushed") {  // only the final flush is sent
        flushed = true;
        continue;
      }
      if (op != "ack") continue;
      const int seq = j.value("seq", 0);
      if (seq != acked_.load() + 1) {
        Fail("ack of seq " + std::to_string(seq) + " where " + std::to_string(acked_.load() + 1) + " was due");
      }
      const auto now = Clock::now();
      {
        std::lock_guard lock(mutex_);
        acks_.push_back({now, std::chrono::duration<double, std::milli>(now - sent_at_.at(seq - 1)).count()});
      }
      acked_ = seq;
    }
  }

  testing::WsClient ws_;
  const std::string name_;
  const std::vector<tools::CarmenLaser>& scans_;
  const size_t offset_;
  const double rate_hz_;
  std::atomic<bool> stop_{false};
  std::atomic<bool> sending_done_{false};
  std::atomic<int> sent_{0};
  std::atomic<int> acked_{0};
  std::atomic<int> held_back_{0};
  std::mutex mutex_;
  std::vector<Clock::time_point> sent_at_;
  std::vector<Ack> acks_;
  std::string error_;
  std::thread sender_, reader_;
};

struct AckWindow {
  int acks = 0;
  double longest_gap_ms = 0;  // between consecutive acks (or the window's ends) inside the window
  double max_latency_ms = 0;
};

AckWindow AcksDuring(const std::vector<Robot::Ack>& acks, Clock::time_point from, Clock::time_point to) {
  AckWindow w;
  Clock::time_point last = from;
  for (const auto& a : acks) {
    if (a.at < from || a.at > to) continue;
    ++w.acks;
    w.longest_gap_ms = std::max(w.longest_gap_ms, std::chrono::duration<double, std::milli>(a.at - last).count());
    w.max_latency_ms = std::max(w.max_latency_ms, a.latency_ms);
    last = a.at;
  }
  w.longest_gap_ms = std::max(w.longest_gap_ms, std::chrono::duration<double, std::milli>(to - last).count());
  return w;
}

// ---------------------------------------------------------------- part 1: depth

struct DepthFigures {
  double stored_per_frame = 0;
  size_t record_cell_5cm = 0;
  size_t record_cell_2_5cm = 0;
};

// A camera mounted 1 m above the base, looking along the base's x (optical frame: z forward,
// x right, y down).
core::Pose3 CameraMount() {
  core::Pose3 T = core::Pose3::Identity();
  T.linear() << 0, 0, 1, -1, 0, 0, 0, -1, 0;
  T.translation() = Eigen::Vector3d(0, 0, 1.0);
  return T;
}

DepthFigures RunDepth(uint16_t port, testing::HttpClient& http, int frames) {
  const auto png = DataFile("open3d-tum-frame/TUM_depth.png");
  const cv::Mat image = cv::imread(png.string(), cv::IMREAD_ANYDEPTH);
  if (image.empty() || image.type() != CV_16UC1 || image.cols != 640 || image.rows != 480) {
    Fail(png.string() + " is not a 640x480 16-bit depth image");
  }
  std::vector<uint16_t> depth(image.begin<uint16_t>(), image.end<uint16_t>());
  tools::DepthImage raw;
  raw.width = 640;
  raw.height = 480;
  raw.encoding = tools::DepthEncoding::kRaw16;
  raw.depth_scale = 5000;
  raw.data.assign(reinterpret_cast<const char*>(depth.data()), depth.size() * 2);

  // The true trajectory: 1 cm forward and 0.3 deg left per frame (an arc of 1.9 m radius); the
  // poses sent drift by 0.5 mm, 0.3 mm and 0.01 deg of yaw more each frame (at frame 1000: 0.58 m, 10 deg).
  std::vector<core::Pose3> truth, drifted;
  double x = 0, y = 0, yaw = 0;
  for (int i = 0; i < frames; ++i) {
    truth.push_back(core::PoseFromPlanar(x, y, yaw));
    core::Pose3 drift = core::PoseFromPlanar(0.0005 * i, 0.0003 * i, 0.01 * kDeg * i);
    drifted.push_back(drift * truth.back());
    x += 0.01 * std::cos(yaw);
    y += 0.01 * std::sin(yaw);
    yaw += 0.3 * kDeg;
  }

  const int64_t map = CreateMap(http, "refusion-depth", 0.05);
  const auto mount = core::PoseToArray(CameraMount());
  const json hello = {{"op", "hello"},
                      {"protocol", 1},
                      {"robot", "depth-robot"},
                      {"pose_source", "client"},
                      {"sensors",
                       {{{"id", 0},
                         {"type", "depth"},
                         {"T_base_sensor", mount},
                         {"intrinsics",
                          {{"fx", 525}, {"fy", 525}, {"cx", 319.5}, {"cy", 239.5}, {"width", 640}, {"height", 480}}}}}},
                      {"commit", {{"every_frames", kCommitEveryFrames}, {"every_s", 1.0}}},
                      {"queue", {{"max_frames", 64}}},
                      {"record", {{"cell_m", 0.05}}}};
  std::printf("1. depth, 5 cm map: %d frames of open3d-tum-frame/TUM_depth.png (640x480, raw 16-bit, fx=fy=525), "
              "record cell 5 cm, commit every %u, %d in flight\n",
              frames, kCommitEveryFrames, kWindow);
  std::fflush(stdout);
  const Streamed s = StreamAll(port, map, hello, frames, [&](int i) {
    return tools::EncodeDepthImage(Meta(i + 1, StampNs(i), drifted[i]), raw);
  });
  const uint64_t stored_before = StoredBytes(http, map);
  std::printf("  streamed %d frames at drifted poses in %.2f s = %.1f frames/s (head version %llu)\n", frames,
              s.seconds, frames / s.seconds, static_cast<unsigned long long>(s.version));
  std::fflush(stdout);
  const Outcome o = PutTrajectory(port, map, s.session, NodesJson(truth).dump(), "application/json");
  PrintOutcome("correction (JSON, true poses of every node)", o, frames, "frames");
  const uint64_t stored_after = StoredBytes(http, map);

  DepthFigures f;
  f.stored_per_frame = static_cast<double>(stored_before) / frames;
  std::printf("  stats.stored_bytes: %llu B before the correction = %.0f B per frame (records, change sets, "
              "snapshots, nodes); %llu B after = %.0f B per frame\n",
              static_cast<unsigned long long>(stored_before), f.stored_per_frame,
              static_cast<unsigned long long>(stored_after), static_cast<double>(stored_after) / frames);
  // The record alone, as the session makes it (no filters: the back-projected frame in the sensor frame).
  const core::Points3f points = core::BackProject(depth.data(), 640, 480, core::CameraIntrinsics{}, 5000.0f, core::DepthOptions{});
  const RecordSize r5 = Record(points, CameraMount(), -1.0, 0.05);
  const RecordSize r25 = Record(points, CameraMount(), -1.0, 0.025);
  PrintRecord("record of the TUM frame, cell 5 cm (as streamed):", r5);
  PrintRecord("record of the TUM frame, cell 2.5 cm (default r/2):", r25);
  f.record_cell_5cm = r5.stored;
  f.record_cell_2_5cm = r25.stored;
  return f;
}

// ---------------------------------------------------------------- parts 2 and 3: laser

struct LaserFigures {
  double stored_per_scan = 0;
};

LaserFigures RunLaser(uint16_t port, testing::HttpClient& http, int count, const std::vector<tools::CarmenLaser>& log) {
  std::mt19937_64 rng(20261);
  std::normal_distribution<double> position(0.0, 0.05), angle(0.0, 1.0 * kDeg);
  std::vector<core::Pose3> truth, noisy;
  for (int i = 0; i < count; ++i) {
    const tools::CarmenLaser& l = log[static_cast<size_t>(i) % log.size()];
    truth.push_back(core::PoseFromPlanar(l.x_m, l.y_m, l.theta_rad));
    noisy.push_back(core::PoseFromPlanar(l.x_m + position(rng), l.y_m + position(rng), l.theta_rad + angle(rng)));
  }
  const int64_t map = CreateMap(http, "refusion-laser", 0.1);
  std::printf("2. laser, 10 cm map: %d scans of carmen-corrected/intel-corrected.log.gz (%zu scans of %zu beams, "
              "looped), noisy poses (sigma 5 cm, 1 deg, seed 20261), commit every %u, %d in flight\n",
              count, log.size(), log.front().ranges_m.size(), kCommitEveryFrames, kWindow);
  std::fflush(stdout);
  const Streamed s = StreamAll(port, map, LaserHello("laser-robot", kCommitEveryFrames), count, [&](int i) {
    return LaserFrame(i + 1, StampNs(i), noisy[i], log[static_cast<size_t>(i) % log.size()]);
  });
  const uint64_t stored = StoredBytes(http, map);
  std::printf("  streamed %d scans at noisy poses in %.2f s = %.0f scans/s (head version %llu); stats.stored_bytes "
              "%llu B = %.0f B per scan\n",
              count, s.seconds, count / s.seconds, static_cast<unsigned long long>(s.version),
              static_cast<unsigned long long>(stored), static_cast<double>(stored) / count);
  std::fflush(stdout);
  const Outcome o = PutTrajectory(port, map, s.session, TumText(truth), "text/plain");
  PrintOutcome("correction (TUM text, the log's poses, matched by stamp)", o, count, "scans");
  LaserFigures f;
  f.stored_per_scan = static_cast<double>(stored) / count;

  // 3. The same kind of correction while two other robots stream into the map at 10 Hz.
  std::printf("3. latency of a correction of all %d nodes while 2 other robots stream Intel scans at 10 Hz into the "
              "same map (commit every frame)\n",
              count);
  std::fflush(stdout);
  std::vector<std::unique_ptr<Robot>> robots;
  robots.push_back(std::make_unique<Robot>(port, map, "other-1", log, log.size() / 3, 10.0));
  robots.push_back(std::make_unique<Robot>(port, map, "other-2", log, 2 * log.size() / 3, 10.0));
  std::this_thread::sleep_for(std::chrono::seconds(2));  // both streaming steadily
  struct Step {
    const char* what;
    std::string body, type;
  };
  const std::vector<Step> steps = {{"back to the noisy poses (JSON by node)", NodesJson(noisy).dump(), "application/json"},
                                   {"to the log's poses again (TUM text)", TumText(truth), "text/plain"}};
  for (const Step& step : steps) {
    for (auto& r : robots) {
      if (!r->error().empty()) Fail(r->name() + ": " + r->error());
    }
    const auto t0 = Clock::now();
    const Outcome c = PutTrajectory(port, map, s.session, step.body, step.type);
    const auto t1 = Clock::now();
    PrintOutcome(step.what, c, count, "frames");
    for (auto& r : robots) {
      const AckWindow w = AcksDuring(r->acks(), t0, t1);
      const AckWindow before = AcksDuring(r->acks(), t0 - std::chrono::seconds(2), t0);
      std::printf("    %s: %d acks during the correction (%.0f expected at 10 Hz), longest gap between acks %.0f ms, "
                  "max send-to-ack %.0f ms (in the 2 s before: %d acks, longest gap %.0f ms, max %.0f ms)\n",
                  r->name().c_str(), w.acks, Seconds(t0, t1) * 10.0, w.longest_gap_ms, w.max_latency_ms, before.acks,
                  before.longest_gap_ms, before.max_latency_ms);
    }
    std::fflush(stdout);
    std::this_thread::sleep_for(std::chrono::seconds(2));
  }
  for (auto& r : robots) r->Stop();
  for (auto& r : robots) {
    std::printf("    %s: %d scans sent, all acknowledged, %d held back by the window of 32\n", r->name().c_str(),
                r->sent(), r->held_back());
  }
  return f;
}

// ---------------------------------------------------------------- part 4: sizes

void RunSizes(const DepthFigures& depth, const LaserFigures& laser, const std::vector<tools::CarmenLaser>& intel) {
  std::printf("4. record sizes (sensor frame, 1 mm quantum, zstd 3)\n");
  pcl::PointCloud<pcl::PointXYZ> cloud;
  const auto pcd = DataFile("pcl-office/office1.pcd");
  if (pcl::io::loadPCDFile(pcd.string(), cloud) != 0) Fail("cannot read " + pcd.string());
  core::Points3f office;
  for (const auto& p : cloud.points) {
    if (std::isfinite(p.x) && std::isfinite(p.y) && std::isfinite(p.z)) office.emplace_back(p.x, p.y, p.z);
  }
  PrintRecord("pcl-office/office1.pcd, cell 2.5 cm (r/2 at 5 cm):", Record(office, core::Pose3::Identity(), -1.0, 0.025));
  PrintRecord("pcl-office/office1.pcd, cell 5 cm:", Record(office, core::Pose3::Identity(), -1.0, 0.05));

  // Laser at 10 cm, default cell r/2 = 5 cm, as the laser session records.
  auto mean_record = [](const std::vector<tools::CarmenLaser>& scans) {
    double sum = 0;
    for (const auto& l : scans) {
      const core::ScanPoints p = LaserPoints(l);
      sum += static_cast<double>(Record(p.points_sensor, LaserMount(), p.max_range_m, 0.05).stored);
    }
    return sum / static_cast<double>(scans.size());
  };
  const size_t pick = intel.size() / 2;
  const core::ScanPoints one = LaserPoints(intel[pick]);
  char what[96];
  std::snprintf(what, sizeof what, "Intel scan #%zu (log line %zu, %zu beams), cell 5 cm:", pick, intel[pick].line,
                intel[pick].ranges_m.size());
  PrintRecord(what, Record(one.points_sensor, LaserMount(), one.max_range_m, 0.05));
  const double intel_mean = mean_record(intel);
  std::printf("  Intel log, mean over its %zu scans (%zu beams each): %.0f B per scan after zstd\n", intel.size(),
              intel.front().ranges_m.size(), intel_mean);
  double laser360_mean = 0;
  const auto freiburg = DataFile("carmen-corrected/freiburg-079-corrected.log.gz", false);
  if (std::filesystem::exists(freiburg)) {
    const std::vector<tools::CarmenLaser> f079 = Scans(freiburg);
    const size_t k = f079.size() / 2;
    const core::ScanPoints p = LaserPoints(f079[k]);
    std::snprintf(what, sizeof what, "freiburg-079 scan #%zu (log line %zu, %zu beams), cell 5 cm:", k, f079[k].line,
                  f079[k].ranges_m.size());
    PrintRecord(what, Record(p.points_sensor, LaserMount(), p.max_range_m, 0.05));
    laser360_mean = mean_record(f079);
    std::printf("  freiburg-079, mean over its %zu scans (%zu beams each): %.0f B per scan after zstd\n", f079.size(),
                f079.front().ranges_m.size(), laser360_mean);
  } else {
    std::printf("  (no 360-beam log: carmen-corrected/freiburg-079-corrected.log.gz not found)\n");
  }

  const double frames_per_hour = 4 * 10 * 3600.0;
  auto gb = [&](double bytes_per_frame) { return bytes_per_frame * frames_per_hour / 1e9; };
  std::printf("  database growth, 4 robots x 10 frames/s = %.0f frames/h:\n", frames_per_hour);
  std::printf("    depth (TUM frame): records alone %.2f GB/h at cell 5 cm (%zu B/frame), %.2f GB/h at cell 2.5 cm "
              "(%zu B/frame); as stored in part 1 (with change sets) %.2f GB/h (%.0f B/frame)\n",
              gb(depth.record_cell_5cm), depth.record_cell_5cm, gb(depth.record_cell_2_5cm), depth.record_cell_2_5cm,
              gb(depth.stored_per_frame), depth.stored_per_frame);
  std::printf("    laser (Intel, 180 beams): records alone %.3f GB/h (%.0f B/scan); as stored in part 2 %.3f GB/h "
              "(%.0f B/scan)",
              gb(intel_mean), intel_mean, gb(laser.stored_per_scan), laser.stored_per_scan);
  if (laser360_mean > 0) std::printf("; 360-beam records alone %.3f GB/h (%.0f B/scan)", gb(laser360_mean), laser360_mean);
  std::printf("\n");
}

}  // namespace

int main(int argc, char** argv) {
  const int depth_frames = argc > 1 ? std::atoi(argv[1]) : 1000;
  const int laser_scans = argc > 2 ? std::atoi(argv[2]) : 10000;
  if (depth_frames < 1 || laser_scans < 1) {
    std::fprintf(stderr, "usage: %s [depth_frames=1000] [laser_scans=10000]\n", argv[0]);
    return 2;
  }
  try {
    const std::vector<tools::CarmenLaser> intel = Scans(DataFile("carmen-corrected/intel-corrected.log.gz"));
    (void)DataFile("open3d-tum-frame/TUM_depth.png");
    (void)DataFile("pcl-office/office1.pcd");
    testing::ServerProcess server({"--log-level", "warn"});
    try {
      testing::HttpClient http(server.port(), 600);
      const DepthFigures depth = RunDepth(server.port(), http, depth_frames);
      const LaserFigures laser = RunLaser(server.port(), http, laser_scans, intel);
      RunSizes(depth, laser, intel);
      // At --log-level warn the server logs only warnings and errors: show them.
      const std::string log = server.stderr_text();
      const size_t lines = static_cast<size_t>(std::count(log.begin(), log.end(), '\n'));
      std::printf("server log at level warn: %zu lines%s\n%s", lines, lines ? " (first 2000 bytes below)" : "",
                  log.substr(0, 2000).c_str());
    } catch (const std::exception&) {
      const std::string log = server.stderr_text();
      if (!log.empty()) std::fprintf(stderr, "server log (tail):\n%s\n", log.substr(log.size() > 3000 ? log.size() - 3000 : 0).c_str());
      throw;
    }
  } catch (const std::exception& e) {
    std::fflush(stdout);
    std::fprintf(stderr, "refusion_bench: %s\n", e.what());
    return 1;
  }
  return 0;
}
