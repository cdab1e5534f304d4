// Batch point queries: in-process OcTree::search against POST /query/points (binary form) on a real
// mapfused, on the real geb079.bt; and diff sizes per changed leaf against the full .bt.
//   build/bench/query_bench [points=1000000] [repeats=5] [leaves]
//   build/bench/query_bench write-ot LEAVES FILE   (the synthetic map as .ot, for run_latency_bench.sh)
// With `leaves`, the map is bench/synthetic_map.h's cube of that many full-depth leaves (imported as
// .ot) instead of geb079, and the points are uniform inside the cube.
#include <octomap/AbstractOcTree.h>
#include <octomap/OcTree.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <memory>
#include <random>
#include <sstream>

#include "mapfuse/core/change_set.h"
#include "mapfuse/core/occupancy_map.h"
#include "mapfuse/storage/store.h"
#include "synthetic_map.h"
#include "testing/data_dir.h"
#include "testing/http_client.h"
#include "testing/server_process.h"

namespace {

double Seconds(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

}  // namespace

int main(int argc, char** argv) {
  if (argc == 4 && std::string(argv[1]) == "write-ot") {  // for bench/run_latency_bench.sh
    std::ofstream out(argv[3], std::ios::binary);
    mapfuse::bench::SyntheticMap(std::stoul(argv[2]), 0.05).WriteFull(out);
    return out ? 0 : 1;
  }
  const size_t n = argc > 1 ? std::stoul(argv[1]) : 1000000;
  const int repeats = argc > 2 ? std::atoi(argv[2]) : 5;
  const size_t synthetic_leaves = argc > 3 ? std::stoul(argv[3]) : 0;
  double resolution = 0.08;
  std::string file;  // the map as imported: geb079.bt or the synthetic .ot
  if (synthetic_leaves > 0) {
    resolution = 0.05;
    std::ostringstream out;
    mapfuse::bench::SyntheticMap(synthetic_leaves, resolution).WriteFull(out);
    file = out.str();
  } else {
    const auto data = mapfuse::testing::DataDir();
    if (!data || !std::filesystem::exists(*data / "octomap-samples/geb079.bt")) {
      std::printf("geb079.bt not found (set MAPFUSE_DATA_DIR)\n");
      return 0;
    }
    std::ifstream in(*data / "octomap-samples/geb079.bt", std::ios::binary);
    file.assign(std::istreambuf_iterator<char>(in), {});
  }
  const bool binary_file = synthetic_leaves == 0;
  std::unique_ptr<octomap::OcTree> tree_owner;
  {
    std::istringstream in(file);
    if (binary_file) {
      tree_owner = std::make_unique<octomap::OcTree>(resolution);
      tree_owner->readBinary(in);
    } else {
      tree_owner.reset(dynamic_cast<octomap::OcTree*>(octomap::AbstractOcTree::read(in)));
    }
  }
  octomap::OcTree& tree = *tree_owner;
  std::printf("map: %s, %zu leaves\n", binary_file ? "geb079.bt" : "synthetic cube", tree.getNumLeafNodes());
  double x0, y0, z0, x1, y1, z1;
  tree.getMetricMin(x0, y0, z0);
  tree.getMetricMax(x1, y1, z1);
  std::mt19937 rng(1);
  std::uniform_real_distribution<float> ux(x0, x1), uy(y0, y1), uz(z0, z1);
  std::vector<float> xyz(3 * n);
  for (size_t i = 0; i < n; ++i) {
    xyz[3 * i] = ux(rng);
    xyz[3 * i + 1] = uy(rng);
    xyz[3 * i + 2] = uz(rng);
  }

  double best_local = 1e9;
  size_t occupied = 0;
  for (int r = 0; r < repeats; ++r) {
    const auto t0 = std::chrono::steady_clock::now();
    occupied = 0;
    for (size_t i = 0; i < n; ++i) {
      const auto* node = tree.search(xyz[3 * i], xyz[3 * i + 1], xyz[3 * i + 2]);
      occupied += node != nullptr && tree.isNodeOccupied(node);
    }
    best_local = std::min(best_local, Seconds(t0));
  }
  std::printf("in-process OcTree::search, 1 thread: %zu points in %.1f ms = %.2f M points/s (%zu occupied)\n", n,
              best_local * 1e3, n / best_local / 1e6, occupied);

  {
    mapfuse::core::OccupancyMap::Options options;
    options.resolution_m = resolution;
    mapfuse::core::OccupancyMap map(options);
    std::istringstream file_in(file);
    map.Apply(map.ChangesToReplaceWith(file_in, binary_file));
    std::vector<mapfuse::core::PointResult> results(n);
    double best = 1e9;
    for (int r = 0; r < repeats; ++r) {
      const auto t0 = std::chrono::steady_clock::now();
      map.QueryPoints(xyz.data(), n, results.data());
      best = std::min(best, Seconds(t0));
    }
    std::printf("in-process OccupancyMap::QueryPoints, 1 thread: %zu points in %.1f ms = %.2f M points/s\n", n,
                best * 1e3, n / best / 1e6);
  }

  mapfuse::testing::ServerProcess server({"--max-import-nodes", "100000000", "--max-body-bytes", "2GiB",
                                          "--max-map-leaves", "100000000"});
  mapfuse::testing::HttpClient client(server.port(), 300);
  (void)client.Post("/v1/maps", "{\"name\":\"q\",\"resolution_m\":" + std::to_string(resolution) + "}");
  const auto imported = client.Post("/v1/maps/1/octomap", file, "application/octet-stream");
  if (imported.status != 200) std::printf("import: HTTP %d %s\n", imported.status, imported.body.substr(0, 200).c_str());
  const std::string& bt = file;
  std::string body(reinterpret_cast<const char*>(xyz.data()), xyz.size() * 4);
  double best_http = 1e9;
  size_t bytes = 0;
  for (int r = 0; r < repeats; ++r) {
    const auto t0 = std::chrono::steady_clock::now();
    auto answer = client.Post("/v1/maps/1/query/points", body, "application/octet-stream");
    best_http = std::min(best_http, Seconds(t0));
    bytes = answer.body.size();
    if (answer.status != 200) std::printf("HTTP %d %s\n", answer.status, answer.body.c_str());
  }
  std::printf("HTTP POST /query/points binary:     %zu points in %.1f ms = %.2f M points/s (request %zu B, answer %zu B)\n",
              n, best_http * 1e3, n / best_http / 1e6, body.size(), bytes);

  if (!binary_file) return 0;
  // Diff sizes: the import as one version, and one scan-sized change.
  auto diff = client.Get("/v1/maps/1/diff?from=0&to=1");
  const auto changes = mapfuse::core::Decode(mapfuse::storage::Store::Decompress(diff.body));
  std::printf("diff 0->1 (whole geb079): %zu changed leaves, %zu B compressed = %.2f B/leaf; .bt file %zu B\n",
              changes.size(), diff.body.size(), static_cast<double>(diff.body.size()) / changes.size(), bt.size());
  std::vector<float> scan;
  for (int i = 0; i < 20000; ++i) {
    const double a = i * 2 * M_PI / 20000;
    scan.insert(scan.end(), {static_cast<float>(5 * std::cos(a)), static_cast<float>(5 * std::sin(a)), 0.5f});
  }
  client.Post("/v1/maps/1/scans?origin=0,0,0.5", std::string(reinterpret_cast<const char*>(scan.data()), scan.size() * 4),
              "application/octet-stream");
  auto small = client.Get("/v1/maps/1/diff?from=1&to=2");
  const auto small_changes = mapfuse::core::Decode(mapfuse::storage::Store::Decompress(small.body));
  std::printf("diff 1->2 (one 20000-ray planar scan): %zu changed leaves, %zu B compressed = %.2f B/leaf\n",
              small_changes.size(), small.body.size(), static_cast<double>(small.body.size()) / small_changes.size());
  return 0;
}
