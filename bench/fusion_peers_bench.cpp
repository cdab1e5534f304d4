// Fusion at the physical limit (issue 11, docs/performance.md "Fusion against the floor and the
// peers"): one depth frame inserted into an empty map, and into a warm one (holding the same frame
// seen from 10 cm aside), by
//   floor      the same DDA steps as the exact insertion (one ray from the sensor to the centre of
//              every unique end-point voxel) walked by a plain float DDA marking a dense bitmap, one
//              thread, no map: what ray casting a frame costs at least on one core;
//   stock      OctoMap insertPointCloud(discretize=true), the result mapfuse must equal leaf for leaf;
//   mapfuse/1  OccupancyMap::InsertPointCloud on one thread, and mapfuse/N on all cores;
//   bonxai     Bonxai's ProbabilisticMap::insertPointCloud (../shared/peers/bonxai, one thread), with
//              its agreement with stock on occupied and free full-depth voxels.
// Inputs: pcl-office/office1.pcd; the furnished 7 x 7 x 3.8 m room of tests/testing/room_sim
// rendered at 640 x 480 (ranges to 7 m, Kinect noise, camera pitched down 20 degrees) and at
// 1280 x 800 (1 M points).
//   build/bench/fusion_peers_bench [repeats=5] [resolution_m ...]   (default 0.05 0.02)
//   build/bench/fusion_peers_bench filters [repeats=3]   (the thesis filter chain: PCL's classes vs ours)
//   build/bench/fusion_peers_bench filters-map [resolution_m=0.05] [stride=1]   (its effect on the room map)
//   build/bench/fusion_peers_bench replay [resolution_m=0.05] [repeats=3]   (recorded room frames)
//   build/bench/fusion_peers_bench export [leaves=10000000] [repeats=3]   (.bt export, no copy)
#include <octomap/OcTree.h>
#include <pcl/io/pcd_io.h>
#include <pcl/point_types.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <ctime>
#include <filesystem>
#include <functional>
#include <memory>
#include <random>
#include <sstream>
#include <string>
#include <thread>
#include <unordered_map>
#include <vector>

#include "bench_util.h"
#include "mapfuse/core/filters.h"
#include "mapfuse/core/occupancy_map.h"
#include "testing/room_sim.h"
#ifdef MAPFUSE_HAVE_BONXAI
#include "bonxai_map/probabilistic_map.hpp"
#endif

using mapfuse::core::OccupancyMap;
using mapfuse::core::Points3f;

