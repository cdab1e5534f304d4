// ICP (Besl & McKay 1992) and generalised ICP (Segal, Haehnel & Thrun 2009) through PCL, with the
// convergence flag and fitness made honest: PCL counts reaching max_iterations as convergence, and its
// getFitnessScore(max_range) compares squared distances against max_range.
#include "mapfuse/core/align.h"

#include <pcl/kdtree/kdtree_flann.h>
#include <pcl/point_cloud.h>
#include <pcl/point_types.h>
#include <pcl/registration/gicp.h>
#include <pcl/registration/icp.h>

#include <cmath>
#include <memory>
#include <string>
#include <vector>

#include "mapfuse/core/error.h"
#include "mapfuse/core/filters.h"

namespace mapfuse::core {
namespace {

using Point = pcl::PointXYZ;
using Cloud = pcl::PointCloud<Point>;

constexpr size_t kMinPoints = 10;
constexpr int kMaxIterations = 1000;
constexpr double kMinLeafM = 0.001;
constexpr double kMaxLeafM = 10.0;
// ICP stops when an iteration moves less than this (squared translation, m^2) and turns less than
// acos(kIcpRotationCos); GICP when every entry of the step changes less than its epsilon.
constexpr double kIcpTranslationSq = 1e-10;
constexpr double kIcpRotationCos = 1.0 - 1e-10;
constexpr double kGicpTranslationEps = 1e-5;
constexpr double kGicpRotationEps = 1e-5;

[[noreturn]] void BadOption(const std::string& message) { ThrowInvalid("invalid_parameter", message); }

void Validate(const AlignOptions& o) {
  if (o.method != AlignMethod::kIcp && o.method != AlignMethod::kGicp) BadOption("unknown alignment method");
  if (!(o.max_correspondence_m > 0.0) || !std::isfinite(o.max_correspondence_m))
    BadOption("max_correspondence_m must be > 0 (got " + std::to_string(o.max_correspondence_m) + ")");
  if (o.max_iterations < 1 || o.max_iterations > kMaxIterations)
    BadOption("max_iterations must be in 1..1000 (got " + std::to_string(o.max_iterations) + ")");
  if (!(o.downsample_m == 0.0 || (o.downsample_m >= kMinLeafM && o.downsample_m <= kMaxLeafM)))
    BadOption("downsample_m must be 0 or in 0.001..10 (got " + std::to_string(o.downsample_m) + ")");
}

Cloud::Ptr Prepare(const Points3f& points, double downsample_m, size_t max_points, const char* which) {
  // VoxelCentroids drops non-finite points and, unlike pcl::VoxelGrid, works for any extent.
  Points3f kept;
  if (downsample_m > 0.0) {
    kept = VoxelCentroids(points, downsample_m);
  } else {
    kept.reserve(points.size());
    for (const Eigen::Vector3f& p : points) {
      if (p.allFinite()) kept.push_back(p);
    }
  }
  if (kept.size() > max_points) {
    throw Error(ErrorCode::kPayloadTooLarge, "too_large",
                std::string("the ") + which + " cloud has " + std::to_string(kept.size()) +
                    " points after downsampling (limit " + std::to_string(max_points) + "); downsample more");
  }
  if (kept.size() < kMinPoints) {
    ThrowInvalid("alignment_failed", std::string("the ") + which + " cloud has " +
                                         std::to_string(kept.size()) + " points, fewer than " +
                                         std::to_string(kMinPoints));
  }
  auto cloud = std::make_shared<Cloud>();
  cloud->reserve(kept.size());
  for (const Eigen::Vector3f& p : kept) cloud->push_back(Point(p.x(), p.y(), p.z()));
  cloud->is_dense = true;
  return cloud;
}

/// PCL's GICP with its iteration count readable.
template <typename Base>
class Counted : public Base {
 public:
  [[nodiscard]] int iterations() const { return this->nr_iterations_; }
};

/// Runs `reg` from identity and returns its final transform.
template <typename Registration>
Eigen::Matrix4f Run(Registration& reg, const Cloud::Ptr& source, const Cloud::Ptr& target,
                    const AlignOptions& o) {
  reg.setInputSource(source);
  reg.setInputTarget(target);
  reg.setMaxCorrespondenceDistance(o.max_correspondence_m);
  reg.setMaximumIterations(o.max_iterations);
  Cloud aligned;
  reg.align(aligned);
  return reg.getFinalTransformation();
}

Eigen::Isometry3d ToIsometry(const Eigen::Matrix4f& m) {
  // PCL works in float: re-orthonormalise so that callers get a proper rotation.
  const Eigen::Matrix4d md = m.cast<double>();
  Eigen::Isometry3d t = Eigen::Isometry3d::Identity();
  t.linear() = Eigen::Quaterniond(Eigen::Matrix3d(md.topLeftCorner<3, 3>())).normalized().toRotationMatrix();
  t.translation() = md.topRightCorner<3, 1>();
  return t;
}

}  // namespace

AlignResult AlignCloud(const Points3f& source_map, const Points3f& target_map, const AlignOptions& options) {
  Validate(options);
  const Cloud::Ptr source = Prepare(source_map, options.downsample_m, options.max_points, "source");
  const Cloud::Ptr target = Prepare(target_map, options.downsample_m, options.max_points, "target");

  AlignResult result;
  result.source_points = source->size();
  result.target_points = target->size();
  Eigen::Matrix4f transform = Eigen::Matrix4f::Identity();
  if (options.method == AlignMethod::kIcp) {
    pcl::IterativeClosestPoint<Point, Point> icp;
    icp.setTransformationEpsilon(kIcpTranslationSq);
    icp.setTransformationRotationEpsilon(kIcpRotationCos);
    transform = Run(icp, source, target, options);
    // The criteria tell the iteration limit (and running out of correspondences) from a small step.
    using State = pcl::registration::DefaultConvergenceCriteria<float>::ConvergenceState;
    const State state = icp.getConvergeCriteria()->getConvergenceState();
    result.converged = icp.hasConverged() && (state == State::CONVERGENCE_CRITERIA_TRANSFORM ||
                                              state == State::CONVERGENCE_CRITERIA_ABS_MSE ||
                                              state == State::CONVERGENCE_CRITERIA_REL_MSE);
  } else {
    Counted<pcl::GeneralizedIterativeClosestPoint<Point, Point>> gicp;
    // GICP estimates each point's covariance from its k nearest neighbours; with fewer points PCL
    // only logs an error and then indexes the covariances it did not compute (heap overflow under
    // ASan: api_fuzz, POST .../initial-guess/{ig}/align on a map of 19 measured voxels).
    const size_t neighbours = static_cast<size_t>(gicp.getCorrespondenceRandomness());
    if (source->size() < neighbours || target->size() < neighbours) {
      ThrowInvalid("alignment_failed", "GICP needs at least " + std::to_string(neighbours) +
                                           " points in each cloud after downsampling (source " +
                                           std::to_string(source->size()) + ", target " +
                                           std::to_string(target->size()) + "); use method icp");
    }
    gicp.setTransformationEpsilon(kGicpTranslationEps);
    gicp.setRotationEpsilon(kGicpRotationEps);
    transform = Run(gicp, source, target, options);
    // GICP sets converged_ on the iteration limit too; a step below its epsilons stops it earlier.
    result.converged = gicp.hasConverged() && gicp.iterations() < options.max_iterations;
  }
  if (!transform.allFinite()) {  // a degenerate solve: report no correction rather than NaNs
    transform = Eigen::Matrix4f::Identity();
    result.converged = false;
  }
  result.correction = ToIsometry(transform);

  // Fitness and inliers of the returned (double, orthonormal) transform.
  pcl::KdTreeFLANN<Point> tree;
  tree.setInputCloud(target);
  const double max_sq = options.max_correspondence_m * options.max_correspondence_m;
  const Eigen::Isometry3f correction_f = result.correction.cast<float>();
  pcl::Indices index(1);
  std::vector<float> distance_sq(1);
  size_t inliers = 0;
  double sum_sq = 0.0;
  for (const Point& p : *source) {
    const Eigen::Vector3f q = correction_f * p.getVector3fMap();
    if (tree.nearestKSearch(Point(q.x(), q.y(), q.z()), 1, index, distance_sq) == 1 &&
        distance_sq[0] <= max_sq) {
      ++inliers;
      sum_sq += distance_sq[0];
    }
  }
  result.inlier_ratio = static_cast<double>(inliers) / static_cast<double>(source->size());
  result.fitness_m2 = inliers > 0 ? sum_sq / static_cast<double>(inliers) : max_sq;
  return result;
}

}  // namespace mapfuse::core
