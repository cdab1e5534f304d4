// Pose sources through a real mapfused (issue 13, docs/performance.md "RGB-D SLAM sessions"): the
// textured room's slow loop (640 x 480, every third pose, 220 frames, tests/testing/room_sim.h) as
// depth + PNG colour frames without poses (pose_source rgbd_slam), beside the same depth frames with
// their true poses (pose_source client: fusion alone), one session at a time; then two rgbd_slam
// sessions and two RBPF laser sessions (the Intel log with noisy odometry) at once, each as fast as
// its acks allow with 48 messages (24 frames) in flight. Prints frames/s per session (wall clock, first frame sent
// to last ack), the tracking state counts and loop corrections.
//
//   build/bench/slam_sessions_bench [frames=220]
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <nlohmann/json.hpp>
#include <optional>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <string>
#include <thread>
#include <vector>

#include "mapfuse/core/pose.h"
#include "mapfuse/rbpf/evaluation.h"
#include "testing/carmen_log.h"
#include "testing/data_dir.h"
#include "testing/http_client.h"
#include "testing/room_sim.h"
#include "testing/server_process.h"
#include "testing/ws_client.h"

using nlohmann::json;
using Clock = std::chrono::steady_clock;
namespace core = mapfuse::core;
namespace mt = mapfuse::testing;