namespace {

using mapfuse::bench::MedianMs;
using mapfuse::bench::SameTree;

uint64_t Pack(int x, int y, int z) {
  return (uint64_t(uint16_t(x)) << 32) | (uint64_t(uint16_t(y)) << 16) | uint64_t(uint16_t(z));
}

// Full-depth voxels of a stock tree: true = occupied. Pruned leaves are expanded.
std::unordered_map<uint64_t, bool> StockVoxels(const octomap::OcTree& tree) {
  std::unordered_map<uint64_t, bool> out;
  for (auto it = tree.begin_leafs(), end = tree.end_leafs(); it != end; ++it) {
    const int side = 1 << (16 - it.getDepth());
    const octomap::OcTreeKey k = it.getIndexKey();
    const bool occupied = tree.isNodeOccupied(*it);
    for (int x = 0; x < side; ++x)
      for (int y = 0; y < side; ++y)
        for (int z = 0; z < side; ++z) out[Pack(k[0] + x, k[1] + y, k[2] + z)] = occupied;
  }
  return out;
}

// The floor: the exact insertion's rays (sensor to the centre of each unique end-point voxel),
// walked by a plain float DDA marking a dense bitmap of the rays' box. Returns the DDA steps.
struct Floor {
  std::vector<float> ends;  // xyz per ray, in voxel units relative to the box
  float origin[3];
  int dim[3];
  uint64_t steps = 0;
};

Floor MakeFloor(const Points3f& points, const Eigen::Vector3f& origin, double resolution) {
  OccupancyMap::Options options;
  options.resolution_m = resolution;
  const OccupancyMap map(options);
  const std::vector<uint64_t> codes = map.VoxelCodes(points);
  Floor f;
  const auto key = [&](float v) { return static_cast<int>(std::floor(v / resolution)); };
  int lo[3] = {key(origin.x()), key(origin.y()), key(origin.z())}, hi[3] = {lo[0], lo[1], lo[2]};
  std::vector<Eigen::Vector3f> centres;
  for (uint64_t c : codes) {
    const Eigen::Vector3f p = map.VoxelCentre(c);
    centres.push_back(p);
    for (int a = 0; a < 3; ++a) {
      lo[a] = std::min(lo[a], key(p[a]));
      hi[a] = std::max(hi[a], key(p[a]));
    }
  }
  for (int a = 0; a < 3; ++a) {  // 2 voxels of margin: float rounding may stray by one
    lo[a] -= 2;
    hi[a] += 2;
    f.dim[a] = hi[a] - lo[a] + 1;
    f.origin[a] = static_cast<float>(origin[a] / resolution - lo[a]);
  }
  for (const auto& p : centres) {
    for (int a = 0; a < 3; ++a) {
      const float v = static_cast<float>(p[a] / resolution - lo[a]);
      f.ends.push_back(v);
      f.steps += static_cast<uint64_t>(std::abs(static_cast<int>(std::floor(v)) - static_cast<int>(std::floor(f.origin[a]))));
    }
  }
  return f;
}

uint64_t RunFloor(const Floor& f, std::vector<uint64_t>& bits) {
  std::fill(bits.begin(), bits.end(), 0);
  const uint64_t sx = 1, sy = static_cast<uint64_t>(f.dim[0]), sz = sy * static_cast<uint64_t>(f.dim[1]);
  const uint64_t stride[3] = {sx, sy, sz};
  uint64_t visited = 0;
  for (size_t r = 0; r < f.ends.size(); r += 3) {
    int cell[3], end[3], step[3];
    float t_max[3], t_delta[3];
    float d[3];
    for (int a = 0; a < 3; ++a) d[a] = f.ends[r + a] - f.origin[a];
    const float len = std::sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
    uint64_t index = 0;
    int n = 0;
    for (int a = 0; a < 3; ++a) {
      cell[a] = static_cast<int>(std::floor(f.origin[a]));
      end[a] = static_cast<int>(std::floor(f.ends[r + a]));
      const float dir = d[a] / len;
      step[a] = dir > 0 ? 1 : (dir < 0 ? -1 : 0);
      t_delta[a] = step[a] != 0 ? 1.0f / std::fabs(dir) : 1e30f;
      t_max[a] = step[a] > 0 ? (cell[a] + 1 - f.origin[a]) / dir : (step[a] < 0 ? (cell[a] - f.origin[a]) / dir : 1e30f);
      n += std::abs(end[a] - cell[a]);
      index += static_cast<uint64_t>(cell[a]) * stride[a];
    }
    for (int i = 0; i < n; ++i) {  // the origin's voxel and every one crossed before the end's
      bits[index >> 6] |= uint64_t{1} << (index & 63);
      const int a = t_max[0] < t_max[1] ? (t_max[0] < t_max[2] ? 0 : 2) : (t_max[1] < t_max[2] ? 1 : 2);
      t_max[a] += t_delta[a];
      index += step[a] > 0 ? stride[a] : -stride[a];
      ++visited;
    }
  }
  return visited;
}

void Run(const char* name, const Points3f& points, const Eigen::Vector3f& origin, double resolution, int repeats) {
  const Eigen::Vector3f aside = origin + Eigen::Vector3f(0.1f, 0, 0);
  octomap::Pointcloud cloud;
  for (const auto& p : points) cloud.push_back(p.x(), p.y(), p.z());
  const octomap::point3d o(origin.x(), origin.y(), origin.z()), a(aside.x(), aside.y(), aside.z());

  const Floor floor = MakeFloor(points, origin, resolution);
  std::vector<uint64_t> bits((uint64_t(floor.dim[0]) * floor.dim[1] * floor.dim[2] + 63) / 64);
  uint64_t visited = 0;
  const double t_floor = MedianMs(repeats, [] {}, [&] { visited = RunFloor(floor, bits); });

  std::printf("%s at %.0f cm: %zu points, %zu end-point voxels, %llu DDA steps\n", name, resolution * 100,
              points.size(), floor.ends.size() / 3, static_cast<unsigned long long>(visited));
  std::printf("  %-10s %8.1f ms  (%.2f ns/step)\n", "floor", t_floor, t_floor * 1e6 / double(visited));

  for (const bool warm : {false, true}) {
    std::unique_ptr<octomap::OcTree> stock;
    const double t_stock = MedianMs(
        repeats,
        [&] {
          stock = std::make_unique<octomap::OcTree>(resolution);
          if (warm) stock->insertPointCloud(cloud, a, -1, false, true);
        },
        [&] { stock->insertPointCloud(cloud, o, -1, false, true); });
    OccupancyMap::Options options;
    options.resolution_m = resolution;
    std::unique_ptr<OccupancyMap> ours;
    double t_ours[2] = {0, 0};
    bool same[2] = {false, false};
    const size_t threads[2] = {1, 0};
    for (int t = 0; t < 2; ++t) {
      mapfuse::core::SetFusionThreads(threads[t]);
      t_ours[t] = MedianMs(
          repeats,
          [&] {
            ours = std::make_unique<OccupancyMap>(options);
            if (warm) ours->InsertPointCloud(points, aside);
          },
          [&] { ours->InsertPointCloud(points, origin); });
      same[t] = SameTree(ours->tree(), *stock);
    }
    mapfuse::core::SetFusionThreads(0);
    const char* mode = warm ? "warm" : "empty";
    std::printf("  %-5s stock %8.1f ms   mapfuse/1 %7.1f ms (%.2fx floor, identical %s)   mapfuse/%zu %7.1f ms "
                "(%.2fx floor, identical %s)   %.1f ns/point\n",
                mode, t_stock, t_ours[0], t_ours[0] / t_floor, same[0] ? "yes" : "NO", mapfuse::core::FusionThreads(),
                t_ours[1], t_ours[1] / t_floor, same[1] ? "yes" : "NO", t_ours[1] * 1e6 / double(points.size()));
#ifdef MAPFUSE_HAVE_BONXAI
    using Bonxai::ProbabilisticMap;
    std::vector<Eigen::Vector3d> pts;
    for (const auto& p : points) pts.emplace_back(p.x(), p.y(), p.z());
    std::unique_ptr<ProbabilisticMap> bonxai;
    const Eigen::Vector3d bo = origin.cast<double>(), ba = aside.cast<double>();
    const double t_bonxai = MedianMs(
        repeats,
        [&] {
          bonxai = std::make_unique<ProbabilisticMap>(resolution);
          if (warm) bonxai->insertPointCloud(pts, ba, 1e9);
        },
        [&] { bonxai->insertPointCloud(pts, bo, 1e9); });
    // Agreement with stock on full-depth voxels (Bonxai coordinate = OctoMap key - 32768).
    const auto truth = StockVoxels(*stock);
    std::vector<Bonxai::CoordT> occ, fre;
    bonxai->getOccupiedVoxels(occ);
    bonxai->getFreeVoxels(fre);
    size_t stock_occ = 0, stock_free = 0;
    for (const auto& [k, o] : truth) (o ? stock_occ : stock_free)++;
    auto agree = [&](const std::vector<Bonxai::CoordT>& v, bool occupied) {
      size_t n = 0;
      for (const auto& c : v) {
        const auto it = truth.find(Pack(c.x + 32768, c.y + 32768, c.z + 32768));
        n += it != truth.end() && it->second == occupied;
      }
      return n;
    };
    const size_t occ_agree = agree(occ, true), free_agree = agree(fre, false);
    std::printf("  %-5s bonxai %7.1f ms (%.2fx floor, %.2fx mapfuse/%zu)   occupied %zu (%.1f %% of stock's %zu "
                "agree)   free %zu (%.1f %% of stock's %zu agree)\n",
                mode, t_bonxai, t_bonxai / t_floor, t_bonxai / t_ours[1], mapfuse::core::FusionThreads(), occ.size(),
                100.0 * double(occ_agree) / double(stock_occ), stock_occ, fre.size(),
                100.0 * double(free_agree) / double(stock_free), stock_free);
#endif
  }
}

Points3f RoomFrame(int width, int height) {
  const auto room = mapfuse::testing::LargeFurnishedRoom();
  mapfuse::testing::DepthCameraSpec camera;
  camera.width_px = width;
  camera.height_px = height;
  // A pose of the 360-degree turn in the middle, looking at the far corner: rays to ~7 m.
  const auto poses = mapfuse::testing::RoomTrajectory(room, 0, 8, 1.2, 20.0 * 3.14159265358979 / 180.0);
  return mapfuse::testing::RenderDepth(room, {poses[1]}, camera).front().points_map;
}

}  // namespace

