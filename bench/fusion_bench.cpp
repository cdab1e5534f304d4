// Insertion of one 640x480 depth frame: stock OctoMap insertPointCloud (default and discretize=true)
// against mapfuse's batch fusion, in the same run, on the real pcl-office/office1.pcd and on a
// synthetic frame. Also checks that our tree equals stock discretized (it must, exactly).
//   build/bench/fusion_bench [resolution_m=0.05] [repeats=5]
#include <octomap/OcTree.h>
#include <pcl/io/pcd_io.h>
#include <pcl/point_types.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <functional>
#include <string>
#include <vector>

#include "bench_util.h"
#include "mapfuse/core/occupancy_map.h"
#include "mapfuse/storage/store.h"

using mapfuse::core::OccupancyMap;
using mapfuse::core::RecordedScan;
using mapfuse::core::EncodeRecordedScan;
namespace storage = mapfuse::storage;
using mapfuse::core::Points3f;

namespace {

using mapfuse::bench::MedianMs;
using mapfuse::bench::SameTree;

// `warm`: the map already holds the same frame seen from 10 cm to the side (the next frame of a
// stream), so the insertion updates existing voxels instead of creating them.
void Run(const char* name, const Points3f& points, double resolution, int repeats, bool warm) {
  octomap::Pointcloud cloud;
  for (const auto& p : points) cloud.push_back(p.x(), p.y(), p.z());
  const octomap::point3d origin(0, 0, 0);
  const octomap::point3d side(0.1f, 0, 0);
  std::unique_ptr<octomap::OcTree> stock;
  auto fresh_stock = [&] {
    stock = std::make_unique<octomap::OcTree>(resolution);
    if (warm) stock->insertPointCloud(cloud, side, -1, false, true);
  };
  const double t_default =
      MedianMs(repeats, fresh_stock, [&] { stock->insertPointCloud(cloud, origin, -1, false, false); });
  const double t_discrete =
      MedianMs(repeats, fresh_stock, [&] { stock->insertPointCloud(cloud, origin, -1, false, true); });
  OccupancyMap::Options options;
  options.resolution_m = resolution;
  std::unique_ptr<OccupancyMap> ours;
  size_t changes = 0;
  const double t_ours = MedianMs(repeats,
                                 [&] {
                                   ours = std::make_unique<OccupancyMap>(options);
                                   if (warm) ours->InsertPointCloud(points, Eigen::Vector3f(0.1f, 0, 0));
                                 },
                                 [&] { changes = ours->InsertPointCloud(points, Eigen::Vector3f::Zero()).size(); });
  const bool same = SameTree(ours->tree(), *stock);
  std::printf("%-22s %-5s %7zu pts  stock default %8.1f ms  stock discretized %7.1f ms  mapfuse %7.1f ms  "
              "speed-up vs discretized %.2fx  leaves %zu  changed %zu  identical %s\n",
              name, warm ? "warm" : "empty", points.size(), t_default, t_discrete, t_ours, t_discrete / t_ours, ours->NumLeaves(), changes,
              same ? "yes" : "NO");
}

// The measurement log's cost per frame (docs/merging.md): the record comes free with the insertion
// (the end-point codes it sorted anyway); encoding and zstd run before the commit's lock.
void RunRecording(const char* name, const Points3f& points, double resolution, int repeats) {
  OccupancyMap::Options options;
  options.resolution_m = resolution;
  OccupancyMap map(options);
  RecordedScan record;
  map.InsertPointCloud(points, Eigen::Vector3f::Zero(), -1.0, &record);
  std::string stored;
  const double t = MedianMs(repeats, [] {}, [&] { stored = storage::Store::Compress(EncodeRecordedScan(record)); });
  std::printf("%-22s record: %zu end-point voxels, encoded %zu B, stored (zstd 3) %zu B = %.2f B/voxel, "
              "encode+compress %.2f ms\n",
              name, record.endpoints.size(), EncodeRecordedScan(record).size(), stored.size(),
              static_cast<double>(stored.size()) / static_cast<double>(record.endpoints.size()), t);
}

// A 640x480 depth frame of a 6 x 5 x 3 m room with a box in it, camera at the origin looking along +x.
Points3f SyntheticFrame() {
  Points3f points;
  const double fx = 525, fy = 525, cx = 319.5, cy = 239.5;
  for (int v = 0; v < 480; ++v) {
    for (int u = 0; u < 640; ++u) {
      Eigen::Vector3d d(1.0, -(u - cx) / fx, -(v - cy) / fy);  // camera x forward, y left, z up
      double t = 1e9;
      const Eigen::Vector3d lo(-1.5, -2.5, -1.2), hi(4.5, 2.5, 1.8);
      for (int a = 0; a < 3; ++a) {
        if (d[a] > 0) t = std::min(t, hi[a] / d[a]);
        if (d[a] < 0) t = std::min(t, lo[a] / d[a]);
      }
      // A 1 m box at x in [2, 3], y in [-0.5, 0.5], z in [-1.2, -0.2].
      if (d.x() > 0) {
        const double tb = 2.0 / d.x();
        const Eigen::Vector3d p = d * tb;
        if (std::abs(p.y()) <= 0.5 && p.z() >= -1.2 && p.z() <= -0.2) t = std::min(t, tb);
      }
      points.push_back((d * t).cast<float>());
    }
  }
  return points;
}

}  // namespace

int main(int argc, char** argv) {
  const double resolution = argc > 1 ? std::atof(argv[1]) : 0.05;
  const int repeats = argc > 2 ? std::atoi(argv[2]) : 5;
  const char* env = std::getenv("MAPFUSE_DATA_DIR");
  const std::filesystem::path data = env ? env : MAPFUSE_DEFAULT_DATA_DIR;
  std::printf("resolution %.3f m, median of %d runs; empty: into an empty map, warm: into a map holding the "
              "same frame from 10 cm aside\n",
              resolution, repeats);
  const auto office = data / "pcl-office" / "office1.pcd";
  if (std::filesystem::exists(office)) {
    pcl::PointCloud<pcl::PointXYZ> cloud;
    pcl::io::loadPCDFile(office.string(), cloud);
    Points3f points;
    for (const auto& p : cloud.points)
      if (std::isfinite(p.x) && std::isfinite(p.y) && std::isfinite(p.z)) points.emplace_back(p.x, p.y, p.z);
    Run("pcl-office/office1", points, resolution, repeats, false);
    Run("pcl-office/office1", points, resolution, repeats, true);
    RunRecording("pcl-office/office1", points, resolution, repeats);
  } else {
    std::printf("pcl-office/office1.pcd not found under %s (set MAPFUSE_DATA_DIR)\n", data.c_str());
  }
  Run("synthetic 640x480", SyntheticFrame(), resolution, repeats, false);
  Run("synthetic 640x480", SyntheticFrame(), resolution, repeats, true);
  RunRecording("synthetic 640x480", SyntheticFrame(), resolution, repeats);
  return 0;
}