namespace {

// Messages in flight. An rgbd_slam frame is two messages (depth, colour), a laser scan two (odometry,
// scan): 48 keeps 24 frames in flight, over the sessions' commit of every 10 fused frames (with fewer,
// each commit would wait for commit.every_s, 1 s, and the figure would be that wait's).
constexpr size_t kWindow = 48;
constexpr int64_t kFramePeriodNs = 33'333'333;

template <class T>
void Put(std::string& out, T v) {
  char b[sizeof(T)];
  std::memcpy(b, &v, sizeof(T));
  out.append(b, sizeof(T));
}

std::string Frame(uint8_t type, uint64_t seq, int64_t stamp_ns, uint16_t sensor, const std::string& payload,
                  const core::Pose3* pose = nullptr) {
  std::string f = "MFS1";
  Put<uint8_t>(f, type);
  Put<uint8_t>(f, pose ? 1 : 0);
  Put<uint16_t>(f, sensor);
  Put<uint64_t>(f, seq);
  Put<int64_t>(f, stamp_ns);
  Put<uint32_t>(f, static_cast<uint32_t>(payload.size() + (pose ? 56 : 0)));
  Put<uint32_t>(f, 0);
  if (pose) {
    for (double v : core::PoseToArray(*pose)) Put<double>(f, v);
  }
  return f + payload;
}

struct RgbdFrame {
  core::Pose3 T_map_camera;
  std::string depth, color;  // payloads
};

std::vector<RgbdFrame> Render(const mt::RgbdSequence& seq, size_t frames, size_t stride) {
  std::vector<RgbdFrame> out;
  for (size_t n = 0; n < frames; ++n) {
    const core::Pose3& pose = seq.poses[(n * stride) % seq.poses.size()];
    const mt::RgbdFrame f = mt::RenderRgbdFrame(seq.room, pose, seq.camera, 100 + n, seq.colour);
    std::string depth;
    Put<uint16_t>(depth, static_cast<uint16_t>(f.width_px));
    Put<uint16_t>(depth, static_cast<uint16_t>(f.height_px));
    Put<uint8_t>(depth, 0);
    depth.append(3, '\0');
    Put<float>(depth, 5000.0f);
    for (const float z : f.depth_m) Put<uint16_t>(depth, static_cast<uint16_t>(std::min(65535.0f, std::round(z * 5000))));
    cv::Mat rgb(f.height_px, f.width_px, CV_8UC3, const_cast<uint8_t*>(f.rgb.data())), bgr;
    cv::cvtColor(rgb, bgr, cv::COLOR_RGB2BGR);
    std::vector<uint8_t> png;
    cv::imencode(".png", bgr, png);
    std::string color;
    Put<uint8_t>(color, 1);
    color.append(3, '\0');
    color.append(png.begin(), png.end());
    out.push_back({pose, std::move(depth), std::move(color)});
  }
  return out;
}

struct Result {
  double frames_per_s = 0;  // sensor frames (depth or laser) per second
  size_t tracked = 0, lost = 0, corrections = 0, errors = 0;
  std::vector<double> loop_to_correction_s;  // rgbd_slam: ack with loop_closed -> correction_applied
};

// Sends `frames` (each a list of messages: a sensor frame with the colour or odometry it needs) with at most kWindow unanswered,
// then bye; counts acks' tracking states.
Result Stream(uint16_t port, int64_t map, const std::string& hello, const std::vector<std::vector<std::string>>& frames) {
  mt::WsClient ws(port, "/v1/maps/" + std::to_string(map) + "/stream", "mapfuse.v1", 120);
  ws.SendText(hello);
  Result r;
  for (;;) {
    auto m = ws.Receive();
    if (!m) return r;
    if (json::parse(m->data).value("op", "") == "welcome") break;
  }
  uint64_t sent = 0, acked = 0;
  bool bye = false;
  std::optional<Clock::time_point> loop_at;  // the oldest loop closure not yet corrected
  auto handle = [&](const json& j) {
    const std::string op = j.value("op", "");
    if (op == "ack") {
      ++acked;
      const std::string t = j.value("tracking", "");
      r.tracked += t == "tracked" || t == "relocalised";
      r.lost += t == "tracking_lost";
      if (j.value("loop_closed", false) && !loop_at) loop_at = Clock::now();
    } else if (op == "correction_applied") {
      ++r.corrections;
      if (loop_at) {
        r.loop_to_correction_s.push_back(std::chrono::duration<double>(Clock::now() - *loop_at).count());
        loop_at.reset();
      }
    } else if (op == "error") {
      ++r.errors;
      if (j.contains("seq")) ++acked;  // answered
    } else if (op == "bye") {
      bye = true;
    }
  };
  const auto t0 = Clock::now();
  for (const auto& messages : frames) {
    for (const std::string& m : messages) {
      ws.SendBinary(m);
      ++sent;
    }
    while (sent - acked > kWindow) {
      auto m = ws.Receive();
      if (!m) return r;
      handle(json::parse(m->data));
    }
  }
  while (acked < sent) {
    auto m = ws.Receive();
    if (!m) return r;
    handle(json::parse(m->data));
  }
  const double seconds = std::chrono::duration<double>(Clock::now() - t0).count();
  r.frames_per_s = frames.size() / seconds;
  ws.SendText(R"({"op":"bye"})");
  while (!bye) {
    auto m = ws.Receive();
    if (!m) break;
    handle(json::parse(m->data));
  }
  return r;
}

json DepthSensor(const mt::RgbdSequence& seq) {
  const mt::PinholeIntrinsics k = mt::CameraIntrinsics(seq.camera);
  return {{"id", 0},
          {"type", "depth"},
          {"T_base_sensor", {0, 0, 0, 0, 0, 0, 1}},
          {"intrinsics", {{"fx", k.fx}, {"fy", k.fy}, {"cx", k.cx}, {"cy", k.cy}, {"width", seq.camera.width_px}, {"height", seq.camera.height_px}}},
          {"max_range_m", 7.0}};
}

std::string SlamHello(const mt::RgbdSequence& seq, const core::Pose3& first) {
  const auto a = core::PoseToArray(first);
  return json{{"op", "hello"}, {"protocol", 1}, {"robot", "camera"}, {"pose_source", {{"kind", "rgbd_slam"}}},
              {"initial_pose", std::vector<double>(a.begin(), a.end())},
              {"sensors", json::array({DepthSensor(seq), {{"id", 1}, {"type", "color"}}})},
              {"queue", {{"max_frames", 256}}}}
      .dump();
}

std::vector<std::vector<std::string>> SlamFrames(const std::vector<RgbdFrame>& frames) {
  std::vector<std::vector<std::string>> out;
  uint64_t seq = 0;
  for (size_t n = 0; n < frames.size(); ++n) {
    const int64_t stamp = static_cast<int64_t>(n) * kFramePeriodNs;
    out.push_back({Frame(1, ++seq, stamp, 0, frames[n].depth), Frame(2, ++seq, stamp, 1, frames[n].color)});
  }
  return out;
}

int64_t CreateMap(mt::HttpClient& http, const std::string& name) {
  const auto r = http.Post("/v1/maps", json{{"name", name}, {"resolution_m", 0.05}}.dump());
  return json::parse(r.body)["id"].get<int64_t>();
}

}  // namespace