// .bt export of a map of `leaves` leaves: OccupancyMap::WriteBinary (no copy since issue 11) against
// stock writeBinaryConst on a tree already in max-likelihood pruned form (the floor: it only
// writes) and stock writeBinary on a copy (what WriteBinary did before: copy, convert, prune, write).
int ExportMain(size_t leaves, int repeats) {
  OccupancyMap::Options options;
  options.resolution_m = 0.05;
  OccupancyMap map(options);
  std::mt19937 random(11);
  std::uniform_real_distribution<float> u(0.0f, 1.0f);
  const int side = static_cast<int>(std::cbrt(static_cast<double>(leaves)));
  for (int z = 0; z < side; ++z) {  // a block of voxels, a slab at a time, half occupied at random
    Points3f occupied, free;
    for (int y = 0; y < side; ++y)
      for (int x = 0; x < side; ++x)
        (u(random) < 0.5f ? occupied : free).emplace_back(0.05f * x + 0.025f, 0.05f * y + 0.025f, 0.05f * z + 0.025f);
    (void)map.UpdateVoxels(occupied, 1.0f, free, -0.5f);
  }
  octomap::OcTree ml(map.tree());
  ml.toMaxLikelihood();
  ml.prune();
  std::string ours, floor, copy;
  const double t_ours = MedianMs(repeats, [] {}, [&] {
    std::ostringstream out;
    map.WriteBinary(out);
    ours = out.str();
  });
  const double t_floor = MedianMs(repeats, [] {}, [&] {
    std::ostringstream out;
    ml.writeBinaryConst(out);
    floor = out.str();
  });
  const double t_copy = MedianMs(repeats, [] {}, [&] {
    octomap::OcTree c(map.tree());
    std::ostringstream out;
    c.writeBinary(out);
    copy = out.str();
  });
  std::printf(".bt export of %zu leaves (%zu nodes), median of %d: mapfuse WriteBinary %.0f ms (%.2fx stock "
              "writeBinaryConst %.0f ms); copy + stock writeBinary (before) %.0f ms; %zu bytes, identical %s\n",
              map.NumLeaves(), map.NumNodes(), repeats, t_ours, t_ours / t_floor, t_floor, t_copy, ours.size(),
              ours == floor && ours == copy ? "yes" : "NO");
  return 0;
}

