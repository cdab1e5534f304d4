// Ceres implementation of the SE(3) pose graph of pose_graph.h. The residual follows Ceres'
// examples/slam/pose_graph_3d: position + Eigen quaternion per node, the quaternion on
// ceres::EigenQuaternionManifold, the error whitened by the upper Cholesky factor of the information.
#include "mapfuse/vslam/pose_graph.h"

#include <ceres/ceres.h>
#include <ceres/manifold.h>

#include <Eigen/Cholesky>
#include <algorithm>
#include <cmath>
#include <numeric>
#include <string>

#include "mapfuse/core/error.h"

namespace mapfuse::vslam {
namespace {

constexpr const char* kInvalidGraph = "invalid_pose_graph";
constexpr const char* kInvalidOptions = "invalid_pose_graph_options";
// Tolerance on |R^T R - I| for a rotation given as part of an Isometry3d: loose enough for poses
// chained from thousands of products, tight enough to catch a scaled or sheared matrix.
constexpr double kRotationTolerance = 1e-6;
// Relative tolerance on |A - A^T| for an information matrix to count as symmetric.
constexpr double kSymmetryTolerance = 1e-9;

using Matrix6d = Eigen::Matrix<double, 6, 6>;

// Ceres cost of one edge; see the file comment of pose_graph.h for the formula.
class RelativePoseError {
 public:
  RelativePoseError(const Eigen::Vector3d& p_from_to, const Eigen::Quaterniond& q_from_to,
                    const Matrix6d& sqrt_information)
      : p_from_to_(p_from_to), q_from_to_(q_from_to), sqrt_information_(sqrt_information) {}

  template <typename T>
  bool operator()(const T* p_map_from_ptr, const T* q_map_from_ptr, const T* p_map_to_ptr,
                  const T* q_map_to_ptr, T* residuals_ptr) const {
    Eigen::Map<const Eigen::Matrix<T, 3, 1>> p_map_from(p_map_from_ptr);
    Eigen::Map<const Eigen::Quaternion<T>> q_map_from(q_map_from_ptr);
    Eigen::Map<const Eigen::Matrix<T, 3, 1>> p_map_to(p_map_to_ptr);
    Eigen::Map<const Eigen::Quaternion<T>> q_map_to(q_map_to_ptr);

    const Eigen::Quaternion<T> q_from_map = q_map_from.conjugate();
    const Eigen::Quaternion<T> q_from_to_estimated = q_from_map * q_map_to;
    const Eigen::Matrix<T, 3, 1> p_from_to_estimated = q_from_map * (p_map_to - p_map_from);
    const Eigen::Quaternion<T> delta_q = q_from_to_.template cast<T>() * q_from_to_estimated.conjugate();

    Eigen::Map<Eigen::Matrix<T, 6, 1>> residuals(residuals_ptr);
    residuals.template head<3>() = p_from_to_estimated - p_from_to_.template cast<T>();
    residuals.template tail<3>() = T(2.0) * delta_q.vec();
    residuals.applyOnTheLeft(sqrt_information_.template cast<T>());
    return true;
  }

  static ceres::CostFunction* Create(const Eigen::Isometry3d& T_from_to, const Matrix6d& sqrt_information) {
    return new ceres::AutoDiffCostFunction<RelativePoseError, 6, 3, 4, 3, 4>(new RelativePoseError(
        T_from_to.translation(), Eigen::Quaterniond(T_from_to.linear()).normalized(), sqrt_information));
  }

  EIGEN_MAKE_ALIGNED_OPERATOR_NEW

