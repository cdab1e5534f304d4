#include "mapfuse/rbpf/scan_matcher.h"

#include <bit>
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
// The refined pose is kept unless its score is this much below the climb's (the score is flat and a
// little rugged near its top, so a strictly-higher rule would throw most refinements away).
constexpr double kRefineKeep = 0.97;

// The nearest mean hit point (in cells) to the beam end (ex, ey) among the occupied cells of the
// kernel around it whose cell one step back along the beam, (fx, fy), is not occupied (GMapping's
// test). Returns the squared distance in cells^2, infinity when none.
[[gnu::always_inline]] inline double NearestMean(const TiledGrid& grid, int k, double ex, double ey,
                                                 double fx, double fy, double& bx, double& by) {
  constexpr double kSub = 1.0 / 256.0;
  const int hx = FastFloor(ex), hy = FastFloor(ey);
  const int gx = FastFloor(fx), gy = FastFloor(fy);
  double best = std::numeric_limits<double>::infinity();  // squared, in cells^2
  const TiledGrid::Tile* ht = grid.TileOf(hx, hy);
  const TiledGrid::Tile* gt = grid.TileOf(gx, gy);
  const bool fast = ht != nullptr && gt != nullptr && ((hx - k) & ~kMask) == ((hx + k) & ~kMask) &&
                    ((hy - k) & ~kMask) == ((hy + k) & ~kMask) &&
                    ((gx - k) & ~kMask) == ((gx + k) & ~kMask) && ((gy - k) & ~kMask) == ((gy + k) & ~kMask);
  if (fast) {
    // The whole kernel around both points lies in one tile each: one 64-bit row mask per kernel row
    // gives the candidates (occupied here, not occupied one step back); only those cells are read.
    const int hx0 = (hx - k) & kMask;
    const int gx0 = (gx - k) & kMask;
    const uint64_t window = (uint64_t{1} << (2 * k + 1)) - 1;
    for (int dy = -k; dy <= k; ++dy) {
      const uint64_t occ_h = (ht->occupied[static_cast<size_t>((hy + dy) & kMask)] >> hx0) & window;
      if (occ_h == 0) continue;
      const uint64_t occ_g = (gt->occupied[static_cast<size_t>((gy + dy) & kMask)] >> gx0) & window;
      uint64_t candidates = occ_h & ~occ_g;
      const int hrow = ((hy + dy) & kMask) << TiledGrid::kTileBits;
      while (candidates != 0) {
        const int dx = std::countr_zero(candidates) - k;
        candidates &= candidates - 1;
        const TiledGrid::Cell& cell = ht->cells[hrow | ((hx + dx) & kMask)];
        const double px = (hx + dx) + (cell.mean_x + 0.5) * kSub, py = (hy + dy) + (cell.mean_y + 0.5) * kSub;
        const double d2 = (px - ex) * (px - ex) + (py - ey) * (py - ey);
        if (d2 < best) {
          best = d2;
          bx = px;
          by = py;
        }
      }
    }
  } else {
    for (int dy = -k; dy <= k; ++dy) {
      for (int dx = -k; dx <= k; ++dx) {
        const TiledGrid::Cell* cell = grid.CellAt(hx + dx, hy + dy);
        if (cell == nullptr || cell->log_odds <= 0.0f) continue;
        if (grid.LogOdds(gx + dx, gy + dy) > 0.0f) continue;
        const double px = (hx + dx) + (cell->mean_x + 0.5) * kSub,
                     py = (hy + dy) + (cell->mean_y + 0.5) * kSub;
        const double d2 = (px - ex) * (px - ex) + (py - ey) * (py - ey);
        if (d2 < best) {
          best = d2;
          bx = px;
          by = py;
        }
      }
    }
  }
  return best;
}

// exp(x) for the score's x in (-0.5, 0]: Taylor to x^5 (relative error < 3e-5), else std::exp. The
// score is most of the filter's time and libm's exp a sixth of it.
inline double ScoreExp(double x) {
  if (x < -0.5) return std::exp(x);
  return 1.0 + x * (1.0 + x * (0.5 + x * (1.0 / 6.0 + x * (1.0 / 24.0 + x * (1.0 / 120.0)))));
}

}  // namespace

ScanFit ScanMatcher::Fit(const TiledGrid& grid, const PreparedScan& scan, const Pose2& T_map_base) const {
  return FitImpl<true>(grid, scan, T_map_base);
}

double ScanMatcher::LogLikelihood(const TiledGrid& grid, const PreparedScan& scan,
                                  const Pose2& T_map_base) const {
  return FitImpl<false>(grid, scan, T_map_base).log_likelihood;
}