// Replay of recorded frames (merges and re-fusion run this path): the room sequence of stream_bench
// (216 frames 640x480, camera pitched 20 degrees, a loop and a 360-degree turn) recorded as a stream
// records it (sensor frame, one point per cell of half the resolution, 1 mm), replayed into an
// empty map one after the other (Replay) and in two stages (ReplayInOrder); trees compared.
int ReplayMain(double resolution, int repeats) {
  namespace sim = mapfuse::testing;
  const auto [room, camera, poses] = sim::MakeRoomScaleSequence();
  std::vector<mapfuse::core::RecordedScan> records;
  mapfuse::core::RelativeScanOptions record_options;
  record_options.cell_m = resolution / 2;
  size_t kept = 0;
  for (size_t i = 0; i < poses.size(); ++i) {
    const auto frame = sim::RenderDepth(room, {poses[i]}, [&] {
      sim::DepthCameraSpec c = camera;
      c.seed = 1000 + i;
      return c;
    }()).front();
    const Eigen::Isometry3f to_sensor = poses[i].inverse().cast<float>();
    Points3f sensor;
    for (const auto& p : frame.points_map) sensor.push_back(to_sensor * p);
    mapfuse::core::RecordedScan r;
    r.node = mapfuse::core::RecordedScan::Node{"bench", i, static_cast<int64_t>(i) * 33'000'000, poses[i]};
    r.relative = std::make_shared<const mapfuse::core::RelativeScan>(
        mapfuse::core::MakeRelativeScan(sensor, mapfuse::core::Pose3::Identity(), 8.0, record_options));
    kept += r.relative->points.size();
    records.push_back(std::move(r));
  }
  OccupancyMap::Options options;
  options.resolution_m = resolution;
  std::unique_ptr<OccupancyMap> a, b;
  const double t_seq = MedianMs(repeats, [&] { a = std::make_unique<OccupancyMap>(options); }, [&] {
    for (const auto& r : records) (void)a->Replay(r);
  });
  const double t_two = MedianMs(repeats, [&] { b = std::make_unique<OccupancyMap>(options); },
                                [&] { mapfuse::core::ReplayInOrder(*b, records); });
  std::printf("replay of %zu recorded room frames (%.0f points kept each) at %.0f cm, median of %d: one after the "
              "other %.0f ms (%.0f frames/s), two stages %.0f ms (%.0f frames/s); %zu leaves, identical %s\n",
              records.size(), double(kept) / double(records.size()), resolution * 100, repeats, t_seq,
              1000.0 * double(records.size()) / t_seq, t_two, 1000.0 * double(records.size()) / t_two, b->NumLeaves(),
              SameTree(a->tree(), b->tree()) ? "yes" : "NO");
  return 0;
}

