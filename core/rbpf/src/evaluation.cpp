#include "mapfuse/rbpf/evaluation.h"

#include <algorithm>
#include <cmath>
#include <random>
#include <string>

#include "mapfuse/core/error.h"

namespace mapfuse::rbpf {
namespace {

ErrorStats Stats(const std::vector<double>& v) {
  ErrorStats s;
  if (v.empty()) return s;
  double sum = 0.0;
  for (double x : v) sum += x;
  s.mean = sum / static_cast<double>(v.size());
  double sq = 0.0;
  for (double x : v) sq += (x - s.mean) * (x - s.mean);
  s.std = std::sqrt(sq / static_cast<double>(v.size()));
  return s;
}

}  // namespace

std::vector<Relation> MakeRelations(size_t count, const RelationOptions& options) {
  std::vector<Relation> out;
  if (count < 2) return out;
  if (options.consecutive) {
    for (size_t i = 0; i + 1 < count; ++i) out.push_back({i, i + 1});
  }
  std::mt19937_64 rng(options.seed);
  const size_t max_sep = std::clamp<size_t>(options.max_separation, 1, count - 1);
  std::uniform_int_distribution<size_t> sep(1, max_sep);
  for (size_t k = 0; k < options.random_pairs; ++k) {
    const size_t s = sep(rng);
    const size_t i = std::uniform_int_distribution<size_t>(0, count - 1 - s)(rng);
    out.push_back({i, i + s});
  }
  return out;
}

RelationError ComputeRelationError(const std::vector<TrajectoryPose>& reference,
                                   const std::vector<TrajectoryPose>& estimate,
                                   const std::vector<Relation>& relations, Association association,
                                   int64_t max_stamp_gap_ns) {
  // For each reference pose, the index of its estimate, or -1.
  std::vector<long> match(reference.size(), -1);
  if (association == Association::kById) {
    std::vector<std::pair<int64_t, size_t>> ids;
    ids.reserve(estimate.size());
    for (size_t i = 0; i < estimate.size(); ++i) ids.emplace_back(estimate[i].id, i);
    std::sort(ids.begin(), ids.end());
    for (size_t r = 0; r < reference.size(); ++r) {
      const auto it = std::lower_bound(ids.begin(), ids.end(), std::make_pair(reference[r].id, size_t{0}));
      if (it != ids.end() && it->first == reference[r].id) match[r] = static_cast<long>(it->second);
    }
  } else {
    std::vector<std::pair<int64_t, size_t>> stamps;
    stamps.reserve(estimate.size());
    for (size_t i = 0; i < estimate.size(); ++i) stamps.emplace_back(estimate[i].stamp_ns, i);
    std::sort(stamps.begin(), stamps.end());
    for (size_t r = 0; r < reference.size(); ++r) {
      const int64_t t = reference[r].stamp_ns;
      auto it = std::lower_bound(stamps.begin(), stamps.end(), std::make_pair(t, size_t{0}));
      long best = -1;
      int64_t gap = 0;
      if (it != stamps.end()) {
        best = static_cast<long>(it->second);
        gap = it->first - t;
      }
      if (it != stamps.begin()) {
        const auto prev = std::prev(it);
        if (best < 0 || t - prev->first < gap) {
          best = static_cast<long>(prev->second);
          gap = t - prev->first;
        }
      }
      if (best >= 0 && gap <= max_stamp_gap_ns) match[r] = best;
    }
  }

  std::vector<double> trans, rot;
  RelationError out;
  for (const Relation& rel : relations) {
    if (rel.from >= reference.size() || rel.to >= reference.size()) {
      core::ThrowInvalid("invalid_relation", "relation (" + std::to_string(rel.from) + ", " +
                                                 std::to_string(rel.to) + ") is out of the reference's " +
                                                 std::to_string(reference.size()) + " poses");
    }
    if (match[rel.from] < 0 || match[rel.to] < 0) {
      ++out.unmatched;
      continue;
    }
    const Pose2 d_ref = Between(reference[rel.from].T_map_base, reference[rel.to].T_map_base);
    const Pose2 d_est = Between(estimate[match[rel.from]].T_map_base, estimate[match[rel.to]].T_map_base);
    const Pose2 e = Between(d_ref, d_est);
    trans.push_back(std::hypot(e.x_m, e.y_m));
    rot.push_back(std::abs(e.theta_rad));
  }
  out.relations = trans.size();
  out.translation_m = Stats(trans);
  out.rotation_rad = Stats(rot);
  return out;
}

std::vector<TrajectoryPose> MakeNoisyOdometry(const std::vector<TrajectoryPose>& reference,
                                              const OdometryNoise& noise) {
  const auto check = [](double v, const char* name) {
    if (!std::isfinite(v) || v < 0.0)
      core::ThrowInvalid("invalid_odometry_noise", std::string(name) + " must be finite and >= 0");
  };
  check(noise.translation_sigma_fraction, "translation_sigma_fraction");
  check(noise.rotation_sigma_rad_per_m, "rotation_sigma_rad_per_m");
  check(noise.rotation_sigma_rad_per_rad, "rotation_sigma_rad_per_rad");
  if (!std::isfinite(noise.noise_length_m) || noise.noise_length_m <= 0.0) {
    core::ThrowInvalid("invalid_odometry_noise", "noise_length_m must be finite and > 0");
  }
  if (!std::isfinite(noise.scale_bias) || noise.scale_bias <= -1.0 || noise.scale_bias >= 1.0) {
    core::ThrowInvalid("invalid_odometry_noise", "scale_bias must be in (-1, 1)");
  }
  std::vector<TrajectoryPose> out;
  if (reference.empty()) return out;
  out.reserve(reference.size());
  out.push_back(reference.front());
  std::mt19937_64 rng(noise.seed);
  std::normal_distribution<double> n01(0.0, 1.0);
  for (size_t i = 1; i < reference.size(); ++i) {
    const Pose2 d = Between(reference[i - 1].T_map_base, reference[i].T_map_base);
    const double length = std::hypot(d.x_m, d.y_m);
    const double sigma_t = noise.translation_sigma_fraction * std::sqrt(length * noise.noise_length_m);
    const double sigma_r = std::sqrt(
        noise.rotation_sigma_rad_per_m * noise.rotation_sigma_rad_per_m * length * noise.noise_length_m +
        noise.rotation_sigma_rad_per_rad * noise.rotation_sigma_rad_per_rad * std::abs(d.theta_rad));
    // Draw order fixed (x, y, theta) so that a seed gives the same odometry on every platform's libstdc++.
    const double nx = n01(rng), ny = n01(rng), nt = n01(rng);
    const Pose2 noisy{(1.0 + noise.scale_bias) * d.x_m + sigma_t * nx,
                      (1.0 + noise.scale_bias) * d.y_m + sigma_t * ny,
                      NormalizeAngle(d.theta_rad + sigma_r * nt)};
    TrajectoryPose p = reference[i];
    p.T_map_base = Compose(out.back().T_map_base, noisy);
    out.push_back(p);
  }
  return out;
}

}  // namespace mapfuse::rbpf
