#include "mapfuse/vslam/evaluation.h"

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <random>
#include <string>
#include <tuple>

#include "mapfuse/core/error.h"

namespace mapfuse::vslam {
namespace {

constexpr double kNsPerS = 1e9;

std::vector<size_t> SortedOrder(const std::vector<StampedPose>& poses) {
  std::vector<size_t> order(poses.size());
  for (size_t i = 0; i < order.size(); ++i) order[i] = i;
  std::stable_sort(order.begin(), order.end(),
                   [&](size_t a, size_t b) { return poses[a].stamp_ns < poses[b].stamp_ns; });
  return order;
}

// The index into the sorted `stamps` nearest to t (the earlier one on a tie).
size_t ClosestIndex(const std::vector<double>& stamps, double t) {
  const auto it = std::lower_bound(stamps.begin(), stamps.end(), t);
  if (it == stamps.begin()) return 0;
  if (it == stamps.end()) return stamps.size() - 1;
  const auto after = static_cast<size_t>(it - stamps.begin());
  return (t - stamps[after - 1] <= stamps[after] - t) ? after - 1 : after;
}

double RotationAngle(const Eigen::Matrix3d& r) {
  return std::acos(std::clamp((r.trace() - 1.0) / 2.0, -1.0, 1.0));
}

bool Finite(const Eigen::Isometry3d& t) { return t.matrix().allFinite(); }

}  // namespace

std::vector<std::pair<size_t, size_t>> AssociateStamps(const std::vector<int64_t>& first,
                                                       const std::vector<int64_t>& second,
                                                       const AssociationOptions& options) {
  if (!(options.max_difference_s >= 0) || !std::isfinite(options.offset_s)) {
    core::ThrowInvalid("invalid_association", "max_difference_s must be >= 0 and offset_s finite");
  }
  // Candidates within the window, found through the second list sorted by stamp.
  std::vector<std::pair<double, size_t>> second_sorted;  // (stamp + offset, index)
  second_sorted.reserve(second.size());
  for (size_t j = 0; j < second.size(); ++j) {
    second_sorted.emplace_back(static_cast<double>(second[j]) / kNsPerS + options.offset_s, j);
  }
  std::sort(second_sorted.begin(), second_sorted.end());
  std::vector<std::tuple<double, int64_t, int64_t, size_t, size_t>> candidates;  // (diff, a, b, i, j)
  for (size_t i = 0; i < first.size(); ++i) {
    const double a = static_cast<double>(first[i]) / kNsPerS;
    auto it = std::lower_bound(second_sorted.begin(), second_sorted.end(),
                               std::make_pair(a - options.max_difference_s, size_t{0}));
    for (; it != second_sorted.end() && it->first < a + options.max_difference_s; ++it) {
      const double diff = std::abs(a - it->first);
      if (diff < options.max_difference_s) candidates.emplace_back(diff, first[i], second[it->second], i, it->second);
    }
  }
  std::sort(candidates.begin(), candidates.end());
  std::vector<bool> first_used(first.size(), false), second_used(second.size(), false);
  std::vector<std::pair<size_t, size_t>> matches;
  for (const auto& [diff, a, b, i, j] : candidates) {
    if (first_used[i] || second_used[j]) continue;
    first_used[i] = second_used[j] = true;
    matches.emplace_back(i, j);
  }
  std::sort(matches.begin(), matches.end(),
            [&](const auto& x, const auto& y) { return std::tie(first[x.first], x.first) < std::tie(first[y.first], y.first); });
  return matches;
}

ErrorSummary Summarize(std::vector<double> errors) {
  ErrorSummary s;
  s.count = errors.size();
  if (errors.empty()) return s;
  double sum = 0, sum_sq = 0;
  for (const double e : errors) {
    sum += e;
    sum_sq += e * e;
  }
  const auto n = static_cast<double>(errors.size());
  s.mean = sum / n;
  s.rmse = std::sqrt(sum_sq / n);
  double var = 0;
  for (const double e : errors) var += (e - s.mean) * (e - s.mean);
  s.std = std::sqrt(var / n);
  std::sort(errors.begin(), errors.end());
  s.min = errors.front();
  s.max = errors.back();
  const size_t mid = errors.size() / 2;
  s.median = errors.size() % 2 == 1 ? errors[mid] : (errors[mid - 1] + errors[mid]) / 2;
  return s;
}

AteResult ComputeAte(const std::vector<StampedPose>& reference, const std::vector<StampedPose>& estimate,
                     const AteOptions& options) {
  for (const auto* list : {&reference, &estimate}) {
    for (const StampedPose& p : *list) {
      if (!Finite(p.T_world_camera)) core::ThrowInvalid("invalid_trajectory", "a pose is not finite");
    }
  }
  std::vector<int64_t> ref_stamps, est_stamps;
  for (const StampedPose& p : reference) ref_stamps.push_back(p.stamp_ns);
  for (const StampedPose& p : estimate) est_stamps.push_back(p.stamp_ns);
  const auto matches = AssociateStamps(ref_stamps, est_stamps, options.association);
  const size_t needed = options.alignment == Alignment::kNone ? 1 : 3;
  if (matches.size() < needed) {
    core::ThrowInvalid("too_few_matches", std::to_string(matches.size()) +
                                              " poses associated by stamp (max difference " +
                                              std::to_string(options.association.max_difference_s) +
                                              " s); at least " + std::to_string(needed) + " are needed");
  }
  Eigen::Matrix3Xd ref(3, static_cast<Eigen::Index>(matches.size()));
  Eigen::Matrix3Xd est(3, static_cast<Eigen::Index>(matches.size()));
  for (size_t k = 0; k < matches.size(); ++k) {
    ref.col(static_cast<Eigen::Index>(k)) = reference[matches[k].first].T_world_camera.translation();
    est.col(static_cast<Eigen::Index>(k)) = estimate[matches[k].second].T_world_camera.translation();
  }
  AteResult result;
  result.reference_poses = reference.size();
  result.estimate_poses = estimate.size();
  if (options.alignment != Alignment::kNone) {
    // Umeyama without scale is Horn's closed-form absolute orientation, as evaluate_ate.py's align().
    const Eigen::Matrix4d t = Eigen::umeyama(est, ref, options.alignment == Alignment::kSimilarity);
    const Eigen::Matrix3d sr = t.block<3, 3>(0, 0);
    result.scale = std::cbrt(sr.determinant());
    result.T_reference_estimate.linear() = sr / result.scale;
    result.T_reference_estimate.translation() = t.block<3, 1>(0, 3);
  }
  std::vector<double> errors;
  errors.reserve(matches.size());
  for (Eigen::Index k = 0; k < est.cols(); ++k) {
    const Eigen::Vector3d aligned =
        result.scale * (result.T_reference_estimate.linear() * est.col(k)) + result.T_reference_estimate.translation();
    errors.push_back((aligned - ref.col(k)).norm());
  }
  result.translation_m = Summarize(std::move(errors));
  return result;
}

RpeResult ComputeRpe(const std::vector<StampedPose>& reference, const std::vector<StampedPose>& estimate,
                     const RpeOptions& options) {
  if (!(options.delta > 0) || !std::isfinite(options.delta) || !std::isfinite(options.offset_s)) {
    core::ThrowInvalid("invalid_rpe_options", "delta must be a positive number and offset_s finite");
  }
  for (const auto* list : {&reference, &estimate}) {
    for (const StampedPose& p : *list) {
      if (!Finite(p.T_world_camera)) core::ThrowInvalid("invalid_trajectory", "a pose is not finite");
    }
  }
  if (reference.size() < 2 || estimate.size() < 2) {
    core::ThrowInvalid("too_few_matches", "the RPE needs at least two poses in each trajectory");
  }
  const std::vector<size_t> ref_order = SortedOrder(reference);
  const std::vector<size_t> est_order = SortedOrder(estimate);
  std::vector<double> ref_t, est_t;
  for (const size_t i : ref_order) ref_t.push_back(static_cast<double>(reference[i].stamp_ns) / kNsPerS);
  for (const size_t i : est_order) est_t.push_back(static_cast<double>(estimate[i].stamp_ns) / kNsPerS);
  auto est_pose = [&](size_t k) -> const Eigen::Isometry3d& { return estimate[est_order[k]].T_world_camera; };
  auto ref_pose = [&](size_t k) -> const Eigen::Isometry3d& { return reference[ref_order[k]].T_world_camera; };
  const size_t n = est_order.size();

  // The index each estimate pose is placed at along the delta's unit.
  std::vector<double> index(n, 0.0);
  for (size_t k = 0; k < n; ++k) {
    switch (options.unit) {
      case DeltaUnit::kSeconds: index[k] = est_t[k]; break;
      case DeltaUnit::kFrames: index[k] = static_cast<double>(k); break;
      case DeltaUnit::kMetres:
        if (k > 0) index[k] = index[k - 1] + (est_pose(k).inverse() * est_pose(k - 1)).translation().norm();
        break;
      case DeltaUnit::kRadians:
        if (k > 0) index[k] = index[k - 1] + RotationAngle((est_pose(k).inverse() * est_pose(k - 1)).linear());
        break;
    }
  }

  std::vector<std::pair<size_t, size_t>> pairs;
  std::mt19937_64 rng(options.seed);
  if (options.fixed_delta) {
    for (size_t i = 0; i < n; ++i) {
      const size_t j = ClosestIndex(index, index[i] + options.delta);
      if (j != n - 1) pairs.emplace_back(i, j);
    }
    if (options.max_pairs != 0 && pairs.size() > options.max_pairs) {
      std::shuffle(pairs.begin(), pairs.end(), rng);
      pairs.resize(options.max_pairs);
      std::sort(pairs.begin(), pairs.end());
    }
  } else if (options.max_pairs == 0 || static_cast<double>(n) < std::sqrt(static_cast<double>(options.max_pairs))) {
    for (size_t i = 0; i < n; ++i) {
      for (size_t j = 0; j < n; ++j) pairs.emplace_back(i, j);
    }
  } else {
    std::uniform_int_distribution<size_t> pick(0, n - 1);
    for (size_t k = 0; k < options.max_pairs; ++k) {
      const size_t i = pick(rng);
      pairs.emplace_back(i, pick(rng));
    }
  }

  std::vector<double> gaps;
  for (size_t k = 1; k < ref_t.size(); ++k) gaps.push_back(ref_t[k] - ref_t[k - 1]);
  const double max_time_difference = 2 * Summarize(gaps).median;

  RpeResult result;
  std::vector<double> trans, rot;
  for (const auto& [i, j] : pairs) {
    const size_t g0 = ClosestIndex(ref_t, est_t[i] + options.offset_s);
    const size_t g1 = ClosestIndex(ref_t, est_t[j] + options.offset_s);
    if (std::abs(ref_t[g0] - (est_t[i] + options.offset_s)) > max_time_difference ||
        std::abs(ref_t[g1] - (est_t[j] + options.offset_s)) > max_time_difference) {
      ++result.pairs_skipped;
      continue;
    }
    // evaluate_rpe.py: ominus(ominus(est_j, est_i), ominus(ref_j, ref_i)), ominus(a, b) = a^-1 b.
    const Eigen::Isometry3d d_est = est_pose(j).inverse() * est_pose(i);
    const Eigen::Isometry3d d_ref = ref_pose(g1).inverse() * ref_pose(g0);
    const Eigen::Isometry3d error = d_est.inverse() * d_ref;
    trans.push_back(error.translation().norm());
    rot.push_back(RotationAngle(error.linear()));
  }
  if (trans.empty()) {
    core::ThrowInvalid("too_few_matches", "no pair of estimate poses " + std::to_string(options.delta) +
                                              " apart has reference poses near both stamps");
  }
  result.translation_m = Summarize(std::move(trans));
  result.rotation_rad = Summarize(std::move(rot));
  return result;
}

}  // namespace mapfuse::vslam
