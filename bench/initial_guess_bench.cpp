// Initial-guess helpers (issue 4): VoxelsInside on a 5 x 4 x 2.6 m room (12 triangles and a finely
// tessellated copy, upright and turned 30 degrees about z), and AlignCloud (ICP, GICP) of the real
// pcl-office/office1.pcd against itself moved by 5 cm and 3 degrees, at several downsampling leaves.
//   build/bench/initial_guess_bench [resolution_m=0.05] [repeats=3]
#include <pcl/io/pcd_io.h>
#include <pcl/point_types.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <functional>
#include <numbers>
#include <string>
#include <vector>

#include "mapfuse/core/align.h"
#include "mapfuse/core/mesh.h"
#include "mapfuse/core/mesh_volume.h"

using namespace mapfuse::core;

namespace {

double MedianMs(int repeats, const std::function<void()>& run) {
  std::vector<double> ms;
  for (int i = 0; i < repeats; ++i) {
    const auto t0 = std::chrono::steady_clock::now();
    run();
    ms.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
  }
  std::sort(ms.begin(), ms.end());
  return ms[ms.size() / 2];
}

/// A box with each face cut into n x n squares (two triangles each), vertices welded per face.
TriangleMesh Box(const Eigen::Vector3d& size, int n) {
  TriangleMesh mesh;
  for (int axis = 0; axis < 3; ++axis) {
    const int u = (axis + 1) % 3, w = (axis + 2) % 3;
    for (int side = 0; side < 2; ++side) {
      const auto o = static_cast<uint32_t>(mesh.vertices.size());
      for (int i = 0; i <= n; ++i) {
        for (int j = 0; j <= n; ++j) {
          Eigen::Vector3d p;
          p[axis] = side * size[axis];
          p[u] = size[u] * i / n;
          p[w] = size[w] * j / n;
          mesh.vertices.push_back(p);
        }
      }
      for (int i = 0; i < n; ++i) {
        for (int j = 0; j < n; ++j) {
          const uint32_t a = o + i * (n + 1) + j, b = a + (n + 1), c = b + 1, d = a + 1;
          mesh.triangles.push_back({a, b, c});
          mesh.triangles.push_back({a, c, d});
        }
      }
    }
  }
  return mesh;
}

}  // namespace

int main(int argc, char** argv) {
  const double res = argc > 1 ? std::atof(argv[1]) : 0.05;
  const int repeats = argc > 2 ? std::atoi(argv[2]) : 3;
  const Eigen::Vector3d room(5.0, 4.0, 2.6);
  for (const int n : {1, 50}) {
    for (const double yaw_deg : {0.0, 30.0}) {
      const Eigen::Isometry3d T_map_room(
          Eigen::Translation3d(0.013, 0.021, 0.007) *
          Eigen::AngleAxisd(yaw_deg * std::numbers::pi / 180, Eigen::Vector3d::UnitZ()));
      const TriangleMesh mesh = Transformed(Box(room, n), T_map_room, 1.0);
      size_t count = 0;
      const double ms =
          MedianMs(repeats, [&] { count = VoxelsInside(mesh, res, 100'000'000).centres.size(); });
      std::printf("VoxelsInside room 5x4x2.6 m, %zu triangles, yaw %.0f deg, res %.3f: %zu voxels, %.1f ms\n",
                  mesh.triangles.size(), yaw_deg, res, count, ms);
    }
  }

  const char* env = std::getenv("MAPFUSE_DATA_DIR");
  const std::filesystem::path pcd =
      std::filesystem::path(env ? env : MAPFUSE_DEFAULT_DATA_DIR) / "pcl-office" / "office1.pcd";
  pcl::PointCloud<pcl::PointXYZ> cloud;
  if (pcl::io::loadPCDFile(pcd.string(), cloud) != 0) {
    std::printf("%s not found: alignment skipped\n", pcd.c_str());
    return 0;
  }
  Points3f target;
  for (const auto& p : cloud) target.emplace_back(p.x, p.y, p.z);
  Eigen::Isometry3d motion = Eigen::Isometry3d::Identity();
  motion.linear() =
      Eigen::AngleAxisd(3.0 * std::numbers::pi / 180, Eigen::Vector3d(0.2, -0.3, 1.0).normalized())
          .toRotationMatrix();
  motion.translation() = Eigen::Vector3d(0.03, -0.03, 0.025).normalized() * 0.05;
  Points3f source;
  for (const auto& p : target) source.push_back((motion * p.cast<double>()).cast<float>());
  for (const AlignMethod method : {AlignMethod::kIcp, AlignMethod::kGicp}) {
    for (const double leaf : {0.1, 0.05, 0.02}) {
      AlignOptions options;
      options.method = method;
      options.downsample_m = leaf;
      AlignResult r;
      const double ms = MedianMs(repeats, [&] { r = AlignCloud(source, target, options); });
      const Eigen::Isometry3d residual = r.correction * motion;
      std::printf(
          "AlignCloud office1 %s leaf %.2f: %zu/%zu points, %.0f ms, residual %.2f mm %.3f deg, inliers "
          "%.3f, "
          "fitness %.2e m2, converged %d\n",
          method == AlignMethod::kIcp ? "ICP " : "GICP", leaf, r.source_points, r.target_points, ms,
          1000 * residual.translation().norm(),
          Eigen::AngleAxisd(residual.linear()).angle() * 180 / std::numbers::pi, r.inlier_ratio, r.fitness_m2,
          r.converged);
    }
  }
  return 0;
}
