#include "mapfuse/rbpf/scan_matcher.h"

#include <cmath>
#include <limits>

namespace mapfuse::rbpf {

ScanMatcher::ScanMatcher(const RbpfOptions& options)
    : options_(options.matcher), resolution_m_(options.resolution_m), T_base_laser_(options.T_base_laser) {}

ScanFit ScanMatcher::Fit(const TiledGrid& grid, const PreparedScan& scan, const Pose2& T_map_base) const {
  const Pose2 T_map_laser = Compose(T_map_base, T_base_laser_);
  const double c = std::cos(T_map_laser.theta_rad);
  const double s = std::sin(T_map_laser.theta_rad);
  const double res = resolution_m_;
  const double inv_res = 1.0 / res;
  const int k = options_.kernel_size;
  const double score_gain = -1.0 / (2.0 * options_.sigma_m * options_.sigma_m);
  const double ll_gain = -1.0 / (2.0 * options_.likelihood_sigma_m * options_.likelihood_sigma_m);
  const double d_max = (k + 0.5) * res;
  const double null_ll = ll_gain * d_max * d_max;
  const size_t stride = static_cast<size_t>(options_.skip_beams) + 1;

  ScanFit fit;
  for (size_t i = 0; i < scan.beams.size(); i += stride) {
    const Beam& b = scan.beams[i];
    if (!b.hit) continue;
    const double ex = T_map_laser.x_m + c * b.x_m - s * b.y_m;
    const double ey = T_map_laser.y_m + s * b.x_m + c * b.y_m;
    const double fx = ex - res * (c * b.dir_x - s * b.dir_y);
    const double fy = ey - res * (s * b.dir_x + c * b.dir_y);
    const int hx = static_cast<int>(std::floor(ex * inv_res));
    const int hy = static_cast<int>(std::floor(ey * inv_res));
    const int gx = static_cast<int>(std::floor(fx * inv_res));
    const int gy = static_cast<int>(std::floor(fy * inv_res));
    double best = std::numeric_limits<double>::infinity();
    for (int dy = -k; dy <= k; ++dy) {
      for (int dx = -k; dx <= k; ++dx) {
        if (grid.LogOdds(hx + dx, hy + dy) <= 0.0f) continue;
        if (grid.LogOdds(gx + dx, gy + dy) > 0.0f) continue;
        const double cx = (hx + dx + 0.5) * res - ex;
        const double cy = (hy + dy + 0.5) * res - ey;
        best = std::min(best, cx * cx + cy * cy);
      }
    }
    if (best < std::numeric_limits<double>::infinity()) {
      fit.score += std::exp(score_gain * best);
      fit.log_likelihood += ll_gain * best;
      ++fit.matched_beams;
    } else {
      fit.log_likelihood += null_ll;
    }
  }
  return fit;
}

ScanMatch ScanMatcher::Match(const TiledGrid& grid, const PreparedScan& scan, const Pose2& T_map_base_guess) const {
  ScanMatch m;
  m.T_map_base = T_map_base_guess;
  m.fit = Fit(grid, scan, m.T_map_base);
  m.evaluations = 1;
  double linear = options_.linear_step_m;
  double angular = options_.angular_step_rad;
  int refinement = 0;
  while (m.evaluations < options_.max_iterations) {
    Pose2 best_pose = m.T_map_base;
    ScanFit best_fit = m.fit;
    const Pose2 moves[6] = {{linear, 0, 0}, {-linear, 0, 0}, {0, linear, 0},
                            {0, -linear, 0}, {0, 0, angular}, {0, 0, -angular}};
    for (const Pose2& move : moves) {
      if (m.evaluations >= options_.max_iterations) break;
      const Pose2 p{m.T_map_base.x_m + move.x_m, m.T_map_base.y_m + move.y_m,
                    NormalizeAngle(m.T_map_base.theta_rad + move.theta_rad)};
      const ScanFit f = Fit(grid, scan, p);
      ++m.evaluations;
      if (f.score > best_fit.score) {
        best_fit = f;
        best_pose = p;
      }
    }
    if (best_fit.score > m.fit.score) {
      m.T_map_base = best_pose;
      m.fit = best_fit;
    } else {
      if (refinement >= options_.refinements) break;
      ++refinement;
      linear *= 0.5;
      angular *= 0.5;
    }
  }
  return m;
}

}  // namespace mapfuse::rbpf