// CPU time of this process so far, in ms.
double CpuMs() {
  timespec t{};
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t);
  return double(t.tv_sec) * 1e3 + double(t.tv_nsec) * 1e-6;
}

// The thesis filter chain on one room-scale 640x480 frame (voxel grid 3 cm, statistical outlier
// removal k = 8, MLS r = 6 cm), in the order of issue 11 (voxel grid, SOR, MLS): PCL's own classes
// (ApplyCloudFiltersWithPcl: k-d trees, MLS on the fusion threads through OpenMP; the path before
// this change) against ApplyCloudFilters (cell grids, PCL's arithmetic, all stages on the fusion
// threads), the whole chain and stage by stage on the same inputs, with the outputs compared.
int FiltersMain(int repeats) {
  using mapfuse::core::ApplyCloudFilters;
  using mapfuse::core::ApplyCloudFiltersWithPcl;
  using mapfuse::core::FilterOptions;
  const Points3f frame = RoomFrame(640, 480);
  FilterOptions sor, voxel, mls, chain;
  sor.statistical_outlier = FilterOptions::StatisticalOutlier{8, 1.0};
  voxel.voxel_grid = FilterOptions::VoxelGrid{0.03};
  mls.mls = FilterOptions::Mls{0.06, 0.0, 0.0};
  chain.statistical_outlier = sor.statistical_outlier;
  chain.voxel_grid = voxel.voxel_grid;
  chain.mls = mls.mls;
  mapfuse::core::SetFusionThreads(0);
  Points3f pcl_out, ours_out;
  const double t_pcl = MedianMs(
      repeats, [] {}, [&] { pcl_out = ApplyCloudFiltersWithPcl(frame, chain); });
  const double t_ours = MedianMs(
      repeats, [] {}, [&] { ours_out = ApplyCloudFilters(frame, chain); });
  std::printf(
      "filter chain (voxel 3 cm, SOR k=8, MLS r=6 cm) on a %zu-point room frame, %zu threads, median of %d: "
      "PCL classes %.1f ms (%.1f frames/s, %zu points out); ApplyCloudFilters %.1f ms (%.1f frames/s, %zu "
      "points out)\n",
      frame.size(), mapfuse::core::FusionThreads(), repeats, t_pcl, 1000.0 / t_pcl, pcl_out.size(), t_ours,
      1000.0 / t_ours, ours_out.size());
  {  // The whole chain's output against PCL's on one thread (its OpenMP MLS order varies).
    mapfuse::core::SetFusionThreads(1);
    const Points3f reference = ApplyCloudFiltersWithPcl(frame, chain);
    mapfuse::core::SetFusionThreads(0);
    size_t identical = 0;
    double max_diff = 0.0;
    if (reference.size() == ours_out.size()) {
      for (size_t i = 0; i < reference.size(); ++i) {
        identical += reference[i] == ours_out[i];
        max_diff = std::max(max_diff, double((reference[i] - ours_out[i]).norm()));
      }
    }
    std::printf("  whole chain: %s, %zu of %zu points bit-identical to PCL's, max difference %.2g m\n",
                reference.size() == ours_out.size() ? "same count" : "COUNTS DIFFER", identical,
                reference.size(), max_diff);
  }
  // The work itself, less exposed to other load than wall time: ApplyCloudFilters on one thread, the
  // process's CPU time (median).
  {
    mapfuse::core::SetFusionThreads(1);
    std::vector<double> cpu_ms;
    for (int i = 0; i < repeats; ++i) {
      const double c0 = CpuMs();
      ours_out = ApplyCloudFilters(frame, chain);
      cpu_ms.push_back(CpuMs() - c0);
    }
    mapfuse::core::SetFusionThreads(0);
    std::sort(cpu_ms.begin(), cpu_ms.end());
    std::printf("  ApplyCloudFilters on one thread: %.1f ms CPU a frame\n", cpu_ms[cpu_ms.size() / 2]);
  }
  // Stage by stage, each on the same input for both.
  struct Stage {
    const char* name;
    const FilterOptions* options;
  };
  const Stage stages[] = {{"voxel grid", &voxel}, {"SOR", &sor}, {"MLS", &mls}};
  Points3f input = frame;
  for (const Stage& s : stages) {
    Points3f a, b;
    const double ta = MedianMs(
        repeats, [] {}, [&] { a = ApplyCloudFiltersWithPcl(input, *s.options); });
    const double tb = MedianMs(
        repeats, [] {}, [&] { b = ApplyCloudFilters(input, *s.options); });
    // MLS: PCL's OpenMP output order varies; compare with PCL on one thread (input order).
    if (s.options == &mls) {
      mapfuse::core::SetFusionThreads(1);
      a = ApplyCloudFiltersWithPcl(input, *s.options);
      mapfuse::core::SetFusionThreads(0);
    }
    size_t identical = 0;
    double max_diff = 0.0;
    if (a.size() == b.size()) {
      for (size_t i = 0; i < a.size(); ++i) {
        identical += a[i] == b[i];
        max_diff = std::max(max_diff, double((a[i] - b[i]).norm()));
      }
    }
    std::printf(
        "  %-10s %7zu -> %6zu points: PCL %6.1f ms, ours %5.1f ms; %s, %zu of %zu bit-identical, max "
        "difference %.2g m\n",
        s.name, input.size(), b.size(), ta, tb, a.size() == b.size() ? "same count" : "COUNTS DIFFER",
        identical, a.size(), max_diff);
    input = b;
  }
  return 0;
}

