// Streaming throughput and latency: synthetic 640x480 depth frames (a room seen along a
// trajectory) over the WebSocket protocol into a real mapfused, at 5 cm.
//   build/bench/stream_bench [frames=60]
//   build/bench/stream_bench room [frames=216] [resolution_m ...]   (issue 11's room-scale sequence)
// Prints, per configuration: frames/s sustained by one session (as fast as acks allow, window of
// 8 frames in flight), and the send-to-ack latency p50/p99; then 4 sessions at 10 frames/s each.
#include <algorithm>
#include <cmath>
#include <string>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <cstring>
#include <nlohmann/json.hpp>
#include <mutex>
#include <thread>
#include <vector>

#include "mapfuse/core/pose.h"
#include "mapfuse/core/sensor.h"
#include "testing/http_client.h"
#include "testing/room_sim.h"
#include "testing/server_process.h"
#include "testing/ws_client.h"

using nlohmann::json;
using Clock = std::chrono::steady_clock;
namespace core = mapfuse::core;

namespace {

template <class T>
void Put(std::string& out, T v) {
  char b[sizeof(T)];
  std::memcpy(b, &v, sizeof(T));
  out.append(b, sizeof(T));
}

std::string DepthFrame(uint64_t seq, const std::vector<uint16_t>& depth, const core::Pose3& T) {
  std::string f = "MFS1";
  Put<uint8_t>(f, 1);
  Put<uint8_t>(f, 1);
  Put<uint16_t>(f, 0);
  Put<uint64_t>(f, seq);
  Put<int64_t>(f, static_cast<int64_t>(seq) * 33000000);
  Put<uint32_t>(f, static_cast<uint32_t>(56 + 12 + depth.size() * 2));
  Put<uint32_t>(f, 0);
  for (double v : core::PoseToArray(T)) Put<double>(f, v);
  Put<uint16_t>(f, 640);
  Put<uint16_t>(f, 480);
  Put<uint8_t>(f, 0);
  f.append(3, '\0');
  Put<float>(f, 5000.0f);
  f.append(reinterpret_cast<const char*>(depth.data()), depth.size() * 2);
  return f;
}

core::Pose3 Pose(int i) {
  Eigen::Matrix3d look;
  look << 0, 0, 1, -1, 0, 0, 0, -1, 0;
  core::Pose3 T = core::Pose3::Identity();
  T.linear() = Eigen::AngleAxisd(0.05 * i, Eigen::Vector3d::UnitZ()).toRotationMatrix() * look;
  T.translation() = Eigen::Vector3d(-1.0 + 0.01 * i, 0.0, 1.0);
  return T;
}

std::vector<uint16_t> Render(const core::Pose3& T) {
  const double f = 525, cx = 319.5, cy = 239.5;
  std::vector<uint16_t> depth(640 * 480);
  const Eigen::Vector3d lo(-3, -2.5, -0.5), hi(3, 2.5, 2.5), o = T.translation();
  for (int v = 0; v < 480; ++v) {
    for (int u = 0; u < 640; ++u) {
      const Eigen::Vector3d d = T.linear() * Eigen::Vector3d((u - cx) / f, (v - cy) / f, 1.0);
      double t = 1e9;
      for (int a = 0; a < 3; ++a) {
        if (d[a] > 1e-9) t = std::min(t, (hi[a] - o[a]) / d[a]);
        if (d[a] < -1e-9) t = std::min(t, (lo[a] - o[a]) / d[a]);
      }
      depth[v * 640 + u] = static_cast<uint16_t>(std::lround(std::min(t, 10.0) * 5000));
    }
  }
  return depth;
}

struct Result {
  double fps = 0, p50 = 0, p99 = 0;
  int frames = 0;
};

struct Sequence {
  std::vector<std::vector<uint16_t>> depths;  // 640 x 480, 1/5000 m
  std::vector<core::Pose3> poses;             // T_map_camera (optical frame)
  json intrinsics;
  double max_range_m = 6.0;
};

Result RunSession(uint16_t port, int64_t map, const json& filters, int frames, double rate_hz, const Sequence& seq,
                  const std::string& robot) {
  const auto& depths = seq.depths;
  mapfuse::testing::WsClient ws(port, "/v1/maps/" + std::to_string(map) + "/stream", "mapfuse.v1", 120);
  json hello = {{"op", "hello"},
                {"robot", robot},
                {"pose_source", "client"},
                {"sensors",
                 {{{"id", 0},
                   {"type", "depth"},
                   {"intrinsics", seq.intrinsics},
                   {"max_range_m", seq.max_range_m}}}},
                {"commit", {{"every_frames", 10}, {"every_s", 0.5}}},
                {"queue", {{"max_frames", 64}}}};
  if (!filters.is_null()) hello["filters"] = filters;
  ws.SendText(hello.dump());
  ws.Receive();  // welcome
  // The sender keeps at most `window` frames unacknowledged and, with a rate, sends on schedule; the
  // reader (this thread) takes every message as it arrives, so latencies are not inflated by a
  // client busy sending.
  std::vector<Clock::time_point> sent(frames + 1);
  std::vector<double> latency;
  const int window = 16;
  std::atomic<int> acked{0};
  std::mutex sent_mutex;
  const auto start = Clock::now();
  std::thread sender([&] {
    for (int next = 1; next <= frames; ++next) {
      if (rate_hz > 0) {
        std::this_thread::sleep_until(
            start + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>((next - 1) / rate_hz)));
      }
      while (next - acked.load() > window) std::this_thread::sleep_for(std::chrono::microseconds(200));
      const std::string frame = DepthFrame(next, depths[(next - 1) % depths.size()], seq.poses[(next - 1) % depths.size()]);
      {
        std::lock_guard lock(sent_mutex);
        sent[next] = Clock::now();
      }
      ws.SendBinary(frame);
    }
  });
  while (acked < frames) {
    auto m = ws.Receive();
    if (!m) break;
    json j = json::parse(m->data);
    if (j["op"] == "ack") {
      std::lock_guard lock(sent_mutex);
      latency.push_back(std::chrono::duration<double, std::milli>(Clock::now() - sent[j["seq"].get<int>()]).count());
      ++acked;
    } else if (j["op"] == "error") {
      std::printf("error: %s\n", m->data.c_str());
      ++acked;
    }
  }
  sender.join();
  const double elapsed = std::chrono::duration<double>(Clock::now() - start).count();
  ws.SendText(R"({"op":"bye"})");
  std::sort(latency.begin(), latency.end());
  Result r;
  r.frames = acked.load();
  r.fps = acked / elapsed;
  if (!latency.empty()) {
    r.p50 = latency[latency.size() / 2];
    r.p99 = latency[std::min(latency.size() - 1, latency.size() * 99 / 100)];
  }
  return r;
}

}  // namespace