int main(int argc, char** argv) {
  const size_t frames = argc > 1 ? std::strtoul(argv[1], nullptr, 10) : 220;
  std::printf("rendering the slow loop, %zu frames of 640x480 (every third pose) ...\n", frames);
  const mt::RgbdSequence seq = mt::MakeSlowRoomLoop();
  const std::vector<RgbdFrame> rendered = Render(seq, frames, 3);
  mt::ServerProcess server({"--log-level", "warn"});
  mt::HttpClient http(server.port());

  // 1. One session at a time: fusion alone (true poses), then the tracker and fusion.
  {
    std::vector<std::vector<std::string>> client;
    uint64_t s = 0;
    for (size_t n = 0; n < rendered.size(); ++n) {
      client.push_back({Frame(1, ++s, static_cast<int64_t>(n) * kFramePeriodNs, 0, rendered[n].depth, &rendered[n].T_map_camera)});
    }
    const std::string hello = json{{"op", "hello"}, {"protocol", 1}, {"pose_source", "client"},
                                   {"sensors", json::array({DepthSensor(seq)})}, {"queue", {{"max_frames", 256}}}}.dump();
    const Result fusion = Stream(server.port(), CreateMap(http, "fusion"), hello, client);
    std::printf("one session, pose_source client (fusion only, 5 cm): %.1f frames/s\n", fusion.frames_per_s);
    const Result slam = Stream(server.port(), CreateMap(http, "slam"), SlamHello(seq, rendered.front().T_map_camera),
                               SlamFrames(rendered));
    std::printf("one session, pose_source rgbd_slam (tracking + fusion, PNG decode): %.1f frames/s; tracked %zu, lost %zu, "
                "%zu corrections, %zu errors\n",
                slam.frames_per_s, slam.tracked, slam.lost, slam.corrections, slam.errors);
    for (const double s : slam.loop_to_correction_s) {
      std::printf("  loop closed (ack) -> correction applied (re-fused, committed): %.3f s\n", s);
    }
  }

  // 2. Two rgbd_slam and two RBPF sessions at once.
  const auto log = mt::FindData("carmen-corrected/intel-corrected.log.gz");
  std::vector<std::vector<std::string>> laser;
  if (log) {
    const std::vector<mt::CarmenScan> scans = mt::ReadCarmenScans(*log, 600);
    const std::vector<mapfuse::rbpf::TrajectoryPose> reference = mt::CarmenReference(scans);
    const mapfuse::rbpf::OdometryNoise noise{0.05, 0.0349, 0.02, 0.02, 11, 1.0};
    const std::vector<mapfuse::rbpf::TrajectoryPose> odometry = mapfuse::rbpf::MakeNoisyOdometry(reference, noise);
    uint64_t s = 0;
    for (size_t i = 0; i < scans.size(); ++i) {
      const int64_t stamp = static_cast<int64_t>(i) * 100'000'000;
      const auto& o = odometry[i].T_map_base;
      std::string odo;  // planar odometry: encoding 0, 7 reserved bytes, x, y, theta
      Put<uint8_t>(odo, 0);
      odo.append(7, '\0');
      Put<double>(odo, o.x_m);
      Put<double>(odo, o.y_m);
      Put<double>(odo, o.theta_rad);
      const core::LaserScan l = mt::CarmenLaserScan(scans[i]);
      std::string scan;
      Put<float>(scan, l.angle_min);
      Put<float>(scan, l.angle_increment);
      Put<float>(scan, l.range_min);
      Put<float>(scan, l.range_max);
      Put<uint32_t>(scan, static_cast<uint32_t>(l.ranges.size()));
      for (const float r : l.ranges) Put<float>(scan, r);
      const uint64_t odo_seq = ++s, scan_seq = ++s;  // odometry first, then the scan at its stamp
      laser.push_back({Frame(4, odo_seq, stamp, 0, odo), Frame(3, scan_seq, stamp, 1, scan)});
    }
  } else {
    std::printf("(no carmen-corrected/intel-corrected.log.gz under the data dir: laser sessions skipped)\n");
  }
  const std::string laser_hello =
      json{{"op", "hello"}, {"protocol", 1}, {"robot", "rover"}, {"pose_source", {{"kind", "rbpf"}, {"particles", 30}}},
           {"sensors", json::array({{{"id", 1}, {"type", "laser"}, {"T_base_sensor", {0, 0, 0.3, 0, 0, 0, 1}}, {"max_range_m", 50}}})},
           {"queue", {{"max_frames", 256}}}}.dump();
  std::vector<Result> results(4);
  std::vector<std::thread> threads;
  const auto slam_frames = SlamFrames(rendered);
  const auto t0 = Clock::now();
  for (int i = 0; i < 2; ++i) {
    const int64_t map = CreateMap(http, "slam-" + std::to_string(i));
    threads.emplace_back([&, i, map] { results[i] = Stream(server.port(), map, SlamHello(seq, rendered.front().T_map_camera), slam_frames); });
  }
  if (!laser.empty()) {
    for (int i = 2; i < 4; ++i) {
      const int64_t map = CreateMap(http, "laser-" + std::to_string(i));
      threads.emplace_back([&, i, map] { results[i] = Stream(server.port(), map, laser_hello, laser); });
    }
  }
  for (auto& t : threads) t.join();
  std::printf("four sessions at once (%.1f s):\n", std::chrono::duration<double>(Clock::now() - t0).count());
  for (int i = 0; i < 2; ++i) {
    std::printf("  rgbd_slam %d: %.1f frames/s (tracked %zu, lost %zu, %zu corrections, %zu errors)\n", i,
                results[i].frames_per_s, results[i].tracked, results[i].lost, results[i].corrections, results[i].errors);
  }
  if (!laser.empty()) {
    for (int i = 2; i < 4; ++i) {
      std::printf("  rbpf %d: %.1f scans/s (%zu corrections, %zu errors)\n", i - 2, results[i].frames_per_s,
                  results[i].corrections, results[i].errors);
    }
  }
  return 0;
}
