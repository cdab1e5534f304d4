// SE(3) pose-graph optimisation, run after a loop closure to spread the accumulated drift over the
// keyframe poses. Nodes are poses T_map_node; an edge is a measured relative pose T_from_to with an
// information matrix. The residual is the one of Ceres' examples/slam/pose_graph_3d (Kümmerle et al.
// 2011, "g2o: A General Framework for Graph Optimization", with the quaternion error of Grisetti et
// al. 2010, "A Tutorial on Graph-Based SLAM"):
//
//   T_from_to_estimated = T_map_from^-1 * T_map_to
//   e_translation = t(T_from_to_estimated) - t(T_from_to_measured)              [m, frame `from`]
//   e_rotation    = 2 * vec(q(T_from_to_measured) * q(T_from_to_estimated)^-1)  [rad, frame `from`]
//   r = sqrt(information) * [e_translation; e_rotation],   cost = 1/2 * sum_edges rho(|r|^2)
//
// e_rotation equals the angle-axis error for small errors (its norm is 2 sin(angle / 2)), so the
// rotation block of the information is in 1/rad^2. Ceres and its types stay in pose_graph.cpp.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cstddef>
#include <string>
#include <vector>

namespace mapfuse::vslam {

/// Solver settings for OptimizePoseGraph. Checked on every call; bad values throw
/// core::Error(kInvalidArgument, "invalid_pose_graph_options").
struct PoseGraphOptions {
  /// Maximum number of Levenberg-Marquardt iterations (>= 0; 0 only evaluates the initial cost).
  int max_iterations = 100;
  /// Wall-clock budget of the Ceres solve in seconds (> 0), checked between iterations, so one
  /// iteration may overrun it. Problem construction and input checks are not counted.
  double max_time_s = 2.0;
  /// Huber threshold a (> 0) on the norm of the whitened 6-vector residual r of each edge, in that
  /// edge's standard deviations: rho(s = |r|^2) = s for |r| <= a, 2 a |r| - a^2 beyond, so an edge
  /// past a pulls with a constant force instead of one growing with its error. The default,
  /// sqrt(chi2_6(0.95)) = 3.55, leaves 95 % of inlier edges with honest information quadratic; a = 1
  /// would also cap a correct loop closure whose drift exceeds what the odometry information claims
  /// and leave it half closed. Huber is convex, so it has no false minima; it limits, but does not
  /// remove, the damage of a wrong loop edge (reject those before optimising). A redescending loss
  /// (Cauchy) was rejected: from the drifted start it leaves a correct loop with large drift open.
  double robust_loss_scale = 3.55;
  /// Apply the Huber loss to every edge; false gives plain least squares.
  bool robust_loss = true;
  /// Threads for Jacobian evaluation and linear algebra (>= 1). 1 gives bit-identical results for
  /// identical input; more threads may change the last bits.
  int threads = 1;
};

/// A relative-pose measurement between two nodes: T_map_to = T_map_from * T_from_to when exact.
struct PoseGraphEdge {
  /// Index of the node the measurement is expressed in.
  std::size_t from = 0;
  /// Index of the measured node; must differ from `from`.
  std::size_t to = 0;
  /// Measured pose of node `to` in the frame of node `from` (rotation must be orthonormal).
  Eigen::Isometry3d T_from_to = Eigen::Isometry3d::Identity();
  /// Inverse covariance of the error [e_translation (x, y, z) in m; e_rotation (x, y, z) in rad], both
  /// in the frame of `from` (see the file comment). Symmetric positive definite, finite.
  Eigen::Matrix<double, 6, 6> information = Eigen::Matrix<double, 6, 6>::Identity();
};

/// Outcome of OptimizePoseGraph.
struct PoseGraphResult {
  /// Optimised poses, same size and order as the input. Fixed nodes and nodes without edges are
  /// returned bit-identical to their input.
  std::vector<Eigen::Isometry3d> T_map_node;
  /// True when Ceres met a convergence tolerance; false when it stopped on max_iterations or
  /// max_time_s (the poses are then the best ones reached) or failed numerically (the poses are then
  /// the input ones); `message` says which.
  bool converged = false;
  /// Levenberg-Marquardt iterations run (successful and rejected steps).
  int iterations = 0;
  /// Cost before and after, 1/2 * sum_edges rho(|r|^2), in squared standard deviations.
  double initial_cost = 0.0;
  double final_cost = 0.0;
  /// Time Ceres spent, preprocessing included, in seconds.
  double solve_time_s = 0.0;
  /// Ceres' termination message (or why nothing was solved), for logs.
  std::string message;
};

/// Optimises the poses of `T_map_node_initial` against `edges`, holding the nodes of `fixed_nodes`
/// where they are. Gauge: every connected component of the graph with no node in `fixed_nodes` keeps
/// its lowest-index node fixed, so an empty `fixed_nodes` fixes node 0 of a connected graph.
/// Throws core::Error(kInvalidArgument, "invalid_pose_graph") for an edge or fixed-node index out of
/// range, an edge from a node to itself, a non-finite pose or information, a non-orthonormal
/// rotation, or an information matrix that is not symmetric positive definite; and
/// "invalid_pose_graph_options" for bad options. Pure function: thread safe, deterministic with
/// options.threads == 1.
[[nodiscard]] PoseGraphResult OptimizePoseGraph(const std::vector<Eigen::Isometry3d>& T_map_node_initial,
                                                const std::vector<PoseGraphEdge>& edges,
                                                const std::vector<std::size_t>& fixed_nodes,
                                                const PoseGraphOptions& options = {});

/// Diagonal information for independent, isotropic errors: 1 / sigma^2 on the translation block
/// (sigma_translation_m in m) and on the rotation block (sigma_rotation_rad in rad). Throws
/// core::Error(kInvalidArgument, "invalid_pose_graph") unless both sigmas are finite and > 0.
[[nodiscard]] Eigen::Matrix<double, 6, 6> InformationFromSigmas(double sigma_translation_m,
                                                                double sigma_rotation_rad);

}  // namespace mapfuse::vslam