template <bool kScore>
ScanFit ScanMatcher::FitImpl(const TiledGrid& grid, const PreparedScan& scan, const Pose2& T_map_base) const {
  const Pose2 T_map_laser = Compose(T_map_base, T_base_laser_);
  const double c = std::cos(T_map_laser.theta_rad);
  const double s = std::sin(T_map_laser.theta_rad);
  const double res = resolution_m_;
  const double inv_res = 1.0 / res;
  const int k = options_.kernel_size;
  const double score_gain = -1.0 / (2.0 * options_.sigma_m * options_.sigma_m);
  const double ll_gain = -1.0 / (2.0 * options_.likelihood_sigma_m * options_.likelihood_sigma_m);
  const double null_ll = options_.unmatched_log_likelihood;
  const size_t stride =
      static_cast<size_t>(kScore ? options_.skip_beams : options_.likelihood_skip_beams) + 1;

  ScanFit fit;
  for (size_t i = 0; i < scan.beams.size(); i += stride) {
    const Beam& b = scan.beams[i];
    if (!b.hit) continue;
    // Beam end and a point one cell back along the beam, in cells.
    const double ex = (T_map_laser.x_m + c * b.x_m - s * b.y_m) * inv_res;
    const double ey = (T_map_laser.y_m + s * b.x_m + c * b.y_m) * inv_res;
    const double fx = ex - (c * b.dir_x - s * b.dir_y);
    const double fy = ey - (s * b.dir_x + c * b.dir_y);
    double bx = 0.0, by = 0.0;
    double best = NearestMean(grid, k, ex, ey, fx, fy, bx, by);
    if (best < std::numeric_limits<double>::infinity()) {
      best *= res * res;
      if constexpr (kScore) fit.score += ScoreExp(score_gain * best);
      fit.log_likelihood += ll_gain * best;
      ++fit.matched_beams;
    } else {
      fit.log_likelihood += null_ll;
    }
  }
  return fit;
}

Pose2 ScanMatcher::Refine(const TiledGrid& grid, const PreparedScan& scan, const Pose2& T_map_base) const {
  const Pose2 T_laser_base = Inverse(T_base_laser_);
  const double res = resolution_m_;
  const double inv_res = 1.0 / res;
  const size_t stride = static_cast<size_t>(options_.skip_beams) + 1;
  Pose2 T_map_laser = Compose(T_map_base, T_base_laser_);
  std::vector<double> pairs;  // ex, ey, mx, my (metres)
  for (int it = 0; it < options_.icp_iterations; ++it) {
    const double c = std::cos(T_map_laser.theta_rad);
    const double s = std::sin(T_map_laser.theta_rad);
    pairs.clear();
    double cex = 0, cey = 0, cmx = 0, cmy = 0;
    for (size_t i = 0; i < scan.beams.size(); i += stride) {
      const Beam& b = scan.beams[i];
      if (!b.hit) continue;
      const double ex = T_map_laser.x_m + c * b.x_m - s * b.y_m;
      const double ey = T_map_laser.y_m + s * b.x_m + c * b.y_m;
      const double fx = ex * inv_res - (c * b.dir_x - s * b.dir_y);
      const double fy = ey * inv_res - (s * b.dir_x + c * b.dir_y);
      double bx = 0.0, by = 0.0;
      if (NearestMean(grid, options_.kernel_size, ex * inv_res, ey * inv_res, fx, fy, bx, by) ==
          std::numeric_limits<double>::infinity()) {
        continue;
      }
      pairs.insert(pairs.end(), {ex, ey, bx * res, by * res});
      cex += ex;
      cey += ey;
      cmx += bx * res;
      cmy += by * res;
    }
    const size_t n = pairs.size() / 4;
    if (n < 10) break;
    cex /= n;
    cey /= n;
    cmx /= n;
    cmy /= n;
    double sxx = 0, sxy = 0;
    for (size_t i = 0; i < n; ++i) {
      const double ax = pairs[4 * i] - cex, ay = pairs[4 * i + 1] - cey;
      const double bx = pairs[4 * i + 2] - cmx, by = pairs[4 * i + 3] - cmy;
      sxx += ax * bx + ay * by;
      sxy += ax * by - ay * bx;
    }
    // x -> R (x - ce) + cm, applied to the laser pose.
    const double dt = std::atan2(sxy, sxx);
    const double rc = std::cos(dt), rs = std::sin(dt);
    const double tx = cmx - (rc * cex - rs * cey);
    const double ty = cmy - (rs * cex + rc * cey);
    T_map_laser = Compose(Pose2{tx, ty, dt}, T_map_laser);
  }
  return Compose(T_map_laser, T_laser_base);
}

ScanMatch ScanMatcher::Match(const TiledGrid& grid, const PreparedScan& scan,
                             const Pose2& T_map_base_guess) const {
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
      const Pose2 p{start.x_m, start.y_m,
                    NormalizeAngle(start.theta_rad + i * 0.5 * options_.angular_step_rad)};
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
    const Pose2 moves[6] = {{linear, 0, 0},  {-linear, 0, 0}, {0, linear, 0},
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
  if (options_.icp_iterations > 0) {
    const Pose2 refined = Refine(grid, scan, m.T_map_base);
    const ScanFit f = Fit(grid, scan, refined);
    ++m.evaluations;
    const Pose2 moved = Between(m.T_map_base, refined);
    // Sub-cell only: in a corridor the pairs slide along the walls, where the score barely changes.
    const bool local = std::hypot(moved.x_m, moved.y_m) <= options_.linear_step_m &&
                       std::abs(moved.theta_rad) <= options_.angular_step_rad;
    if (local && f.score >= m.fit.score * kRefineKeep) {
      m.T_map_base = refined;
      m.fit = f;
    }
  }
  return m;
}

}  // namespace mapfuse::rbpf
