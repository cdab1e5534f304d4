#include "mapfuse/core/filters.h"

#include "mapfuse/core/occupancy_map.h"

#include <pcl/filters/statistical_outlier_removal.h>
#include <pcl/filters/voxel_grid.h>
#include <pcl/point_cloud.h>
#include <pcl/point_types.h>
#include <pcl/surface/mls.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <iterator>
#include <limits>
#include <memory>
#include <string>
#include <unordered_map>

#include "mapfuse/core/error.h"

namespace mapfuse::core {
namespace {

using Cloud = pcl::PointCloud<pcl::PointXYZ>;

constexpr int kMaxMeanK = 1000;
constexpr double kMinLeafM = 0.001;
constexpr double kMaxLeafM = 10.0;
constexpr double kMaxSearchRadiusM = 5.0;
constexpr double kMaxUpsamplingRatio = 20.0;  ///< radius / step; bounds the samples per input point
// Below this many cells (and cell indices) pcl::VoxelGrid's int arithmetic is safe. PCL's own limit is
// 2^31 - 1 cells; the margin covers float rounding in its extent computation.
constexpr double kPclVoxelSafeLimit = 1073741824.0;  // 2^30

std::string Num(double v) { return std::to_string(v); }

[[noreturn]] void Fail(const std::string& field, const std::string& rule, double value) {
  ThrowInvalid("invalid_filters", "filters." + field + " must be " + rule + " (got " + Num(value) + ")");
}

bool Finite(const Eigen::Vector3f& p) {
  return std::isfinite(p.x()) && std::isfinite(p.y()) && std::isfinite(p.z());
}

Cloud::Ptr ToPcl(const Points3f& points) {
  auto cloud = std::make_shared<Cloud>();
  cloud->reserve(points.size());
  for (const Eigen::Vector3f& p : points) {
    if (Finite(p)) cloud->push_back(pcl::PointXYZ(p.x(), p.y(), p.z()));
  }
  cloud->is_dense = true;
  return cloud;
}

Points3f FromPcl(const Cloud& cloud) {
  Points3f points;
  points.reserve(cloud.size());
  for (const pcl::PointXYZ& p : cloud) points.emplace_back(p.x, p.y, p.z);
  return points;
}

Cloud::Ptr RemoveStatisticalOutliers(const Cloud::Ptr& cloud, const FilterOptions::StatisticalOutlier& o) {
  // PCL asks its k-d tree for mean_k + 1 neighbours and then reads mean_k + 1 distances even when the
  // tree returned fewer (a cloud of <= mean_k points): past the vector's size, where stale zeros happen
  // to sit. Clamp k so that every read is real. Under 3 points there is no spread to judge.
  if (cloud->size() < 3) return cloud;
  const int k = std::min<int>(o.mean_k, static_cast<int>(cloud->size()) - 1);
  pcl::StatisticalOutlierRemoval<pcl::PointXYZ> sor;
  sor.setInputCloud(cloud);
  sor.setMeanK(k);
  sor.setStddevMulThresh(o.stddev_mul);
  auto out = std::make_shared<Cloud>();
  sor.filter(*out);
  return out;
}

// True when pcl::VoxelGrid computes its cell indices without int overflow for this cloud: its
// dx * dy * dz cell count must fit in int32 (else it warns and returns the input unfiltered) and so
// must floor(coordinate / leaf) (else its int casts overflow silently).
bool PclVoxelGridIsSafe(const Cloud& cloud, float inverse_leaf) {
  Eigen::Vector3f lo = Eigen::Vector3f::Constant(std::numeric_limits<float>::max());
  Eigen::Vector3f hi = Eigen::Vector3f::Constant(std::numeric_limits<float>::lowest());
  for (const pcl::PointXYZ& p : cloud) {
    lo = lo.cwiseMin(p.getVector3fMap());
    hi = hi.cwiseMax(p.getVector3fMap());
  }
  double cells = 1.0;
  for (int a = 0; a < 3; ++a) {
    const double lo_cell = std::floor(lo[a] * inverse_leaf);
    const double hi_cell = std::floor(hi[a] * inverse_leaf);
    if (!(std::abs(lo_cell) < kPclVoxelSafeLimit && std::abs(hi_cell) < kPclVoxelSafeLimit)) return false;
    const double pcl_extent = static_cast<double>((hi[a] - lo[a]) * inverse_leaf) + 1.0;
    cells *= std::max(hi_cell - lo_cell + 1.0, pcl_extent);
  }
  return cells < kPclVoxelSafeLimit;
}

Cloud::Ptr VoxelGrid(const Cloud::Ptr& cloud, const FilterOptions::VoxelGrid& o) {
  const float leaf = static_cast<float>(o.leaf_size_m);
  if (!PclVoxelGridIsSafe(*cloud, 1.0f / leaf)) {
    Points3f centroids = VoxelCentroids(FromPcl(*cloud), o.leaf_size_m);
    return ToPcl(centroids);
  }
  pcl::VoxelGrid<pcl::PointXYZ> grid;
  grid.setInputCloud(cloud);
  grid.setLeafSize(leaf, leaf, leaf);
  auto out = std::make_shared<Cloud>();
  grid.filter(*out);
  return out;
}

Cloud::Ptr MovingLeastSquares(const Cloud::Ptr& cloud, const FilterOptions::Mls& o) {
  pcl::MovingLeastSquares<pcl::PointXYZ, pcl::PointXYZ> mls;
  mls.setInputCloud(cloud);
  mls.setComputeNormals(false);
  mls.setPolynomialOrder(2);
  mls.setNumberOfThreads(static_cast<unsigned>(FusionThreads()));  // OpenMP in PCL: the frame's points split
  mls.setSearchRadius(o.search_radius_m);  // also sets the Gaussian weight's parameter to radius^2
  if (o.upsampling_radius_m > 0.0) {
    mls.setUpsamplingMethod(pcl::MovingLeastSquares<pcl::PointXYZ, pcl::PointXYZ>::SAMPLE_LOCAL_PLANE);
    mls.setUpsamplingRadius(o.upsampling_radius_m);
    mls.setUpsamplingStepSize(o.upsampling_step_m);
  }
  auto out = std::make_shared<Cloud>();
  mls.process(*out);
  return out;
}

// A voxel cell: floor(coordinate / leaf) per axis, kept as floats so any finite input has a cell.
struct Cell {
  float x, y, z;
  bool operator==(const Cell& o) const { return x == o.x && y == o.y && z == o.z; }
  bool operator<(const Cell& o) const {  // pcl::VoxelGrid's order: z, then y, then x
    if (z != o.z) return z < o.z;
    if (y != o.y) return y < o.y;
    return x < o.x;
  }
};

struct CellHash {
  size_t operator()(const Cell& c) const {
    uint32_t bits[3];
    std::memcpy(bits, &c, sizeof(bits));
    uint64_t h = 1469598103934665603ull;
    for (uint32_t b : bits) h = (h ^ b) * 1099511628211ull;
    return static_cast<size_t>(h ^ (h >> 29));
  }
};

}  // namespace

void Validate(const FilterOptions& o) {
  if (o.pass_through) {
    static const char* kAxis[] = {"x", "y", "z"};
    for (int a = 0; a < 3; ++a) {
      if (!(o.pass_through->min[a] <= o.pass_through->max[a])) {
        ThrowInvalid("invalid_filters", std::string("filters.pass_through.min must be <= max (axis ") +
                                            kAxis[a] + ": " + Num(o.pass_through->min[a]) + " > " +
                                            Num(o.pass_through->max[a]) + ")");
      }
    }
  }
  if (const auto& s = o.statistical_outlier) {
    if (s->mean_k < 1 || s->mean_k > kMaxMeanK) Fail("statistical_outlier.mean_k", "in [1, 1000]", s->mean_k);
    if (!std::isfinite(s->stddev_mul) || !(s->stddev_mul > 0.0)) {
      Fail("statistical_outlier.stddev_mul", "a finite number > 0", s->stddev_mul);
    }
  }
  if (const auto& v = o.voxel_grid) {
    if (!(v->leaf_size_m >= kMinLeafM && v->leaf_size_m <= kMaxLeafM)) {
      Fail("voxel_grid.leaf_size_m", "in [0.001, 10]", v->leaf_size_m);
    }
  }
  if (const auto& m = o.mls) {
    if (!(m->search_radius_m > 0.0 && m->search_radius_m <= kMaxSearchRadiusM)) {
      Fail("mls.search_radius_m", "in (0, 5]", m->search_radius_m);
    }
    if (!std::isfinite(m->upsampling_radius_m) || m->upsampling_radius_m < 0.0) {
      Fail("mls.upsampling_radius_m", "a finite number >= 0", m->upsampling_radius_m);
    }
    if (!std::isfinite(m->upsampling_step_m) || m->upsampling_step_m < 0.0) {
      Fail("mls.upsampling_step_m", "a finite number >= 0", m->upsampling_step_m);
    }
    if ((m->upsampling_radius_m > 0.0) != (m->upsampling_step_m > 0.0)) {
      Fail("mls.upsampling_step_m", "0 when upsampling_radius_m is 0 and > 0 otherwise",
           m->upsampling_step_m);
    }
    if (m->upsampling_radius_m > 0.0) {
      if (m->upsampling_step_m > m->upsampling_radius_m) {
        Fail("mls.upsampling_step_m", "<= upsampling_radius_m", m->upsampling_step_m);
      }
      if (m->upsampling_radius_m > kMaxUpsamplingRatio * m->upsampling_step_m) {
        Fail("mls.upsampling_step_m", ">= upsampling_radius_m / 20", m->upsampling_step_m);
      }
    }
  }
}

Points3f PassThrough(const Points3f& points, const Eigen::Vector3f& min, const Eigen::Vector3f& max) {
  Points3f inside;
  inside.reserve(points.size());
  for (const Eigen::Vector3f& p : points) {
    if ((p.array() >= min.array()).all() && (p.array() <= max.array()).all()) inside.push_back(p);
  }
  return inside;
}

Points3f ApplyCloudFilters(const Points3f& points, const FilterOptions& o) {
  Validate(o);
  if (points.empty()) return {};
  if (!o.statistical_outlier && !o.voxel_grid && !o.mls) {
    Points3f finite;
    finite.reserve(points.size());
    std::copy_if(points.begin(), points.end(), std::back_inserter(finite), Finite);
    return finite;
  }
  Cloud::Ptr cloud = ToPcl(points);
  if (cloud->empty()) return {};
  // Each stage on as little as it needs (issue 11): the voxel grid first (a 640 x 480 frame at 3 cm
  // keeps a tenth of its points), then the outlier statistics and the surface fit on what is left.
  if (o.voxel_grid) cloud = VoxelGrid(cloud, *o.voxel_grid);
  if (o.statistical_outlier && !cloud->empty()) cloud = RemoveStatisticalOutliers(cloud, *o.statistical_outlier);
  if (o.mls && !cloud->empty()) cloud = MovingLeastSquares(cloud, *o.mls);
  return FromPcl(*cloud);
}

Points3f VoxelCentroids(const Points3f& points, double leaf_size_m) {
  // Same cell arithmetic as pcl::VoxelGrid: floor(coordinate * (1 / leaf)) in float.
  const float inverse_leaf = 1.0f / static_cast<float>(leaf_size_m);
  struct Sum {
    Eigen::Vector3d xyz = Eigen::Vector3d::Zero();
    size_t count = 0;
  };
  std::unordered_map<Cell, size_t, CellHash> index_of_cell;
  std::vector<Cell> cells;
  std::vector<Sum> sums;
  for (const Eigen::Vector3f& p : points) {
    if (!Finite(p)) continue;
    // + 0.0f turns -0 into +0 so that both land in the same cell, as PCL's int cast does.
    const Cell cell{std::floor(p.x() * inverse_leaf) + 0.0f, std::floor(p.y() * inverse_leaf) + 0.0f,
                    std::floor(p.z() * inverse_leaf) + 0.0f};
    const auto [it, inserted] = index_of_cell.try_emplace(cell, cells.size());
    if (inserted) {
      cells.push_back(cell);
      sums.emplace_back();
    }
    Sum& sum = sums[it->second];
    sum.xyz += p.cast<double>();
    ++sum.count;
  }
  std::vector<size_t> order(cells.size());
  for (size_t i = 0; i < order.size(); ++i) order[i] = i;
  std::sort(order.begin(), order.end(), [&](size_t a, size_t b) { return cells[a] < cells[b]; });
  Points3f centroids;
  centroids.reserve(order.size());
  for (size_t i : order)
    centroids.push_back((sums[i].xyz / static_cast<double>(sums[i].count)).cast<float>());
  return centroids;
}

}  // namespace mapfuse::core
