// Writes a simulated sequence of tests/testing/room_sim.h as a TUM RGB-D folder (rgb/, depth/,
// rgb.txt, depth.txt, groundtruth.txt; depth PNG 16-bit, 1/5000 m) for `mapfuse replay tum`, and
// prints the camera's intrinsics as replay options.
//
//   build/bench/make_tum_sim DIR [--sequence slow|fast|textureless|corridor] [--stride 3] [--frames 220]
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <string>

#include "testing/room_sim.h"

namespace mt = mapfuse::testing;

int main(int argc, char** argv) {
  if (argc < 2) {
    std::fprintf(stderr, "usage: make_tum_sim DIR [--sequence slow|fast|textureless|corridor] [--stride K] [--frames N]\n");
    return 2;
  }
  const std::filesystem::path dir = argv[1];
  std::string sequence = "slow";
  size_t stride = 3, frames = 220;
  for (int i = 2; i + 1 < argc; i += 2) {
    const std::string a = argv[i];
    if (a == "--sequence") sequence = argv[i + 1];
    else if (a == "--stride") stride = std::strtoul(argv[i + 1], nullptr, 10);
    else if (a == "--frames") frames = std::strtoul(argv[i + 1], nullptr, 10);
    else {
      std::fprintf(stderr, "unknown option %s\n", a.c_str());
      return 2;
    }
  }
  mt::RgbdSequence seq;
  if (sequence == "slow") seq = mt::MakeSlowRoomLoop();
  else if (sequence == "fast") seq = mt::MakeFastRoomSweep();
  else if (sequence == "textureless") seq = mt::MakeTexturelessRoomLoop();
  else if (sequence == "corridor") seq = mt::MakeCorridorLoop();
  else {
    std::fprintf(stderr, "unknown sequence %s\n", sequence.c_str());
    return 2;
  }
  std::filesystem::create_directories(dir / "rgb");
  std::filesystem::create_directories(dir / "depth");
  std::ofstream rgb_txt(dir / "rgb.txt"), depth_txt(dir / "depth.txt"), gt(dir / "groundtruth.txt");
  rgb_txt << "# color images (room_sim " << sequence << ")\n";
  depth_txt << "# depth images, 16-bit PNG, 1/5000 m\n";
  gt << "# timestamp tx ty tz qx qy qz qw\n";
  for (size_t n = 0; n < frames; ++n) {
    const Eigen::Isometry3d& pose = seq.poses[(n * stride) % seq.poses.size()];
    const mt::RgbdFrame f = mt::RenderRgbdFrame(seq.room, pose, seq.camera, 100 + n, seq.colour);
    cv::Mat rgb(f.height_px, f.width_px, CV_8UC3, const_cast<uint8_t*>(f.rgb.data())), bgr;
    cv::cvtColor(rgb, bgr, cv::COLOR_RGB2BGR);
    cv::Mat depth(f.height_px, f.width_px, CV_16UC1);
    for (int i = 0; i < f.width_px * f.height_px; ++i) {
      depth.at<uint16_t>(i / f.width_px, i % f.width_px) =
          static_cast<uint16_t>(std::min(65535.0, std::round(f.depth_m[i] * 5000.0)));
    }
    char stamp[32];
    std::snprintf(stamp, sizeof stamp, "%.6f", 100.0 + n / 30.0);
    cv::imwrite((dir / "rgb" / (std::to_string(n) + ".png")).string(), bgr);
    cv::imwrite((dir / "depth" / (std::to_string(n) + ".png")).string(), depth);
    rgb_txt << stamp << " rgb/" << n << ".png\n";
    depth_txt << stamp << " depth/" << n << ".png\n";
    const Eigen::Quaterniond q(pose.linear());
    char line[200];
    std::snprintf(line, sizeof line, "%s %.6f %.6f %.6f %.9f %.9f %.9f %.9f\n", stamp, pose.translation().x(),
                  pose.translation().y(), pose.translation().z(), q.x(), q.y(), q.z(), q.w());
    gt << line;
  }
  const mt::PinholeIntrinsics k = mt::CameraIntrinsics(seq.camera);
  std::printf("--fx %.6f --fy %.6f --cx %.6f --cy %.6f\n", k.fx, k.fy, k.cx, k.cy);
  return 0;
}