 private:
  Eigen::Vector3d p_from_to_;
  Eigen::Quaterniond q_from_to_;
  Matrix6d sqrt_information_;
};

// True when the isometry is finite with an orthonormal, right-handed rotation.
bool IsValidPose(const Eigen::Isometry3d& T) {
  if (!T.matrix().allFinite()) return false;
  const Eigen::Matrix3d R = T.linear();
  if ((R.transpose() * R - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff() > kRotationTolerance) {
    return false;
  }
  return R.determinant() > 0.0;
}

// Upper-triangular U with U^T U = information; throws unless information is finite, symmetric and
// positive definite.
Matrix6d SqrtInformation(const Matrix6d& information, std::size_t edge_index) {
  const std::string where = "pose graph edge " + std::to_string(edge_index) + ": ";
  if (!information.allFinite()) core::ThrowInvalid(kInvalidGraph, where + "information is not finite");
  const double scale = std::max(1.0, information.cwiseAbs().maxCoeff());
  if ((information - information.transpose()).cwiseAbs().maxCoeff() > kSymmetryTolerance * scale) {
    core::ThrowInvalid(kInvalidGraph, where + "information is not symmetric");
  }
  const Eigen::LLT<Matrix6d> llt(0.5 * (information + information.transpose()));
  if (llt.info() != Eigen::Success) {
    core::ThrowInvalid(kInvalidGraph, where + "information is not positive definite");
  }
  const Matrix6d sqrt_information = llt.matrixU();
  if (!sqrt_information.allFinite() || (sqrt_information.diagonal().array() <= 0.0).any()) {
    core::ThrowInvalid(kInvalidGraph, where + "information is not positive definite");
  }
  return sqrt_information;
}

void CheckOptions(const PoseGraphOptions& options) {
  if (options.max_iterations < 0) core::ThrowInvalid(kInvalidOptions, "max_iterations must be >= 0");
  if (!std::isfinite(options.max_time_s) || options.max_time_s <= 0.0) {
    core::ThrowInvalid(kInvalidOptions, "max_time_s must be finite and > 0");
  }
  if (!std::isfinite(options.robust_loss_scale) || options.robust_loss_scale <= 0.0) {
    core::ThrowInvalid(kInvalidOptions, "robust_loss_scale must be finite and > 0");
  }
  if (options.threads < 1) core::ThrowInvalid(kInvalidOptions, "threads must be >= 1");
}

// Union-find over node indices, to anchor each connected component.
class Components {
 public:
  explicit Components(std::size_t size) : parent_(size) { std::iota(parent_.begin(), parent_.end(), 0); }

  std::size_t Find(std::size_t node) {
    while (parent_[node] != node) {
      parent_[node] = parent_[parent_[node]];
      node = parent_[node];
    }
    return node;
  }

  // Keeps the lower index as root so that a component's root is its lowest-index node.
  void Join(std::size_t a, std::size_t b) {
    a = Find(a);
    b = Find(b);
    if (a == b) return;
    if (b < a) std::swap(a, b);
    parent_[b] = a;
  }

 private:
  std::vector<std::size_t> parent_;
};

}  // namespace

PoseGraphResult OptimizePoseGraph(const std::vector<Eigen::Isometry3d>& T_map_node_initial,
                                  const std::vector<PoseGraphEdge>& edges,
                                  const std::vector<std::size_t>& fixed_nodes,
                                  const PoseGraphOptions& options) {
  // Check everything before touching Ceres: its own checks abort the process.
  CheckOptions(options);
  const std::size_t num_nodes = T_map_node_initial.size();
  for (std::size_t i = 0; i < num_nodes; ++i) {
    if (!IsValidPose(T_map_node_initial[i])) {
      core::ThrowInvalid(kInvalidGraph, "pose graph node " + std::to_string(i) +
                                            ": pose is not finite or its rotation is not orthonormal");
    }
  }
  std::vector<Matrix6d> sqrt_information(edges.size());
  for (std::size_t e = 0; e < edges.size(); ++e) {
    const PoseGraphEdge& edge = edges[e];
    const std::string where = "pose graph edge " + std::to_string(e) + ": ";
    if (edge.from >= num_nodes || edge.to >= num_nodes) {
      core::ThrowInvalid(kInvalidGraph,
                         where + "node index out of range (" + std::to_string(num_nodes) + " nodes)");
    }
    if (edge.from == edge.to) core::ThrowInvalid(kInvalidGraph, where + "joins a node to itself");
    if (!IsValidPose(edge.T_from_to)) {
      core::ThrowInvalid(kInvalidGraph, where + "T_from_to is not finite or its rotation is not orthonormal");
    }
    sqrt_information[e] = SqrtInformation(edge.information, e);
  }
  std::vector<bool> is_fixed(num_nodes, false);
  for (const std::size_t node : fixed_nodes) {
    if (node >= num_nodes) {
      core::ThrowInvalid(kInvalidGraph, "fixed node " + std::to_string(node) + " out of range (" +
                                            std::to_string(num_nodes) + " nodes)");
    }
    is_fixed[node] = true;
  }

  PoseGraphResult result;
  result.T_map_node = T_map_node_initial;
  if (edges.empty()) {
    result.converged = true;
    result.message = "no edges: nothing to optimise";
    return result;
  }

  // Gauge: a component without a fixed node keeps its lowest-index node (its union-find root).
  Components components(num_nodes);
  std::vector<bool> in_graph(num_nodes, false);
  for (const PoseGraphEdge& edge : edges) {
    components.Join(edge.from, edge.to);
    in_graph[edge.from] = in_graph[edge.to] = true;
  }
  std::vector<bool> component_anchored(num_nodes, false);
  for (std::size_t i = 0; i < num_nodes; ++i) {
    if (in_graph[i] && is_fixed[i]) component_anchored[components.Find(i)] = true;
  }
  for (std::size_t i = 0; i < num_nodes; ++i) {
    if (in_graph[i] && !component_anchored[components.Find(i)]) {
      is_fixed[i] = true;  // i is the first, so lowest-index, node met in its component
      component_anchored[components.Find(i)] = true;
    }
  }

  // Parameters: 3 position and 4 quaternion (x, y, z, w as Eigen stores them) doubles per node. The
  // vectors are sized once so the block pointers handed to Ceres stay valid.
  std::vector<double> positions(3 * num_nodes);
  std::vector<double> quaternions(4 * num_nodes);
  for (std::size_t i = 0; i < num_nodes; ++i) {
    Eigen::Map<Eigen::Vector3d> p_map_node(&positions[3 * i]);
    Eigen::Map<Eigen::Quaterniond> q_map_node(&quaternions[4 * i]);
    p_map_node = T_map_node_initial[i].translation();
    q_map_node = Eigen::Quaterniond(T_map_node_initial[i].linear()).normalized();
  }

  // The problem owns cost functions, the loss and the manifold, and deletes each shared one once.
  ceres::Problem problem;
  ceres::LossFunction* loss = options.robust_loss ? new ceres::HuberLoss(options.robust_loss_scale) : nullptr;
  ceres::Manifold* quaternion_manifold = new ceres::EigenQuaternionManifold;
  for (std::size_t e = 0; e < edges.size(); ++e) {
    const PoseGraphEdge& edge = edges[e];
    problem.AddResidualBlock(RelativePoseError::Create(edge.T_from_to, sqrt_information[e]), loss,
                             &positions[3 * edge.from], &quaternions[4 * edge.from], &positions[3 * edge.to],
                             &quaternions[4 * edge.to]);
  }
  for (std::size_t i = 0; i < num_nodes; ++i) {
    if (!in_graph[i]) continue;
    problem.SetManifold(&quaternions[4 * i], quaternion_manifold);
    if (is_fixed[i]) {
      problem.SetParameterBlockConstant(&positions[3 * i]);
      problem.SetParameterBlockConstant(&quaternions[4 * i]);
    }
  }

  ceres::Solver::Options solver_options;
  solver_options.linear_solver_type = ceres::SPARSE_NORMAL_CHOLESKY;
  solver_options.max_num_iterations = options.max_iterations;
  solver_options.max_solver_time_in_seconds = options.max_time_s;
  solver_options.num_threads = options.threads;
  solver_options.logging_type = ceres::SILENT;
  solver_options.minimizer_progress_to_stdout = false;
  ceres::Solver::Summary summary;
  ceres::Solve(solver_options, &problem, &summary);

  result.converged = summary.termination_type == ceres::CONVERGENCE;
  result.iterations = summary.iterations.empty() ? 0 : summary.iterations.back().iteration;
  result.initial_cost = summary.initial_cost;
  result.final_cost = summary.final_cost;
  result.solve_time_s = summary.total_time_in_seconds;
  result.message = summary.message;
  if (summary.termination_type == ceres::FAILURE) return result;  // keep the input poses

  for (std::size_t i = 0; i < num_nodes; ++i) {
    if (!in_graph[i] || is_fixed[i]) continue;
    Eigen::Isometry3d T_map_node = Eigen::Isometry3d::Identity();
    T_map_node.linear() =
        Eigen::Map<const Eigen::Quaterniond>(&quaternions[4 * i]).normalized().toRotationMatrix();
    T_map_node.translation() = Eigen::Map<const Eigen::Vector3d>(&positions[3 * i]);
    result.T_map_node[i] = T_map_node;
  }
  return result;
}

Eigen::Matrix<double, 6, 6> InformationFromSigmas(double sigma_translation_m, double sigma_rotation_rad) {
  if (!std::isfinite(sigma_translation_m) || sigma_translation_m <= 0.0 ||
      !std::isfinite(sigma_rotation_rad) || sigma_rotation_rad <= 0.0) {
    core::ThrowInvalid(kInvalidGraph, "sigma_translation_m and sigma_rotation_rad must be finite and > 0");
  }
  Matrix6d information = Matrix6d::Zero();
  information.diagonal().head<3>().setConstant(1.0 / (sigma_translation_m * sigma_translation_m));
  information.diagonal().tail<3>().setConstant(1.0 / (sigma_rotation_rad * sigma_rotation_rad));
  return information;
}

}  // namespace mapfuse::vslam
