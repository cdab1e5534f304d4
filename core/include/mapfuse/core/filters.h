// Point-cloud filters of the streaming pipeline (docs/protocol.md `filters`): a pass-through box,
// then PCL's voxel-grid down-sampling, statistical outlier removal and moving-least-squares
// smoothing / up-sampling (Alexa et al. 2003, "Computing and rendering point set surfaces"; PCL's
// pcl::MovingLeastSquares). PCL stays inside filters.cpp.
#pragma once

#include <limits>
#include <optional>

#include "mapfuse/core/geometry.h"

namespace mapfuse::core {

/// Which filters to run, each optional (unset = skipped), with PCL's parameters.
struct FilterOptions {
  /// Keeps the points inside an axis-aligned box (inclusive). Default: everything.
  struct PassThrough {
    Eigen::Vector3f min = Eigen::Vector3f::Constant(-std::numeric_limits<float>::infinity());
    Eigen::Vector3f max = Eigen::Vector3f::Constant(std::numeric_limits<float>::infinity());
    bool in_map_frame = true;  ///< box in the map frame (true) or the sensor frame (false)
  };
  /// pcl::StatisticalOutlierRemoval: drops points whose mean distance to their mean_k nearest
  /// neighbours is above mean + stddev_mul * stddev over the cloud.
  struct StatisticalOutlier {
    int mean_k = 20;          ///< in [1, 1000]
    double stddev_mul = 1.0;  ///< finite, > 0
  };
  /// pcl::VoxelGrid: one point, the centroid, per occupied cube of edge leaf_size_m.
  struct VoxelGrid {
    double leaf_size_m = 0.05;  ///< in [0.001, 10]
  };
  /// pcl::MovingLeastSquares with a polynomial of order 2: projects each point onto the surface fitted
  /// to its neighbours within search_radius_m; with up-sampling, samples a disc of radius
  /// upsampling_radius_m around each point with step upsampling_step_m (SAMPLE_LOCAL_PLANE).
  struct Mls {
    double search_radius_m = 0.08;     ///< in (0, 5]
    double upsampling_radius_m = 0.0;  ///< 0 = smoothing only; else > 0 with upsampling_step_m
    double upsampling_step_m = 0.0;    ///< 0 = smoothing only; in (radius / 20, radius] when up-sampling
  };

  std::optional<PassThrough> pass_through;
  std::optional<StatisticalOutlier> statistical_outlier;
  std::optional<VoxelGrid> voxel_grid;
  std::optional<Mls> mls;
};

/// Throws Error(kInvalidArgument, "invalid_filters") with a message naming the field
/// ("filters.voxel_grid.leaf_size_m must be ..."): pass_through min > max or NaN; mean_k outside
/// [1, 1000]; stddev_mul not finite > 0; leaf_size_m outside [0.001, 10]; search_radius_m outside
/// (0, 5]; up-sampling radius/step negative, not finite, or one zero and not the other; a step
/// larger than the radius (no sample would fall in the disc) or below radius / 20 (over ~1200 samples
/// per input point).
void Validate(const FilterOptions& options);

/// The points inside the box [min, max] (inclusive, component-wise), in input order. Thread safe.
[[nodiscard]] Points3f PassThrough(const Points3f& points, const Eigen::Vector3f& min,
                                   const Eigen::Vector3f& max);

/// Runs the set filters among voxel grid, statistical outlier removal and MLS, in that order; the
/// pass-through box is not applied here (the pipeline applies it in its frame). Validates `options`
/// first (see Validate). Non-finite points are dropped. Empty input gives empty output.
/// PCL's semantics and arithmetic, with neighbours found from grids of cells instead of k-d trees
/// (after the voxel grid about one point is left per leaf, so a point's neighbours lie in the few
/// cells around its own) and every stage split over FusionThreads() threads:
/// - the voxel grid is pcl::VoxelGrid's output bit for bit (its float cell arithmetic, its sort, so its
///   order of points within a cell and its float sums);
/// - statistical outlier removal keeps exactly the points pcl::StatisticalOutlierRemoval keeps (exact
///   k nearest, FLANN's float distances, PCL's statistics);
/// - MLS fits PCL's equations (pcl::MLSResult) to the same neighbour sets as PCL's radius search, but
///   sums the polynomial's normal equations point by point in the grid's order where PCL multiplies
///   dynamic matrices in its k-d tree's order: results agree to rounding (tested within 1e-6 m; on the
///   room frame every output float is PCL's); the output is in input order and the same at any thread
///   count (PCL's OpenMP output order varies from run to run).
/// Differences from calling PCL directly:
/// - statistical outlier removal on a cloud of at most mean_k points uses k = size - 1 (PCL would
///   read past the end of its neighbour distances), and is skipped below 3 points (no spread to judge);
/// - the voxel grid falls back to VoxelCentroids() when PCL's integer cell index would overflow
///   (large extent for the leaf size; PCL then warns and returns the input unfiltered);
/// - MLS drops points with fewer than 3 neighbours within search_radius_m, as PCL does.
/// PCL's own classes run instead (ApplyCloudFiltersWithPcl's stages) when a cloud spans over 2^21
/// cells on an axis or 2^22 rows of cells for the stage's cell size (leaf, or about half the MLS
/// radius), and for SOR with mean_k >= 250 (FLANN returns that many neighbours unsorted and PCL sums
/// them in that order).
/// Thread safe (no shared state; starts up to FusionThreads() - 1 helper threads per stage); cost
/// grows with the neighbourhood sizes, so large MLS radii on dense clouds are slow.
[[nodiscard]] Points3f ApplyCloudFilters(const Points3f& points, const FilterOptions& options);

/// The same chain run by PCL's own classes (pcl::VoxelGrid, pcl::StatisticalOutlierRemoval on its
/// k-d tree, pcl::MovingLeastSquares with FusionThreads() OpenMP threads): the reference that
/// ApplyCloudFilters is tested and benchmarked against, with the same clamps and fallbacks. Several
/// times slower; with more than one fusion thread PCL's MLS output order varies from run to run.
[[nodiscard]] Points3f ApplyCloudFiltersWithPcl(const Points3f& points, const FilterOptions& options);

/// The centroid of the points in each occupied cell (floor(x / leaf), floor(y / leaf),
/// floor(z / leaf)), ordered by cell z, then y, then x: the cells and order of pcl::VoxelGrid, for any
/// extent. Non-finite points are dropped. `leaf_size_m` > 0. Thread safe.
[[nodiscard]] Points3f VoxelCentroids(const Points3f& points, double leaf_size_m);

}  // namespace mapfuse::core
