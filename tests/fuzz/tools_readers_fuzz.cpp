// The `mapfuse` CLI's readers of user files (tools/): BreezySLAM logs, CARMEN logs (plain or gzip),
// TUM trajectories and file lists, and grid JSON (`eval entropy`). The first byte picks the reader;
// the rest is written to a file, as the CLI reads files by path, then read, and what the CLI does
// next with it runs too (frames built from the records, the noisy odometry of an rbpf replay,
// entropy). A clean rejection is tools::InputError (the CLI's "error: FILE:LINE: ..."); any other
// exception or a crash is a finding.
#include <unistd.h>

#include <cmath>
#include <fstream>
#include <string>

#include "fuzz_util.h"
#include "mapfuse/tools/breezy.h"
#include "mapfuse/tools/carmen.h"
#include "mapfuse/tools/eval.h"
#include "mapfuse/tools/text.h"
#include "mapfuse/tools/tum.h"

using namespace mapfuse;

namespace {

// One file per process (jobs run as processes), rewritten for every input. gzopen reads it plain
// or gzip-compressed, as the CLI does.
const std::string& InputPath() {
  static const std::string path = "/tmp/mapfuse-tools-fuzz-" + std::to_string(::getpid()) + ".log";
  return path;
}

void CheckFinite(double v, const char* what) {
  if (!std::isfinite(v)) fuzz::Fail(what);
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size == 0) return 0;
  const int reader = data[0] % 5;
  const std::string& path = InputPath();
  {
    std::ofstream out(path, std::ios::binary | std::ios::trunc);
    out.write(reinterpret_cast<const char*>(data + 1), static_cast<std::streamsize>(size - 1));
  }
  try {
    switch (reader) {
      case 0: {
        tools::BreezyModel model;
        const auto records = tools::ReadBreezyLog(path, model);
        for (const auto& p : tools::BreezyOdometry(records, model)) CheckFinite(p.x_m + p.y_m + p.theta_rad, "breezy odometry not finite");
        (void)tools::BuildBreezyFrames(records, model, 64);
        break;
      }
      case 1: {
        const tools::CarmenLog log = tools::ReadCarmenLog(path);
        tools::CarmenReplayOptions options;
        options.max_scans = 64;
        (void)tools::BuildCarmenFrames(log, options);
        options.pose_source = tools::PoseSource::kRbpf;
        const auto poses = tools::CarmenScanPoses(log, options);
        (void)tools::NoisyOdometry(poses, options);
        (void)tools::BuildCarmenFrames(log, options);
        break;
      }
      case 2: {
        const auto trajectory = tools::ReadTumTrajectory(path);
        for (const auto& p : trajectory) {
          double norm = 0;
          for (int i = 3; i < 7; ++i) norm += p.T_map_camera[i] * p.T_map_camera[i];
          if (std::abs(norm - 1) > 1e-6) fuzz::Fail("TUM quaternion not normalised");
        }
        (void)tools::ReadTumPlanar(path);
        break;
      }
      case 3:
        (void)tools::ReadTumFileList(path);
        break;
      case 4: {
        const std::string text(reinterpret_cast<const char*>(data + 1), size - 1);
        const auto cells = tools::ReadGridJson(text, "grid.json");
        const tools::GridEntropy e = tools::ComputeGridEntropy(cells);
        if (!(e.mean_bits >= 0 && e.mean_bits <= 1)) fuzz::Fail("entropy outside [0, 1] bits");
        break;
      }
    }
  } catch (const tools::InputError&) {
    // The CLI prints it and exits 1.
  }
  return 0;
}
