// RGB-D SLAM on the simulated textured sequences (issue 13, docs/rgbd-slam.md): renders a sequence of
// tests/testing/room_sim.h (cached under --cache, since rendering costs more than tracking), tracks it
// with and without loop closure, and prints the ATE against the true poses (no alignment: both start
// at the true first pose), frames lost, keyframes, loops, the tracker's CPU time per frame and memory.
//
//   vslam_bench [--sequence slow|fast|textureless|corridor] [--stride K] [--frames N] [--cache DIR]
//               [--keyframe-translation M] [--keyframe-rotation RAD] [--max-depth M] [--features N]
#include <sys/resource.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <ctime>
#include <filesystem>
#include <fstream>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>
#include <string>
#include <vector>

#include "mapfuse/vslam/evaluation.h"
#include "mapfuse/vslam/rgbd_slam.h"
#include "testing/room_sim.h"

namespace {

using namespace mapfuse;

double CpuSeconds() {
  timespec t{};
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t);
  return static_cast<double>(t.tv_sec) + t.tv_nsec * 1e-9;
}

struct Frame {
  cv::Mat gray;
  std::vector<float> depth;
};

// The frame at pose index i, from the cache or rendered (and then cached).
Frame Get(const testing::RgbdSequence& seq, const std::string& name, size_t i, const std::string& cache) {
  const int w = seq.camera.width_px, h = seq.camera.height_px;
  Frame f;
  f.gray.create(h, w, CV_8UC1);
  f.depth.resize(static_cast<size_t>(w) * h);
  std::filesystem::path file;
  if (!cache.empty()) {
    file = std::filesystem::path(cache) / (name + "-" + std::to_string(w) + "-" + std::to_string(i) + ".bin");
    std::ifstream in(file, std::ios::binary);
    if (in.read(reinterpret_cast<char*>(f.gray.data), static_cast<std::streamsize>(f.gray.total())) &&
        in.read(reinterpret_cast<char*>(f.depth.data()), static_cast<std::streamsize>(f.depth.size() * sizeof(float)))) {
      return f;
    }
  }
  const testing::RgbdFrame r = testing::RenderRgbdFrame(seq.room, seq.poses[i], seq.camera, 100 + i, seq.colour);
  cv::Mat rgb(h, w, CV_8UC3, const_cast<uint8_t*>(r.rgb.data()));
  cv::cvtColor(rgb, f.gray, cv::COLOR_RGB2GRAY);
  f.depth = r.depth_m;
  if (!file.empty()) {
    std::filesystem::create_directories(file.parent_path());
    std::ofstream out(file, std::ios::binary);
    out.write(reinterpret_cast<const char*>(f.gray.data), static_cast<std::streamsize>(f.gray.total()));
    out.write(reinterpret_cast<const char*>(f.depth.data()), static_cast<std::streamsize>(f.depth.size() * sizeof(float)));
  }
  return f;
}

}  // namespace

int main(int argc, char** argv) {
  std::string sequence = "slow", cache;
  size_t stride = 1, frames = 0;
  int width = 0, height = 0;
  vslam::RgbdSlamOptions options;
  for (int i = 1; i + 1 < argc; i += 2) {
    const std::string a = argv[i];
    const char* v = argv[i + 1];
    if (a == "--sequence") sequence = v;
    else if (a == "--stride") stride = std::strtoul(v, nullptr, 10);
    else if (a == "--frames") frames = std::strtoul(v, nullptr, 10);
    else if (a == "--cache") cache = v;
    else if (a == "--keyframe-translation") options.keyframe_translation_m = std::atof(v);
    else if (a == "--keyframe-rotation") options.keyframe_rotation_rad = std::atof(v);
    else if (a == "--max-depth") options.max_depth_m = std::atof(v);
    else if (a == "--features") options.orb.features = std::atoi(v);
    else if (a == "--width") width = std::atoi(v);
    else if (a == "--height") height = std::atoi(v);
    else if (a == "--local-map") options.local_map_keyframes = std::strtoul(v, nullptr, 10);
    else {
      std::fprintf(stderr, "unknown option %s\n", a.c_str());
      return 2;
    }
  }
  testing::RgbdSequence seq;
  if (sequence == "slow") seq = testing::MakeSlowRoomLoop();
  else if (sequence == "fast") seq = testing::MakeFastRoomSweep();
  else if (sequence == "textureless") seq = testing::MakeTexturelessRoomLoop();
  else if (sequence == "corridor") seq = testing::MakeCorridorLoop();
  else {
    std::fprintf(stderr, "unknown sequence %s\n", sequence.c_str());
    return 2;
  }
  if (width > 0) seq.camera.width_px = width;
  if (height > 0) seq.camera.height_px = height;
  const testing::PinholeIntrinsics k = testing::CameraIntrinsics(seq.camera);
  const vslam::PinholeCamera camera{k.fx, k.fy, k.cx, k.cy, seq.camera.width_px, seq.camera.height_px};
  std::vector<size_t> indices;
  // Past the end of a loop (--frames beyond poses / stride), on around it again.
  for (size_t i = 0; indices.size() < (frames ? std::min(frames, 3 * seq.poses.size()) : seq.poses.size() / stride); i += stride) indices.push_back(i % seq.poses.size());
  std::printf("sequence %s: %zu of %zu poses (stride %zu), %dx%d\n", sequence.c_str(), indices.size(), seq.poses.size(),
              stride, camera.width, camera.height);
  std::vector<Frame> loaded;
  for (const size_t i : indices) loaded.push_back(Get(seq, sequence, i, cache));

  for (const bool loops : {false, true}) {
    vslam::RgbdSlamOptions o = options;
    o.loop_closure = loops;
    vslam::RgbdSlam slam(o, camera, seq.poses.front());
    std::vector<vslam::StampedPose> truth;
    int lost = 0;
    double worst_frame_s = 0;
    const double cpu0 = CpuSeconds();
    for (size_t n = 0; n < indices.size(); ++n) {
      const int64_t stamp = static_cast<int64_t>(n) * 33'333'333;
      const double t0 = CpuSeconds();
      const vslam::TrackResult r = slam.Track(n, {stamp, loaded[n].gray.data, loaded[n].depth.data()});
      worst_frame_s = std::max(worst_frame_s, CpuSeconds() - t0);
      if (r.state == vslam::TrackingState::kLost) ++lost;
      truth.push_back({stamp, seq.poses[indices[n]]});
    }
    const double cpu = CpuSeconds() - cpu0;
    std::vector<vslam::StampedPose> estimate;
    for (const auto& p : slam.FramePoses()) estimate.push_back({p.stamp_ns, p.T_world_camera});
    vslam::AteOptions none;
    none.alignment = vslam::Alignment::kNone;
    const vslam::AteResult ate = vslam::ComputeAte(truth, estimate, none);
    std::printf("  loop closure %-3s: ATE rmse %.4f m, max %.4f m; lost %d; keyframes %zu, loops %zu; "
                "%.1f ms CPU/frame (%.1f frames/s, worst %.0f ms); memory %.1f MiB\n",
                loops ? "on" : "off", ate.translation_m.rmse, ate.translation_m.max, lost, slam.keyframes(),
                slam.loops_closed(), 1e3 * cpu / indices.size(), indices.size() / cpu, 1e3 * worst_frame_s,
                slam.MemoryBytes() / 1048576.0);
  }
  return 0;
}