// What the thesis chain does to the map: the room sequence (216 frames 640x480, Kinect noise) fused
// at `resolution` without filters, with the voxel grid alone and with the whole chain, against the
// same sequence rendered without noise or drop-outs and against the room's true surfaces
// (GroundTruth surfaces_only, the outer shell seen through the openings included). Off-surface:
// occupied voxels that are no true surface voxel (noise thickens surfaces); outliers: occupied voxels
// farther than 2 voxels (Chebyshev) from every true surface voxel. Completeness: the share of the true
// surface voxels the noise-free map occupies (what the trajectory can see) that the map occupies too.
int FiltersMapMain(double resolution, int stride) {
  namespace sim = mapfuse::testing;
  using mapfuse::core::ApplyCloudFilters;
  using mapfuse::core::FilterOptions;
  const auto [room, camera, poses] = sim::MakeRoomScaleSequence();
  FilterOptions voxel, chain;
  voxel.voxel_grid = FilterOptions::VoxelGrid{0.03};
  chain.voxel_grid = voxel.voxel_grid;
  chain.statistical_outlier = FilterOptions::StatisticalOutlier{8, 1.0};
  chain.mls = FilterOptions::Mls{0.06, 0.0, 0.0};
  OccupancyMap::Options options;
  options.resolution_m = resolution;
  OccupancyMap clean(options), raw(options), voxel_map(options), chain_map(options);
  std::vector<double> chain_ms;
  size_t frames = 0, raw_points = 0, chain_points = 0;
  for (size_t i = 0; i < poses.size(); i += static_cast<size_t>(stride)) {
    sim::DepthCameraSpec noisy = camera, perfect = camera;
    noisy.seed = 1000 + i;
    perfect.noise = false;
    perfect.missing_fraction = 0.0;
    const auto frame = sim::RenderDepth(room, {poses[i]}, noisy).front();
    const auto ideal = sim::RenderDepth(room, {poses[i]}, perfect).front();
    clean.InsertPointCloud(ideal.points_map, ideal.origin_map);
    raw.InsertPointCloud(frame.points_map, frame.origin_map);
    voxel_map.InsertPointCloud(ApplyCloudFilters(frame.points_map, voxel), frame.origin_map);
    const auto t0 = std::chrono::steady_clock::now();
    const Points3f filtered = ApplyCloudFilters(frame.points_map, chain);
    chain_ms.push_back(
        std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
    chain_map.InsertPointCloud(filtered, frame.origin_map);
    ++frames;
    raw_points += frame.points_map.size();
    chain_points += filtered.size();
  }
  sim::GroundTruthOptions truth_options;
  truth_options.resolution_m = resolution;
  truth_options.include_surroundings = true;
  truth_options.surfaces_only = true;
  const auto truth_voxels = StockVoxels(sim::GroundTruth(room, truth_options).tree());
  std::unordered_map<uint64_t, bool> surface;  // true surface voxels
  for (const auto& [k, occupied] : truth_voxels)
    if (occupied) surface.emplace(k, true);
  auto near_surface = [&](uint64_t k) {
    const int x = int((k >> 32) & 0xffff), y = int((k >> 16) & 0xffff), z = int(k & 0xffff);
    for (int dx = -2; dx <= 2; ++dx)
      for (int dy = -2; dy <= 2; ++dy)
        for (int dz = -2; dz <= 2; ++dz)
          if (surface.contains(Pack(x + dx, y + dy, z + dz))) return true;
    return false;
  };
  const auto clean_voxels = StockVoxels(clean.tree());
  std::vector<uint64_t> visible;  // true surface voxels the noise-free map occupies
  for (const auto& [k, occupied] : clean_voxels)
    if (occupied && surface.contains(k)) visible.push_back(k);
  std::printf(
      "room sequence, %zu frames (every %d of %zu), %.0f cm map; thesis chain (voxel 3 cm, SOR k=8, MLS r=6 "
      "cm): %.0f points a frame in, %.0f out; chain median %.1f ms a frame on %zu threads (%.1f frames/s)\n",
      frames, stride, poses.size(), resolution * 100, double(raw_points) / double(frames),
      double(chain_points) / double(frames),
      [&] {
        std::vector<double> v = chain_ms;
        std::sort(v.begin(), v.end());
        return v[v.size() / 2];
      }(),
      mapfuse::core::FusionThreads(),
      1000.0 /
          [&] {
            std::vector<double> v = chain_ms;
            std::sort(v.begin(), v.end());
            return v[v.size() / 2];
          }());
  std::printf("  %zu true surface voxels, %zu of them occupied by the noise-free map (the visible surface)\n",
              surface.size(), visible.size());
  const std::pair<const char*, const OccupancyMap*> maps[] = {
      {"noise-free", &clean}, {"no filter", &raw}, {"voxel 3 cm", &voxel_map}, {"thesis chain", &chain_map}};
  for (const auto& [name, map] : maps) {
    const auto voxels = StockVoxels(map->tree());
    size_t occupied = 0, off_surface = 0, outliers = 0, found = 0;
    for (const auto& [k, occ] : voxels) {
      if (!occ) continue;
      ++occupied;
      off_surface += !surface.contains(k);
      outliers += !near_surface(k);
    }
    for (const uint64_t k : visible) {
      const auto it = voxels.find(k);
      found += it != voxels.end() && it->second;
    }
    std::printf(
        "  %-13s occupied %7zu   off a true surface %6zu   outliers (> 2 voxels from one) %5zu (%.2f %%)   "
        "visible surface occupied %6zu (%.1f %%)\n",
        name, occupied, off_surface, outliers,
        100.0 * double(outliers) / double(std::max<size_t>(occupied, 1)), found,
        100.0 * double(found) / double(std::max<size_t>(visible.size(), 1)));
  }
  return 0;
}

int main(int argc, char** argv) {
  if (argc > 1 && std::string(argv[1]) == "filters") return FiltersMain(argc > 2 ? std::atoi(argv[2]) : 3);
  if (argc > 1 && std::string(argv[1]) == "filters-map") {
    return FiltersMapMain(argc > 2 ? std::atof(argv[2]) : 0.05,
                          argc > 3 ? std::max(1, std::atoi(argv[3])) : 1);
  }
  if (argc > 1 && std::string(argv[1]) == "replay") {
    return ReplayMain(argc > 2 ? std::atof(argv[2]) : 0.05, argc > 3 ? std::atoi(argv[3]) : 3);
  }
  if (argc > 1 && std::string(argv[1]) == "export") {
    return ExportMain(argc > 2 ? std::strtoull(argv[2], nullptr, 10) : 10'000'000, argc > 3 ? std::atoi(argv[3]) : 3);
  }
  if (argc > 1 && std::string(argv[1]) == "profile") {  // for perf: mapfuse alone, room frame, one thread
    const auto room = mapfuse::testing::LargeFurnishedRoom();
    const auto poses = mapfuse::testing::RoomTrajectory(room, 0, 8, 1.2, 20.0 * 3.14159265358979 / 180.0);
    const Points3f points = RoomFrame(640, 480);
    mapfuse::core::SetFusionThreads(1);
    OccupancyMap::Options options;
    options.resolution_m = argc > 2 ? std::atof(argv[2]) : 0.05;
    for (int i = 0; i < 100; ++i) {
      OccupancyMap map(options);
      map.InsertPointCloud(points, poses[1].translation().cast<float>());
    }
    return 0;
  }
  const int repeats = argc > 1 ? std::atoi(argv[1]) : 5;
  std::vector<double> resolutions;
  for (int i = 2; i < argc; ++i) resolutions.push_back(std::atof(argv[i]));
  if (resolutions.empty()) resolutions = {0.05, 0.02};
  const char* env = std::getenv("MAPFUSE_DATA_DIR");
  const std::filesystem::path data = env ? env : MAPFUSE_DEFAULT_DATA_DIR;
  std::printf("median of %d runs; %u hardware threads; empty: into an empty map, warm: into a map holding the "
              "same frame from 10 cm aside\n",
              repeats, std::thread::hardware_concurrency());
  Points3f office;
  const auto office_path = data / "pcl-office" / "office1.pcd";
  if (std::filesystem::exists(office_path)) {
    pcl::PointCloud<pcl::PointXYZ> cloud;
    pcl::io::loadPCDFile(office_path.string(), cloud);
    for (const auto& p : cloud.points)
      if (std::isfinite(p.x) && std::isfinite(p.y) && std::isfinite(p.z)) office.emplace_back(p.x, p.y, p.z);
  } else {
    std::printf("pcl-office/office1.pcd not found under %s (set MAPFUSE_DATA_DIR): skipped\n", data.c_str());
  }
  const auto room = mapfuse::testing::LargeFurnishedRoom();
  const auto poses = mapfuse::testing::RoomTrajectory(room, 0, 8, 1.2, 20.0 * 3.14159265358979 / 180.0);
  const Eigen::Vector3f room_origin = poses[1].translation().cast<float>();
  const Points3f room_vga = RoomFrame(640, 480), room_1m = RoomFrame(1280, 800);
  for (const double r : resolutions) {
    if (!office.empty()) Run("pcl-office/office1", office, Eigen::Vector3f::Zero(), r, repeats);
    Run("room 640x480 (7 m)", room_vga, room_origin, r, repeats);
    Run("room 1280x800 (7 m)", room_1m, room_origin, r, repeats);
  }
  return 0;
}