// Issue 11's room-scale sequence: the furnished 7 x 7 x 3.8 m room of tests/testing/room_sim, camera
// pitched down 20 degrees, a loop of 144 poses 1 m inside the walls and a 360-degree turn of 72 in
// the middle (216 frames), 640 x 480, ranges to 7 m, Kinect noise; as fast as acks allow and at 30 Hz.
int RoomMain(int frames, std::vector<double> resolutions) {
  namespace sim = mapfuse::testing;
  const auto [room, camera, poses] = sim::MakeRoomScaleSequence();
  Sequence seq;
  const double fx = 320.0 / std::tan(camera.horizontal_fov_rad / 2), fy = 240.0 / std::tan(camera.vertical_fov_rad / 2);
  seq.intrinsics = {{"fx", fx}, {"fy", fy}, {"cx", 319.5}, {"cy", 239.5}, {"width", 640}, {"height", 480}};
  seq.max_range_m = 8.0;
  size_t points = 0;
  for (size_t i = 0; i < poses.size(); ++i) {
    const std::vector<float> image = sim::RenderDepthImage(room, poses[i], camera, 1000 + i);
    std::vector<uint16_t> depth(image.size());
    for (size_t k = 0; k < image.size(); ++k) {
      depth[k] = static_cast<uint16_t>(std::lround(image[k] * 5000.0));
      points += depth[k] != 0;
    }
    seq.depths.push_back(std::move(depth));
    seq.poses.push_back(poses[i]);
  }
  std::printf("room sequence: %zu frames 640x480, %.0f points per frame on average, %d frames per run, no filter\n",
              poses.size(), double(points) / double(poses.size()), frames);
  mapfuse::testing::ServerProcess server({"--log-level", "warn"});
  mapfuse::testing::HttpClient http(server.port(), 120);
  for (const double r : resolutions) {
    for (const double rate : {0.0, 30.0}) {
      json map = json::parse(
          http.Post("/v1/maps", json{{"name", "room" + std::to_string(r) + std::to_string(rate)}, {"resolution_m", r}}.dump()).body);
      const Result res = RunSession(server.port(), map["id"], json(), frames, rate, seq, "r");
      const json info = json::parse(http.Get("/v1/maps/" + std::to_string(map["id"].get<int64_t>())).body);
      std::printf("  %.0f cm, %-14s %6.1f frames/s   latency p50 %7.1f ms  p99 %7.1f ms  (%d acked, %lld leaves)\n",
                  r * 100, rate > 0 ? "sent at 30 Hz" : "as fast as acks", res.fps, res.p50, res.p99, res.frames,
                  static_cast<long long>(info["stats"]["leaves"].get<int64_t>()));
    }
  }
  return 0;
}

