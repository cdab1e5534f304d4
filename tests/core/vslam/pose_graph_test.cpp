// Tests of the Ceres SE(3) pose graph (core/vslam/pose_graph.h) on synthetic square loops whose truth
// is known: drift correction by a loop closure, exactness, robustness to a wrong loop edge, gauge and
// limits; malformed input in its own section at the end.
#include "mapfuse/vslam/pose_graph.h"

#include <gtest/gtest.h>

#include <cmath>
#include <cstddef>
#include <functional>
#include <iostream>
#include <limits>
#include <random>
#include <string>
#include <vector>

#include "mapfuse/core/error.h"

namespace mapfuse::vslam {
namespace {

using Matrix6d = Eigen::Matrix<double, 6, 6>;

constexpr double kPi = 3.14159265358979323846;

// The loop of the small tests: 40 keyframes around a 5 m square, one every 0.5 m.
constexpr std::size_t kLoopNodes = 40;
constexpr double kLoopSide_m = 5.0;
// Odometry drift: a steady yaw bias and scale error plus bounded noise, as a visual odometry has.
constexpr double kYawBias_rad = 0.01;
constexpr double kScaleError = 0.005;
constexpr double kNoiseTranslation_m = 0.005;
constexpr double kNoiseRotation_rad = 0.002;
constexpr unsigned kSeed = 13;
// Standard deviations the edges are weighted with.
constexpr double kOdometrySigma_m = 0.02;
constexpr double kOdometrySigma_rad = 0.01;
constexpr double kLoopSigma_m = 0.05;
constexpr double kLoopSigma_rad = 0.02;

struct Graph {
  std::vector<Eigen::Isometry3d> T_map_node_truth;
  std::vector<Eigen::Isometry3d> T_map_node_initial;  // odometry chained from the true first pose
  std::vector<PoseGraphEdge> edges;
};

Eigen::Isometry3d Pose(const Eigen::Vector3d& t, double yaw_rad, double pitch_rad = 0.0,
                       double roll_rad = 0.0) {
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.linear() = (Eigen::AngleAxisd(yaw_rad, Eigen::Vector3d::UnitZ()) *
                Eigen::AngleAxisd(pitch_rad, Eigen::Vector3d::UnitY()) *
                Eigen::AngleAxisd(roll_rad, Eigen::Vector3d::UnitX()))
                   .toRotationMatrix();
  T.translation() = t;
  return T;
}

// Keyframes walking counter-clockwise round a square, `laps` times, with a gentle height wave so the
// problem is not planar.
std::vector<Eigen::Isometry3d> SquareLoop(std::size_t nodes_per_lap, double side_m, std::size_t laps = 1) {
  const std::size_t per_side = nodes_per_lap / 4;
  const double step_m = side_m / static_cast<double>(per_side);
  std::vector<Eigen::Isometry3d> poses;
  for (std::size_t i = 0; i < nodes_per_lap * laps; ++i) {
    const std::size_t k = i % nodes_per_lap;
    const std::size_t side = k / per_side;
    const double along_m = step_m * static_cast<double>(k % per_side);
    const double yaw_rad = 0.5 * kPi * static_cast<double>(side);
    const Eigen::Vector3d corners[4] = {{0, 0, 0}, {side_m, 0, 0}, {side_m, side_m, 0}, {0, side_m, 0}};
    Eigen::Vector3d t = corners[side] + along_m * Eigen::Vector3d(std::cos(yaw_rad), std::sin(yaw_rad), 0.0);
    t.z() = 0.2 * std::sin(2.0 * kPi * static_cast<double>(k) / static_cast<double>(nodes_per_lap));
    poses.push_back(Pose(t, yaw_rad, 0.02 * std::sin(0.3 * static_cast<double>(i))));
  }
  return poses;
}

Eigen::Isometry3d Relative(const Eigen::Isometry3d& T_map_a, const Eigen::Isometry3d& T_map_b) {
  return T_map_a.inverse() * T_map_b;
}

// Odometry edges i -> i+1 with drift, initial poses chained from them, and one exact-ish loop edge
// from the last node back to node 0 when `close_loop`.
Graph DriftingLoop(std::size_t nodes_per_lap, double side_m, std::size_t laps, bool close_loop) {
  Graph graph;
  graph.T_map_node_truth = SquareLoop(nodes_per_lap, side_m, laps);
  std::mt19937 rng(kSeed);
  std::uniform_real_distribution<double> unit(-1.0, 1.0);
  const Matrix6d odometry_information = InformationFromSigmas(kOdometrySigma_m, kOdometrySigma_rad);
  graph.T_map_node_initial.push_back(graph.T_map_node_truth.front());
  for (std::size_t i = 0; i + 1 < graph.T_map_node_truth.size(); ++i) {
    Eigen::Isometry3d T_from_to = Relative(graph.T_map_node_truth[i], graph.T_map_node_truth[i + 1]);
    T_from_to.translation() *= 1.0 + kScaleError;
    T_from_to.translation() += kNoiseTranslation_m * Eigen::Vector3d(unit(rng), unit(rng), unit(rng));
    T_from_to = T_from_to * Pose(Eigen::Vector3d::Zero(), kYawBias_rad + kNoiseRotation_rad * unit(rng),
                                 kNoiseRotation_rad * unit(rng), kNoiseRotation_rad * unit(rng));
    graph.edges.push_back({i, i + 1, T_from_to, odometry_information});
    graph.T_map_node_initial.push_back(graph.T_map_node_initial.back() * T_from_to);
  }
  if (close_loop) {
    const std::size_t last = graph.T_map_node_truth.size() - 1;
    graph.edges.push_back({last, 0, Relative(graph.T_map_node_truth[last], graph.T_map_node_truth[0]),
                           InformationFromSigmas(kLoopSigma_m, kLoopSigma_rad)});
  }
  return graph;
}

double MeanTranslationError_m(const std::vector<Eigen::Isometry3d>& T_map_node,
                              const std::vector<Eigen::Isometry3d>& T_map_node_truth) {
  double sum_m = 0.0;
  for (std::size_t i = 0; i < T_map_node.size(); ++i) {
    sum_m += (T_map_node[i].translation() - T_map_node_truth[i].translation()).norm();
  }
  return sum_m / static_cast<double>(T_map_node.size());
}

double MaxPoseDifference(const std::vector<Eigen::Isometry3d>& a, const std::vector<Eigen::Isometry3d>& b) {
  double max_difference = 0.0;
  for (std::size_t i = 0; i < a.size(); ++i) {
    max_difference = std::max(max_difference, (a[i].matrix() - b[i].matrix()).cwiseAbs().maxCoeff());
  }
  return max_difference;
}

bool BitIdentical(const Eigen::Isometry3d& a, const Eigen::Isometry3d& b) {
  return (a.matrix().array() == b.matrix().array()).all();
}

TEST(PoseGraphTest, LoopClosureReducesDriftFiveFold) {
  constexpr double kMinImprovement = 5.0;  // measured: 8.4x (0.57 m -> 0.07 m)
  const Graph graph = DriftingLoop(kLoopNodes, kLoopSide_m, 1, /*close_loop=*/true);

  const PoseGraphResult result = OptimizePoseGraph(graph.T_map_node_initial, graph.edges, {0});

  ASSERT_EQ(result.T_map_node.size(), kLoopNodes);
  EXPECT_TRUE(result.converged) << result.message;
  EXPECT_LT(result.final_cost, result.initial_cost);
  const double before_m = MeanTranslationError_m(graph.T_map_node_initial, graph.T_map_node_truth);
  const double after_m = MeanTranslationError_m(result.T_map_node, graph.T_map_node_truth);
  EXPECT_GT(before_m, 0.3);  // the drift is real
  EXPECT_LT(after_m * kMinImprovement, before_m) << "before " << before_m << " m, after " << after_m << " m";
}

TEST(PoseGraphTest, ExactEdgesKeepPosesInPlace) {
  constexpr double kTolerance = 1e-9;
  const std::vector<Eigen::Isometry3d> truth = SquareLoop(kLoopNodes, kLoopSide_m);
  std::vector<PoseGraphEdge> edges;
  for (std::size_t i = 0; i < kLoopNodes; ++i) {
    const std::size_t next = (i + 1) % kLoopNodes;
    edges.push_back({i, next, Relative(truth[i], truth[next]), InformationFromSigmas(0.01, 0.01)});
  }

  const PoseGraphResult result = OptimizePoseGraph(truth, edges, {0});

  EXPECT_TRUE(result.converged) << result.message;
  EXPECT_LT(result.initial_cost, 1e-20);
  EXPECT_LT(MaxPoseDifference(result.T_map_node, truth), kTolerance);
}

TEST(PoseGraphTest, RobustLossLimitsWrongLoopEdge) {
  // A perceptual-aliasing loop edge: the corners at nodes 10 and 30, 7 m apart, claimed to be one place.
  constexpr std::size_t kAliasFrom = 10;
  constexpr std::size_t kAliasTo = 30;
  constexpr double kMinReduction = 10.0;     // measured: 20x (1.79 m plain, 0.09 m robust)
  constexpr double kMaxExtraError_m = 0.05;  // measured: 0.02 m over the solve without the wrong edge
  const Graph clean = DriftingLoop(kLoopNodes, kLoopSide_m, 1, /*close_loop=*/true);
  Graph graph = clean;
  graph.edges.push_back({kAliasFrom, kAliasTo, Eigen::Isometry3d::Identity(),
                         InformationFromSigmas(kLoopSigma_m, kLoopSigma_rad)});
  PoseGraphOptions plain;
  plain.robust_loss = false;
  PoseGraphOptions robust;
  robust.robust_loss = true;

  const PoseGraphResult clean_result = OptimizePoseGraph(clean.T_map_node_initial, clean.edges, {0}, robust);
  const PoseGraphResult plain_result = OptimizePoseGraph(graph.T_map_node_initial, graph.edges, {0}, plain);
  const PoseGraphResult robust_result = OptimizePoseGraph(graph.T_map_node_initial, graph.edges, {0}, robust);

  const double clean_error_m = MeanTranslationError_m(clean_result.T_map_node, graph.T_map_node_truth);
  const double plain_error_m = MeanTranslationError_m(plain_result.T_map_node, graph.T_map_node_truth);
  const double robust_error_m = MeanTranslationError_m(robust_result.T_map_node, graph.T_map_node_truth);
  EXPECT_GT(plain_error_m, 1.0);  // least squares folds the loop
  EXPECT_LT(robust_error_m * kMinReduction, plain_error_m)
      << "plain " << plain_error_m << " m, robust " << robust_error_m << " m";
  EXPECT_LT(robust_error_m, clean_error_m + kMaxExtraError_m)
      << "clean " << clean_error_m << " m, robust " << robust_error_m << " m";
}

TEST(PoseGraphTest, RobustLossStillClosesACorrectLoop) {
  // With the default threshold the loop edge and the odometry edges stay quadratic at the optimum, so
  // a correct loop closes as with least squares (measured: 1.6e-4 m apart). A threshold of 1 fails
  // this: it caps the loop edge, which leaves 0.18 m of mean error against 0.07 m.
  constexpr double kTolerance_m = 1e-3;
  const Graph graph = DriftingLoop(kLoopNodes, kLoopSide_m, 1, /*close_loop=*/true);
  PoseGraphOptions plain;
  plain.robust_loss = false;

  const PoseGraphResult plain_result = OptimizePoseGraph(graph.T_map_node_initial, graph.edges, {0}, plain);
  const PoseGraphResult robust_result = OptimizePoseGraph(graph.T_map_node_initial, graph.edges, {0});

  EXPECT_NEAR(MeanTranslationError_m(robust_result.T_map_node, graph.T_map_node_truth),
              MeanTranslationError_m(plain_result.T_map_node, graph.T_map_node_truth), kTolerance_m);
}

TEST(PoseGraphTest, InformationOrderIsTranslationThenRotation) {
  // Two edges 0 -> 1 disagree; each is sure of one block only, so the result takes the translation
  // of the first and the rotation of the second.
  constexpr double kSure = 1e6;
  constexpr double kUnsure = 1e-6;
  const Eigen::Isometry3d T_translation_sure = Pose({1.0, 0.0, 0.0}, 0.0);
  const Eigen::Isometry3d T_rotation_sure = Pose({0.0, 2.0, 0.0}, 0.3, 0.1, -0.2);
  Matrix6d translation_information = Matrix6d::Zero();
  translation_information.diagonal() << kSure, kSure, kSure, kUnsure, kUnsure, kUnsure;
  Matrix6d rotation_information = Matrix6d::Zero();
  rotation_information.diagonal() << kUnsure, kUnsure, kUnsure, kSure, kSure, kSure;
  const std::vector<Eigen::Isometry3d> initial(2, Eigen::Isometry3d::Identity());
  const std::vector<PoseGraphEdge> edges = {{0, 1, T_translation_sure, translation_information},
                                            {0, 1, T_rotation_sure, rotation_information}};
  PoseGraphOptions options;
  options.robust_loss = false;

  const PoseGraphResult result = OptimizePoseGraph(initial, edges, {0}, options);

  EXPECT_TRUE(result.converged) << result.message;
  EXPECT_LT((result.T_map_node[1].translation() - T_translation_sure.translation()).norm(), 1e-6);
  EXPECT_LT(Eigen::AngleAxisd(result.T_map_node[1].linear().transpose() * T_rotation_sure.linear()).angle(),
            1e-6);
}

TEST(PoseGraphTest, FixedNodesStayExactlyFixed) {
  constexpr std::size_t kSecondFixed = 20;
  const Graph graph = DriftingLoop(kLoopNodes, kLoopSide_m, 1, /*close_loop=*/true);

  const PoseGraphResult result = OptimizePoseGraph(graph.T_map_node_initial, graph.edges, {0, kSecondFixed});

  EXPECT_TRUE(BitIdentical(result.T_map_node[0], graph.T_map_node_initial[0]));
  EXPECT_TRUE(BitIdentical(result.T_map_node[kSecondFixed], graph.T_map_node_initial[kSecondFixed]));
  // Nodes 1-19 agree exactly with their odometry between the two fixed nodes, so they stay too (they
  // would follow node 20 if the solver let it move); the far side absorbs the loop correction.
  const std::vector<Eigen::Isometry3d> between_initial(graph.T_map_node_initial.begin() + 1,
                                                       graph.T_map_node_initial.begin() + kSecondFixed);
  const std::vector<Eigen::Isometry3d> between_result(result.T_map_node.begin() + 1,
                                                      result.T_map_node.begin() + kSecondFixed);
  EXPECT_LT(MaxPoseDifference(between_result, between_initial), 1e-9);
  constexpr std::size_t kFarSide = 30;
  EXPECT_GT(
      (result.T_map_node[kFarSide].translation() - graph.T_map_node_initial[kFarSide].translation()).norm(),
      0.1);
}

TEST(PoseGraphTest, EmptyFixedSetFixesNodeZero) {
  const Graph graph = DriftingLoop(kLoopNodes, kLoopSide_m, 1, /*close_loop=*/true);

  const PoseGraphResult result = OptimizePoseGraph(graph.T_map_node_initial, graph.edges, {});

  EXPECT_TRUE(BitIdentical(result.T_map_node[0], graph.T_map_node_initial[0]));
  EXPECT_LT(MeanTranslationError_m(result.T_map_node, graph.T_map_node_truth) * 5.0,
            MeanTranslationError_m(graph.T_map_node_initial, graph.T_map_node_truth));
}

TEST(PoseGraphTest, UnanchoredComponentKeepsItsLowestNode) {
  // Nodes 0-1 and 2-3-4 form two components; only node 0 is fixed, so node 2 anchors the second.
  const std::vector<Eigen::Isometry3d> initial = {Pose({0, 0, 0}, 0.0), Pose({1, 0, 0}, 0.0),
                                                  Pose({5, 5, 0}, 1.0), Pose({6, 5, 0}, 1.0),
                                                  Pose({7, 5, 0}, 1.0)};
  const Eigen::Isometry3d T_step = Pose({0.9, 0.1, 0.0}, 0.05);
  const std::vector<PoseGraphEdge> edges = {{0, 1, T_step}, {2, 3, T_step}, {3, 4, T_step}};

  const PoseGraphResult result = OptimizePoseGraph(initial, edges, {0});

  EXPECT_TRUE(result.converged) << result.message;
  EXPECT_TRUE(BitIdentical(result.T_map_node[2], initial[2]));
  EXPECT_LT((result.T_map_node[4].matrix() - (initial[2] * T_step * T_step).matrix()).cwiseAbs().maxCoeff(),
            1e-8);
}

TEST(PoseGraphTest, NodesWithoutEdgesAreReturnedUnchanged) {
  const std::vector<Eigen::Isometry3d> initial = {Pose({0, 0, 0}, 0.0), Pose({1, 0, 0}, 0.0),
                                                  Pose({3, 1, 2}, 0.7, 0.1, 0.2)};

  const PoseGraphResult no_edges = OptimizePoseGraph(initial, {}, {});
  const PoseGraphResult one_edge = OptimizePoseGraph(initial, {{0, 1, Pose({1.5, 0, 0}, 0.1)}}, {0});
  const PoseGraphResult empty = OptimizePoseGraph({}, {}, {});

  EXPECT_TRUE(no_edges.converged);
  EXPECT_EQ(no_edges.iterations, 0);
  for (std::size_t i = 0; i < initial.size(); ++i)
    EXPECT_TRUE(BitIdentical(no_edges.T_map_node[i], initial[i]));
  EXPECT_TRUE(BitIdentical(one_edge.T_map_node[2], initial[2]));
  EXPECT_NEAR(one_edge.T_map_node[1].translation().x(), 1.5, 1e-6);
  EXPECT_TRUE(empty.converged);
  EXPECT_TRUE(empty.T_map_node.empty());
}

TEST(PoseGraphTest, IterationLimitStopsWithoutConvergence) {
  constexpr std::size_t kLaps = 5;
  constexpr std::size_t kNodesPerLap = 100;
  const Graph graph = DriftingLoop(kNodesPerLap, 10.0, kLaps, /*close_loop=*/true);
  PoseGraphOptions options;
  options.max_iterations = 1;

  const PoseGraphResult result = OptimizePoseGraph(graph.T_map_node_initial, graph.edges, {0}, options);

  EXPECT_FALSE(result.converged);
  EXPECT_EQ(result.iterations, 1);
  EXPECT_FALSE(result.message.empty());
  EXPECT_LE(result.final_cost, result.initial_cost);
}

TEST(PoseGraphTest, TimeLimitStopsWithoutConvergence) {
  constexpr double kTinyBudget_s = 1e-9;
  const Graph graph = DriftingLoop(100, 10.0, 5, /*close_loop=*/true);
  PoseGraphOptions options;
  options.max_time_s = kTinyBudget_s;

  const PoseGraphResult result = OptimizePoseGraph(graph.T_map_node_initial, graph.edges, {0}, options);

  EXPECT_FALSE(result.converged);
  EXPECT_LE(result.iterations, 1);
  EXPECT_FALSE(result.message.empty());
}

TEST(PoseGraphTest, SingleThreadedSolveIsDeterministic) {
  const Graph graph = DriftingLoop(kLoopNodes, kLoopSide_m, 2, /*close_loop=*/true);

  const PoseGraphResult first = OptimizePoseGraph(graph.T_map_node_initial, graph.edges, {0});
  const PoseGraphResult second = OptimizePoseGraph(graph.T_map_node_initial, graph.edges, {0});

  ASSERT_EQ(first.T_map_node.size(), second.T_map_node.size());
  for (std::size_t i = 0; i < first.T_map_node.size(); ++i) {
    EXPECT_TRUE(BitIdentical(first.T_map_node[i], second.T_map_node[i])) << "node " << i;
  }
  EXPECT_EQ(first.iterations, second.iterations);
  EXPECT_EQ(first.final_cost, second.final_cost);
}

// Measures (does not assert) the solve time of a keyframe graph of the size a long session reaches:
// 500 nodes on five laps of a 10 m square, 499 odometry edges and 100 loop edges between laps.
TEST(PoseGraphTest, FiveHundredNodeGraphIsCorrected) {
  constexpr std::size_t kNodesPerLap = 100;
  constexpr std::size_t kLaps = 5;
  constexpr std::size_t kLoopEvery = 4;
  Graph graph = DriftingLoop(kNodesPerLap, 10.0, kLaps, /*close_loop=*/false);
  for (std::size_t i = kNodesPerLap; i < graph.T_map_node_truth.size(); i += kLoopEvery) {
    const std::size_t j = i - kNodesPerLap;
    graph.edges.push_back({i, j, Relative(graph.T_map_node_truth[i], graph.T_map_node_truth[j]),
                           InformationFromSigmas(kLoopSigma_m, kLoopSigma_rad)});
  }
  ASSERT_EQ(graph.edges.size(), 599U);

  const PoseGraphResult result = OptimizePoseGraph(graph.T_map_node_initial, graph.edges, {0});

  EXPECT_TRUE(result.converged) << result.message;
  const double before_m = MeanTranslationError_m(graph.T_map_node_initial, graph.T_map_node_truth);
  const double after_m = MeanTranslationError_m(result.T_map_node, graph.T_map_node_truth);
  EXPECT_LT(after_m * 5.0, before_m) << "before " << before_m << " m, after " << after_m << " m";
  RecordProperty("solve_time_s", std::to_string(result.solve_time_s));
  std::cout << "[ figures  ] 500 nodes / " << graph.edges.size() << " edges: " << result.iterations
            << " iterations, " << result.solve_time_s << " s, mean error " << before_m << " -> " << after_m
            << " m\n";
}

TEST(PoseGraphTest, InformationFromSigmasIsDiagonalInverseVariance) {
  const Matrix6d information = InformationFromSigmas(0.1, 0.02);

  Matrix6d expected = Matrix6d::Zero();
  expected.diagonal() << 100.0, 100.0, 100.0, 2500.0, 2500.0, 2500.0;
  EXPECT_LT((information - expected).cwiseAbs().maxCoeff(), 1e-9);
}

// --- Malformed input -------------------------------------------------------------------------------

void ExpectInvalid(const std::function<void()>& call, const std::string& reason) {
  try {
    call();
    ADD_FAILURE() << "expected core::Error " << reason;
  } catch (const core::Error& error) {
    EXPECT_EQ(error.code(), core::ErrorCode::kInvalidArgument);
    EXPECT_EQ(error.reason(), reason) << error.what();
  }
}

constexpr const char* kInvalidGraph = "invalid_pose_graph";
constexpr const char* kInvalidOptions = "invalid_pose_graph_options";
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

std::vector<Eigen::Isometry3d> TwoNodes() { return {Pose({0, 0, 0}, 0.0), Pose({1, 0, 0}, 0.0)}; }

TEST(PoseGraphInvalidInputTest, EdgeIndexOutOfRange) {
  ExpectInvalid(
      [] {
        (void)OptimizePoseGraph(TwoNodes(), {{0, 2, Pose({1, 0, 0}, 0.0)}}, {0});
      },
      kInvalidGraph);
  ExpectInvalid([] { (void)OptimizePoseGraph({}, {{0, 1, Pose({1, 0, 0}, 0.0)}}, {}); }, kInvalidGraph);
}

TEST(PoseGraphInvalidInputTest, EdgeFromANodeToItself) {
  ExpectInvalid(
      [] {
        (void)OptimizePoseGraph(TwoNodes(), {{1, 1, Pose({1, 0, 0}, 0.0)}}, {0});
      },
      kInvalidGraph);
}

TEST(PoseGraphInvalidInputTest, FixedNodeOutOfRange) {
  ExpectInvalid(
      [] {
        (void)OptimizePoseGraph(TwoNodes(), {{0, 1, Pose({1, 0, 0}, 0.0)}}, {2});
      },
      kInvalidGraph);
}

TEST(PoseGraphInvalidInputTest, NonFinitePose) {
  std::vector<Eigen::Isometry3d> nodes = TwoNodes();
  nodes[1].translation().y() = kNaN;
  ExpectInvalid([&] { (void)OptimizePoseGraph(nodes, {{0, 1, Pose({1, 0, 0}, 0.0)}}, {0}); }, kInvalidGraph);
  Eigen::Isometry3d T_bad = Pose({1, 0, 0}, 0.0);
  T_bad.linear()(0, 1) = std::numeric_limits<double>::infinity();
  ExpectInvalid([&] { (void)OptimizePoseGraph(TwoNodes(), {{0, 1, T_bad}}, {0}); }, kInvalidGraph);
}

TEST(PoseGraphInvalidInputTest, RotationNotOrthonormal) {
  std::vector<Eigen::Isometry3d> scaled = TwoNodes();
  scaled[1].linear() *= 1.1;
  ExpectInvalid([&] { (void)OptimizePoseGraph(scaled, {{0, 1, Pose({1, 0, 0}, 0.0)}}, {0}); }, kInvalidGraph);
  Eigen::Isometry3d T_reflection = Eigen::Isometry3d::Identity();
  T_reflection.linear().diagonal() << 1.0, 1.0, -1.0;
  ExpectInvalid([&] { (void)OptimizePoseGraph(TwoNodes(), {{0, 1, T_reflection}}, {0}); }, kInvalidGraph);
}

TEST(PoseGraphInvalidInputTest, BadInformation) {
  Matrix6d non_finite = Matrix6d::Identity();
  non_finite(3, 3) = kNaN;
  Matrix6d asymmetric = Matrix6d::Identity();
  asymmetric(0, 5) = 0.5;
  Matrix6d singular = Matrix6d::Identity();
  singular(4, 4) = 0.0;
  Matrix6d indefinite = Matrix6d::Identity();
  indefinite(2, 2) = -1.0;
  for (const Matrix6d& information : {non_finite, asymmetric, singular, indefinite}) {
    ExpectInvalid(
        [&] {
          (void)OptimizePoseGraph(TwoNodes(), {{0, 1, Pose({1, 0, 0}, 0.0), information}}, {0});
        },
        kInvalidGraph);
  }
}

TEST(PoseGraphInvalidInputTest, BadOptions) {
  const std::vector<PoseGraphEdge> edges = {{0, 1, Pose({1, 0, 0}, 0.0)}};
  PoseGraphOptions negative_iterations;
  negative_iterations.max_iterations = -1;
  PoseGraphOptions zero_time;
  zero_time.max_time_s = 0.0;
  PoseGraphOptions nan_time;
  nan_time.max_time_s = kNaN;
  PoseGraphOptions zero_scale;
  zero_scale.robust_loss_scale = 0.0;
  PoseGraphOptions no_threads;
  no_threads.threads = 0;
  for (const PoseGraphOptions& options : {negative_iterations, zero_time, nan_time, zero_scale, no_threads}) {
    ExpectInvalid([&] { (void)OptimizePoseGraph(TwoNodes(), edges, {0}, options); }, kInvalidOptions);
  }
}

TEST(PoseGraphInvalidInputTest, BadSigmas) {
  ExpectInvalid([] { (void)InformationFromSigmas(0.0, 0.01); }, kInvalidGraph);
  ExpectInvalid([] { (void)InformationFromSigmas(0.01, -1.0); }, kInvalidGraph);
  ExpectInvalid([] { (void)InformationFromSigmas(kNaN, 0.01); }, kInvalidGraph);
}

}  // namespace
}  // namespace mapfuse::vslam
