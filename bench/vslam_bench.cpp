// RGB-D SLAM on the simulated textured sequences (issue 13, docs/rgbd-slam.md): renders a sequence of
// tests/testing/room_sim.h (cached under --cache, since rendering costs more than tracking), tracks it
// with and without loop closure, and prints the ATE against the true poses (no alignment: both start
// at the true first pose), frames lost, keyframes, loops, the tracker's CPU time per frame and memory.
//
//   vslam_bench [--sequence slow|fast|textureless|corridor] [--stride K] [--frames N] [--cache DIR]
//               [--keyframe-translation M] [--keyframe-rotation RAD] [--max-depth M] [--features N]
//               [--local-map K] [--depth-plane-fit 0|1] [--motion-ba 0|1] [--depth-residuals 0|1]
//               [--pixel-sigma PX] [--depth-sigma-scale S] [--newer-margin BITS] [--min-inlier-fraction F]
//               [--verbose 1]
// --verbose 1 prints, for the run without loop closure, tracking state changes, frames whose step
// (relative pose to the previous frame) is off the truth's by more than 1 cm or 0.29 degrees, the
// accumulated error every 50 frames, and the lowest inlier fraction of a tracked frame; for the run
// with loop closure, the frames where a loop closed.
#include <sys/resource.h>

#include <chrono>
#include <cmath>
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
  bool verbose = false;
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
    else if (a == "--depth-plane-fit") options.depth_plane_fit = std::atoi(v) != 0;
    else if (a == "--verbose") verbose = std::atoi(v) != 0;
    else if (a == "--motion-ba") options.motion_only_ba = std::atoi(v) != 0;
    else if (a == "--depth-residuals") options.depth_residuals = std::atoi(v) != 0;
    else if (a == "--pixel-sigma") options.pixel_sigma_px = std::atof(v);
    else if (a == "--depth-sigma-scale") {
      options.depth_sigma_base_m *= std::atof(v);
      options.depth_sigma_quadratic_per_m *= std::atof(v);
    }
    else if (a == "--newer-margin") options.newer_point_margin_bits = std::atoi(v);
    else if (a == "--min-inlier-fraction") options.min_inlier_fraction = std::atof(v);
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
    bool have_previous = false;
    double worst_ratio = 2;
    size_t worst_ratio_frame = 0;
    vslam::TrackingState previous_state = vslam::TrackingState::kInitialised;
    size_t previous = 0, steps = 0;
    double step_sq_m = 0;
    Eigen::Isometry3d previous_estimate = Eigen::Isometry3d::Identity();
    const double cpu0 = CpuSeconds();
    for (size_t n = 0; n < indices.size(); ++n) {
      const int64_t stamp = static_cast<int64_t>(n) * 33'333'333;
      const double t0 = CpuSeconds();
      const vslam::TrackResult r = slam.Track(n, {stamp, loaded[n].gray.data, loaded[n].depth.data()});
      worst_frame_s = std::max(worst_frame_s, CpuSeconds() - t0);
      if (r.state == vslam::TrackingState::kLost) ++lost;
      if (verbose && !loops && r.state != previous_state) {
        std::printf("    frame %zu (pose %zu): %s, %d features, %d inliers\n", n, indices[n],
                    r.state == vslam::TrackingState::kLost ? "lost" : r.state == vslam::TrackingState::kRelocalised ? "relocalised" : "tracked",
                    r.features, r.inliers);
      }
      previous_state = r.state;
      if (verbose && !loops && r.state == vslam::TrackingState::kTracked && r.matches > 0) {
        const double ratio = static_cast<double>(r.inliers) / r.matches;
        if (ratio < worst_ratio) {
          worst_ratio = ratio;
          worst_ratio_frame = n;
        }
      }
      if (verbose && r.loop_closed) std::printf("    loop closed at frame %zu (pose %zu)\n", n, indices[n]);
      if (verbose && !loops && r.state != vslam::TrackingState::kLost) {
        // Frame-to-frame error of the tracked pose against the truth: where odometry slips.
        if (have_previous) {
          const Eigen::Isometry3d e = (seq.poses[indices[previous]].inverse() * seq.poses[indices[n]]).inverse() *
                                      (previous_estimate.inverse() * r.T_world_camera);
          const double et = e.translation().norm(), er = Eigen::AngleAxisd(e.linear()).angle();
          step_sq_m += et * et;
          ++steps;
          if (et > 0.01 || er > 0.005) {
            std::printf("    frame %zu: step error %.1f mm %.2f deg, inliers %d of %d matches, %s\n", n, 1e3 * et,
                        er * 57.2958, r.inliers, r.matches, r.keyframe ? "keyframe" : "");
          }
        }
        if (n % 50 == 0 || n + 1 == indices.size()) {
          // The accumulated error, in the true camera frame (x right, y down, z forward).
          const Eigen::Isometry3d e = seq.poses[indices[n]].inverse() * r.T_world_camera;
          const Eigen::AngleAxisd a(e.linear());
          const Eigen::Vector3d rotation_deg = 57.2958 * a.angle() * a.axis();
          std::printf("    frame %zu: error %+.1f %+.1f %+.1f mm, rotation %.2f deg (%+.2f %+.2f %+.2f)\n", n,
                      1e3 * e.translation().x(), 1e3 * e.translation().y(), 1e3 * e.translation().z(), 57.2958 * a.angle(),
                      rotation_deg.x(), rotation_deg.y(), rotation_deg.z());
        }
        have_previous = true;
        previous = n;
        previous_estimate = r.T_world_camera;
      }
      truth.push_back({stamp, seq.poses[indices[n]]});
    }
    const double cpu = CpuSeconds() - cpu0;
    if (verbose && steps > 0) {
      std::printf("    frame-to-frame step error rms %.2f mm; lowest inliers / matches %.2f (frame %zu)\n",
                  1e3 * std::sqrt(step_sq_m / steps), worst_ratio, worst_ratio_frame);
    }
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