int main(int argc, char** argv) {
  if (argc > 1 && std::string(argv[1]) == "room") {
    std::vector<double> resolutions;
    for (int i = 3; i < argc; ++i) resolutions.push_back(std::atof(argv[i]));
    if (resolutions.empty()) resolutions = {0.05, 0.02};
    return RoomMain(argc > 2 ? std::atoi(argv[2]) : 216, resolutions);
  }
  const int frames = argc > 1 ? std::atoi(argv[1]) : 60;
  Sequence seq;
  for (int i = 0; i < 30; ++i) {
    seq.depths.push_back(Render(Pose(i)));
    seq.poses.push_back(Pose(i));
  }
  seq.intrinsics = {{"fx", 525}, {"fy", 525}, {"cx", 319.5}, {"cy", 239.5}, {"width", 640}, {"height", 480}};
  mapfuse::testing::ServerProcess server({"--log-level", "warn"});
  mapfuse::testing::HttpClient http(server.port(), 120);
  struct Config {
    const char* name;
    json filters;
  };
  std::vector<Config> configs;
  configs.push_back({"no filter", json()});
  configs.push_back({"voxel grid 5 cm", json::parse(R"({"voxel_grid":{"leaf_size_m":0.05}})")});
  configs.push_back({"pass-through (drop the floor)", json::parse(R"({"pass_through":{"min":[-10,-10,-0.3],"max":[10,10,10]}})")});
  configs.push_back({"voxel 2 cm + outlier k=8",
                     json::parse(R"({"voxel_grid":{"leaf_size_m":0.02},"statistical_outlier":{"mean_k":8,"stddev_mul":1.0}})")});
  configs.push_back({"voxel 3 cm + MLS r=6 cm",
                     json::parse(R"({"voxel_grid":{"leaf_size_m":0.03},"mls":{"search_radius_m":0.06}})")});
  std::printf("one session, 640x480 depth frames, 5 cm map, %d frames each, 16 frames in flight\n", frames);
  for (size_t c = 0; c < configs.size(); ++c) {
    json map = json::parse(http.Post("/v1/maps", json{{"name", "bench" + std::to_string(c)}, {"resolution_m", 0.05}}.dump()).body);
    const Result r = RunSession(server.port(), map["id"], configs[c].filters, frames, 0, seq, "r");
    std::printf("  %-36s %6.1f frames/s   latency p50 %7.1f ms  p99 %7.1f ms  (%d acked)\n", configs[c].name, r.fps,
                r.p50, r.p99, r.frames);
  }
  json map = json::parse(http.Post("/v1/maps", json{{"name", "four"}, {"resolution_m", 0.05}}.dump()).body);
  std::vector<Result> results(4);
  std::vector<std::thread> threads;
  const json voxel = {{"voxel_grid", {{"leaf_size_m", 0.05}}}};
  for (int r = 0; r < 4; ++r) {
    threads.emplace_back([&, r] { results[r] = RunSession(server.port(), map["id"], voxel, frames, 10.0, seq, "robot-" + std::to_string(r)); });
  }
  for (auto& t : threads) t.join();
  std::printf("four sessions into one map at 10 frames/s each (voxel grid 5 cm):\n");
  for (int r = 0; r < 4; ++r) {
    std::printf("  robot-%d %6.1f frames/s   latency p50 %7.1f ms  p99 %7.1f ms  (%d acked)\n", r, results[r].fps,
                results[r].p50, results[r].p99, results[r].frames);
  }
  return 0;
}
