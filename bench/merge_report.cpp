// The evidence of docs/merging.md: every merge strategy on the simulated room (tests/testing/room_sim)
// against its ground truth, as a Markdown table, and each result as a .bt file for the renders
// (bench/merge_report.sh draws them with `mapfuse render`).
//   merge_report [resolution_m=0.05] [out_dir=merge-report] [camera_width_px=160] [loop_poses=72]
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include "mapfuse/core/map_metrics.h"
#include "mapfuse/core/merge.h"
#include "mapfuse/core/mesh.h"
#include "mapfuse/core/mesh_volume.h"
#include "mapfuse/core/occupancy_map.h"
#include "testing/room_sim.h"

using namespace mapfuse;
using core::MergeStep;

int main(int argc, char** argv) {
  const double res = argc > 1 ? std::atof(argv[1]) : 0.05;
  const std::filesystem::path out = argc > 2 ? argv[2] : "merge-report";
  const int width = argc > 3 ? std::atoi(argv[3]) : 160;
  const int loop = argc > 4 ? std::atoi(argv[4]) : 72;
  std::filesystem::create_directories(out);
  const auto t0 = std::chrono::steady_clock::now();

  const testing::RoomSpec room;
  testing::DepthCameraSpec camera;
  camera.width_px = width;
  camera.height_px = width * 3 / 4;
  const auto frames = testing::RenderDepth(room, testing::RoomTrajectory(room, loop, loop / 2), camera);
  core::OccupancyMap::Options options;
  options.resolution_m = res;
  std::vector<core::RecordedScan> measurements;
  {
    core::OccupancyMap scratch(options);
    for (const auto& f : frames) measurements.push_back(scratch.Record(f.points_map, f.origin_map));
  }
  // The IG as the server builds it: the bare room's mesh, 3 cm off, sampled at resolution / 2, with
  // the voxels it encloses.
  const core::TriangleMesh mesh = testing::RoomMesh(room, 0.03);
  core::InitialGuessPoints ig;
  ig.surface_map = core::SampleSurface(mesh, res / 2);
  ig.enclosed_map = core::VoxelsInside(mesh, res, 100'000'000).centres;

  testing::RoomSpec bare = room;
  bare.furniture.clear();
  const core::OccupancyMap volume = testing::GroundTruth(room, {.resolution_m = res});
  const core::OccupancyMap shell = testing::GroundTruth(bare, {.resolution_m = res});
  const core::OccupancyMap knowable = testing::GroundTruth(room, {.resolution_m = res, .furniture_interior_unknown = true});
  const auto openings = testing::Openings(room);
  const auto interior = testing::Interior(room);

  std::printf("Simulated room %.1f x %.1f x %.1f m, resolution %.3f m, %zu frames of %dx%d, IG 3 cm off.\n\n",
              room.size_m.x(), room.size_m.y(), room.size_m.z(), res, frames.size(), camera.width_px,
              camera.height_px);
  std::printf("| strategy | completeness (room) | completeness (shell) | completeness (knowable) | precision | "
              "openings preserved | unknown inside | occupied leaves |\n");
  std::printf("|---|---|---|---|---|---|---|---|\n");
  double last_ms = 0;  // of the last BuildMerged, timed by `timed`
  auto timed = [&](auto&& build) {
    const auto start = std::chrono::steady_clock::now();
    core::OccupancyMap map = build();
    last_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count();
    return map;
  };
  std::vector<std::string> timings;
  auto row = [&](const std::string& name, const core::OccupancyMap& map) {
    char t[96];
    std::snprintf(t, sizeof t, "%s %.0f ms", name.c_str(), last_ms);
    timings.push_back(t);
    const core::MapQuality v = core::CompareMaps(map, volume, openings, interior);
    const core::MapQuality s = core::CompareMaps(map, shell, {}, interior);
    const core::MapQuality k = core::CompareMaps(map, knowable, {}, interior);
    std::printf("| %s | %.3f | %.3f | %.3f | %.3f | %.3f | %.3f | %zu |\n", name.c_str(), v.completeness,
                s.completeness, k.completeness, v.precision, v.openings_preserved, v.unknown_inside, v.map_occupied);
    std::ofstream file(out / (name + ".bt"), std::ios::binary);
    map.WriteBinary(file);
  };
  {
    row("slam", timed([&] {
          core::OccupancyMap streamed(options);
          for (const auto& m : measurements) streamed.Replay(m);
          return streamed;
        }));
  }
  const Eigen::Vector3f centre = (room.origin_m + room.size_m / 2).cast<float>();
  auto iterative = [&](const std::string& name, std::vector<MergeStep> steps) {
    core::MergeOptions o;
    o.strategy = core::MergeStrategy::kIterative;
    o.sequence = std::move(steps);
    o.ig_origin_map = centre;
    row(name, timed([&] { return core::BuildMerged(options, ig, measurements, o); }));
  };
  iterative("sl", {MergeStep::kSlam});
  iterative("ig", {MergeStep::kInitialGuess});
  iterative("ig+sl", {MergeStep::kInitialGuess, MergeStep::kSlam});
  iterative("ig+sl+sl", {MergeStep::kInitialGuess, MergeStep::kSlam, MergeStep::kSlam});
  iterative("sl+ig", {MergeStep::kSlam, MergeStep::kInitialGuess});
  iterative("ig+sl+sl+sl", {MergeStep::kInitialGuess, MergeStep::kSlam, MergeStep::kSlam, MergeStep::kSlam});
  {
    core::MergeOptions o;
    o.strategy = core::MergeStrategy::kOnline;
    o.ig_origin_map = centre;
    row("online", timed([&] { return core::BuildMerged(options, ig, measurements, o); }));
  }
  for (double p : {0.6, 0.7, 0.9}) {
    core::MergeOptions o;
    o.strategy = core::MergeStrategy::kPrior;
    o.prior_probability = o.enclosed_probability = p;
    o.ig_origin_map = centre;
    char name[32];
    std::snprintf(name, sizeof name, "prior-%.1f", p);
    row(name, timed([&] { return core::BuildMerged(options, ig, measurements, o); }));
  }
  {
    core::MergeOptions o;
    o.strategy = core::MergeStrategy::kPrior;
    row("prior-no-free-space", timed([&] { return core::BuildMerged(options, ig, measurements, o); }));
  }
  {
    core::MergeOptions o;
    o.strategy = core::MergeStrategy::kPrior;
    o.enclosed = core::EnclosedPrior::kNone;
    o.ig_origin_map = centre;
    row("prior-no-volume", timed([&] { return core::BuildMerged(options, ig, measurements, o); }));
  }
  std::printf("\nBuild times (one core shared with the rest of the machine):");
  for (const auto& t : timings) std::printf(" %s;", t.c_str());
  std::printf("\n\n(%.1f s; .bt files in %s)\n",
              std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count(), out.c_str());
}
