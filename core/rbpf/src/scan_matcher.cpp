#include "mapfuse/rbpf/scan_matcher.h"

#include <cmath>
#include <limits>

namespace mapfuse::rbpf {

ScanMatcher::ScanMatcher(const RbpfOptions& options)
    : options_(options.matcher), resolution_m_(options.resolution_m), T_base_laser_(options.T_base_laser) {}

namespace {

inline int FastFloor(double v) {
  const int i = static_cast<int>(v);
  return i - (v < static_cast<double>(i) ? 1 : 0);
}

constexpr int kMask = TiledGrid::kTileSize - 1;

}  // namespace

ScanFit ScanMatcher::Fit(const TiledGrid& grid, const PreparedScan& scan, const Pose2& T_map_base) const {
  const Pose2 T_map_laser = Compose(T_map_base, T_base_laser_);
  const double c = std::cos(T_map_laser.theta_rad);
  const double s = std::sin(T_map_laser.theta_rad);
  const double res = resolution_m_;
  const double inv_res = 1.0 / res;
  const int k = options_.kernel_size;
  const double score_gain = -1.0 / (2.0 * options_.sigma_m * options_.sigma_m);
  const double ll_gain = -1.0 / (2.0 * options_.likelihood_sigma_m * options_.likelihood_sigma_m);
  const double null_ll = options_.unmatched_log_likelihood;
  const size_t stride = static_cast<size_t>(options_.skip_beams) + 1;
  constexpr double kSub = 1.0 / 256.0;

  ScanFit fit;
  for (size_t i = 0; i < scan.beams.size(); i += stride) {
    const Beam& b = scan.beams[i];
    if (!b.hit) continue;
    // Beam end and a point one cell back along the beam, in cells.
    const double ex = (T_map_laser.x_m + c * b.x_m - s * b.y_m) * inv_res;
    const double ey = (T_map_laser.y_m + s * b.x_m + c * b.y_m) * inv_res;
    const double fx = ex - (c * b.dir_x - s * b.dir_y);
    const double fy = ey - (s * b.dir_x + c * b.dir_y);
    const int hx = FastFloor(ex), hy = FastFloor(ey);
    const int gx = FastFloor(fx), gy = FastFloor(fy);
    double best = std::numeric_limits<double>::infinity();  // squared, in cells^2
    const TiledGrid::Tile* ht = grid.TileOf(hx, hy);
    const TiledGrid::Tile* gt = grid.TileOf(gx, gy);
    const bool fast = ht != nullptr && gt != nullptr && ((hx - k) & ~kMask) == ((hx + k) & ~kMask) &&
                      ((hy - k) & ~kMask) == ((hy + k) & ~kMask) && ((gx - k) & ~kMask) == ((gx + k) & ~kMask) &&
                      ((gy - k) & ~kMask) == ((gy + k) & ~kMask);
    if (fast) {
      // The whole kernel around both points lies in one tile each: index the tiles directly.
      for (int dy = -k; dy <= k; ++dy) {
        const int hrow = ((hy + dy) & kMask) << TiledGrid::kTileBits;
        const int grow = ((gy + dy) & kMask) << TiledGrid::kTileBits;
        for (int dx = -k; dx <= k; ++dx) {
          const TiledGrid::Cell& cell = ht->cells[hrow | ((hx + dx) & kMask)];
          if (cell.log_odds <= 0.0f) continue;
          if (gt->cells[grow | ((gx + dx) & kMask)].log_odds > 0.0f) continue;
          const double mx = (hx + dx) + (cell.mean_x + 0.5) * kSub - ex;
          const double my = (hy + dy) + (cell.mean_y + 0.5) * kSub - ey;
          best = std::min(best, mx * mx + my * my);
        }
      }
    } else {
      for (int dy = -k; dy <= k; ++dy) {
        for (int dx = -k; dx <= k; ++dx) {
          const TiledGrid::Cell* cell = grid.CellAt(hx + dx, hy + dy);
          if (cell == nullptr || cell->log_odds <= 0.0f) continue;
          if (grid.LogOdds(gx + dx, gy + dy) > 0.0f) continue;
          const double mx = (hx + dx) + (cell->mean_x + 0.5) * kSub - ex;
          const double my = (hy + dy) + (cell->mean_y + 0.5) * kSub - ey;
          best = std::min(best, mx * mx + my * my);
        }
      }
    }
    if (best < std::numeric_limits<double>::infinity()) {
      best *= res * res;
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
  // Rotation first: a heading error moves far beam ends out of their kernels, and the six-move climb
  // then settles on a translation that makes up for it. A short scan in theta finds the basin.
  {
    const Pose2 start = m.T_map_base;
    const int n = options_.rotation_presearch_steps;
    for (int i = -n; i <= n; ++i) {
      if (i == 0) continue;
      const Pose2 p{start.x_m, start.y_m, NormalizeAngle(start.theta_rad + i * 0.5 * options_.angular_step_rad)};
      const ScanFit f = Fit(grid, scan, p);
      ++m.evaluations;
      if (f.score > m.fit.score) {
        m.fit = f;
        m.T_map_base = p;
      }
    }
  }
  double linear = options_.linear_step_m;
  double angular = options_.angular_step_rad;
  int refinement = 0;
  int came_from = -1;  // the move that undoes the last one taken: its pose was already scored
  while (m.evaluations < options_.max_iterations) {
    Pose2 best_pose = m.T_map_base;
    ScanFit best_fit = m.fit;
    int best_move = -1;
    const Pose2 moves[6] = {{linear, 0, 0}, {-linear, 0, 0}, {0, linear, 0},
                            {0, -linear, 0}, {0, 0, angular}, {0, 0, -angular}};
    for (int i = 0; i < 6; ++i) {
      const Pose2& move = moves[i];
      if (i == came_from) continue;
      if (m.evaluations >= options_.max_iterations) break;
      const Pose2 p{m.T_map_base.x_m + move.x_m, m.T_map_base.y_m + move.y_m,
                    NormalizeAngle(m.T_map_base.theta_rad + move.theta_rad)};
      const ScanFit f = Fit(grid, scan, p);
      ++m.evaluations;
      if (f.score > best_fit.score) {
        best_fit = f;
        best_pose = p;
        best_move = i;
      }
    }
    if (best_fit.score > m.fit.score) {
      m.T_map_base = best_pose;
      m.fit = best_fit;
      came_from = best_move ^ 1;  // moves come in +- pairs
    } else {
      came_from = -1;
      if (refinement >= options_.refinements) break;
      ++refinement;
      linear *= 0.5;
      angular *= 0.5;
    }
  }
  return m;
}

}  // namespace mapfuse::rbpf
