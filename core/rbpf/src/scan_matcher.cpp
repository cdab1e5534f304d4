#include "mapfuse/rbpf/scan_matcher.h"

#include <Eigen/Cholesky>
#include <Eigen/Core>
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
// The refinement (Refine): residuals beyond kHuberCells cells are down-weighted (Huber); the line of a
// wall is fitted to the mean hit points of the surface cells (occupied, the cell in front free, as the
// pairing tests them) within kLineWindow cells of the paired one, and taken as a line when its smaller
// spread is at most kLineRatio of the larger; kDamping (in the normal equations' units, m^2 per pair)
// keeps an unconstrained direction in place; it stops after a step below kConvergedM / kConvergedRad or
// with fewer than kMinRefinePairs pairs.
constexpr double kHuberCells = 0.5;
constexpr int kLineWindow = 1;
constexpr double kLineRatio = 0.05;
constexpr double kDamping = 0.01;
constexpr double kConvergedM = 1e-4;
constexpr double kConvergedRad = 1e-4;
constexpr int kMinRefinePairs = 10;

// GMapping's freeCellRatio: the cell that must be free lies this many cells back along the beam.
constexpr double kFreeCellRatio = 1.41421356237309515;

// The offset from an occupied cell to the cell that must be free in front of it, for a beam of map-frame
// direction (dx, dy): -dir * sqrt(2) rounded to whole cells, as GMapping's score; never (0, 0). One
// whole-cell offset for every cell of the kernel keeps the test independent of where the beam end lies
// inside its cell. (Flooring "end - dir" instead gave the end's own cell whenever the end lay in the far
// part of its cell, so the wall cell failed its own test: the score, and the matches, depended on the
// pose modulo a cell, 1-5 cm off along x in the simulated room.)
inline void FreeOffset(double dx, double dy, int& ox, int& oy) {
  ox = static_cast<int>(std::lround(-dx * kFreeCellRatio));
  oy = static_cast<int>(std::lround(-dy * kFreeCellRatio));
}

// The nearest mean hit point (in cells) to the beam end (ex, ey) among the occupied cells c of the
// kernel around it whose cell c + (ox, oy) (FreeOffset: one step back along the beam) is not occupied
// (GMapping's test). Returns the squared distance in cells^2, infinity when none.
[[gnu::always_inline]] inline double NearestMean(const TiledGrid& grid, int k, double ex, double ey, int ox,
                                                 int oy, double& bx, double& by) {
  constexpr double kSub = 1.0 / 256.0;
  const int hx = FastFloor(ex), hy = FastFloor(ey);
  const int gx = hx + ox, gy = hy + oy;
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

// The wall near the mean hit point (mx, my) (cells) of cell (cx, cy), as seen by a beam whose free cell
// is at offset (ox, oy) (FreeOffset): the principal axes of the mean hit points of the surface cells
// within kLineWindow cells give its unit normal and a point on it (their centroid, in cells). False when
// they do not form a line (a corner, clutter, a lone cell).
bool LocalLine(const TiledGrid& grid, int cx, int cy, double mx, double my, int ox, int oy,
               Eigen::Vector2d& normal, Eigen::Vector2d& point) {
  constexpr double kSub = 1.0 / 256.0;
  double sx = 0, sy = 0, sxx = 0, sxy = 0, syy = 0;
  int n = 0;
  const auto add = [&](int x, int y, const TiledGrid::Cell& cell) {
    if (grid.LogOdds(x + ox, y + oy) > 0.0f) return;  // behind the surface this beam sees
    // Relative to the paired point, in cells (keeps the sums small).
    const double px = x + (cell.mean_x + 0.5) * kSub - mx;
    const double py = y + (cell.mean_y + 0.5) * kSub - my;
    sx += px;
    sy += py;
    sxx += px * px;
    sxy += px * py;
    syy += py * py;
    ++n;
  };
  constexpr int k = kLineWindow;
  const TiledGrid::Tile* tile = grid.TileOf(cx, cy);
  if (tile != nullptr && ((cx - k) & ~kMask) == ((cx + k) & ~kMask) &&
      ((cy - k) & ~kMask) == ((cy + k) & ~kMask)) {
    // The window lies in one tile: its occupancy row masks give the occupied cells, in the same order
    // as the loop below (rows up, then x up), so the sums are the same (add() tests the front cell).
    const int x0 = (cx - k) & kMask;
    constexpr uint64_t kWindow = (uint64_t{1} << (2 * k + 1)) - 1;
    for (int dy = -k; dy <= k; ++dy) {
      const int ly = (cy + dy) & kMask;
      for (uint64_t bits = (tile->occupied[static_cast<size_t>(ly)] >> x0) & kWindow; bits != 0;
           bits &= bits - 1) {
        const int dx = std::countr_zero(bits) - k;
        add(cx + dx, cy + dy, tile->cells[(ly << TiledGrid::kTileBits) | ((cx + dx) & kMask)]);
      }
    }
  } else {
    for (int dy = -k; dy <= k; ++dy) {
      for (int dx = -k; dx <= k; ++dx) {
        const TiledGrid::Cell* cell = grid.CellAt(cx + dx, cy + dy);
        if (cell == nullptr || cell->log_odds <= 0.0f) continue;
        add(cx + dx, cy + dy, *cell);
      }
    }
  }
  if (n < 3) return false;
  const double ax = sx / n, ay = sy / n;
  const double cxx = sxx / n - ax * ax, cxy = sxy / n - ax * ay, cyy = syy / n - ay * ay;
  const double half_trace = 0.5 * (cxx + cyy);
  const double root = std::sqrt(std::max(0.0, half_trace * half_trace - (cxx * cyy - cxy * cxy)));
  const double small = half_trace - root, large = half_trace + root;
  if (!(large > 0.0) || small > kLineRatio * large) return false;
  // Eigenvector of the smaller eigenvalue.
  double nx = cxy, ny = small - cxx;
  if (std::abs(nx) + std::abs(ny) < 1e-12) {
    nx = small - cyy;
    ny = cxy;
  }
  const double len = std::hypot(nx, ny);
  if (len < 1e-12) return false;
  normal = {nx / len, ny / len};
  point = {mx + ax, my + ay};
  return true;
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
    // Beam end in cells, and the offset of the cell that must be free in front of a match.
    const double ex = (T_map_laser.x_m + c * b.x_m - s * b.y_m) * inv_res;
    const double ey = (T_map_laser.y_m + s * b.x_m + c * b.y_m) * inv_res;
    int ox = 0, oy = 0;
    FreeOffset(c * b.dir_x - s * b.dir_y, s * b.dir_x + c * b.dir_y, ox, oy);
    double bx = 0.0, by = 0.0;
    double best = NearestMean(grid, k, ex, ey, ox, oy, bx, by);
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
  const double res = resolution_m_;
  const double inv_res = 1.0 / res;
  const size_t stride = static_cast<size_t>(options_.skip_beams) + 1;
  const double huber_m = kHuberCells * res;
  Pose2 T_map_laser = Compose(T_map_base, T_base_laser_);
  for (int it = 0; it < options_.icp_iterations; ++it) {
    const double c = std::cos(T_map_laser.theta_rad);
    const double s = std::sin(T_map_laser.theta_rad);
    // Gauss-Newton normal equations in (x, y, theta) of the laser pose, Huber-weighted residuals.
    Eigen::Matrix3d H = Eigen::Matrix3d::Zero();
    Eigen::Vector3d g = Eigen::Vector3d::Zero();
    int used = 0;
    for (size_t i = 0; i < scan.beams.size(); i += stride) {
      const Beam& b = scan.beams[i];
      if (!b.hit) continue;
      const double ex = T_map_laser.x_m + c * b.x_m - s * b.y_m;
      const double ey = T_map_laser.y_m + s * b.x_m + c * b.y_m;
      int ox = 0, oy = 0;
      FreeOffset(c * b.dir_x - s * b.dir_y, s * b.dir_x + c * b.dir_y, ox, oy);
      double mx = 0.0, my = 0.0;  // the paired mean hit point, in cells
      if (NearestMean(grid, options_.kernel_size, ex * inv_res, ey * inv_res, ox, oy, mx, my) ==
          std::numeric_limits<double>::infinity()) {
        continue;
      }
      // d(end point)/d(theta) of the laser pose.
      const double jx = -s * b.x_m - c * b.y_m;
      const double jy = c * b.x_m - s * b.y_m;
      Eigen::Vector2d normal, on_line;
      // Pairs whose cells form no line (corners, clutter, a lone cell) are left out: point to point
      // they slide along walls and pull the scan towards where the map ends (measured in the simulated
      // room: -0.1 to -0.3 deg of heading per update for a robot turning left, 2 cm at 0.1 m cells).
      if (!LocalLine(grid, FastFloor(mx), FastFloor(my), mx, my, ox, oy, normal, on_line)) continue;
      // Point to line: the residual along the wall's normal only, so a corridor does not pull the pose
      // along itself.
      const double r = normal.x() * (ex - on_line.x() * res) + normal.y() * (ey - on_line.y() * res);
      const double w = std::abs(r) <= huber_m ? 1.0 : huber_m / std::abs(r);
      const Eigen::Vector3d J(normal.x(), normal.y(), normal.x() * jx + normal.y() * jy);
      H.noalias() += w * J * J.transpose();
      g.noalias() += w * r * J;
      ++used;
    }
    if (used < kMinRefinePairs) break;
    H.diagonal().array() += kDamping;  // a direction the scan does not constrain stays where it is
    const Eigen::Vector3d step = -H.ldlt().solve(g);
    if (!step.allFinite()) break;
    T_map_laser = {T_map_laser.x_m + step.x(), T_map_laser.y_m + step.y(),
                   NormalizeAngle(T_map_laser.theta_rad + step.z())};
    if (step.head<2>().norm() < kConvergedM && std::abs(step.z()) < kConvergedRad) break;
  }
  return Compose(T_map_laser, Inverse(T_base_laser_));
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
    const Pose2 moved = Between(m.T_map_base, refined);
    // Within one climbing step of the climb's pose: the refinement polishes the match, it does not
    // replace it (a far move means it paired beams with the wrong walls). The score is not a judge
    // here: it is flat and rugged below a cell, and rejecting refinements that lower it was worse on
    // the CARMEN logs (docs/rbpf.md).
    const bool local = std::hypot(moved.x_m, moved.y_m) <= options_.linear_step_m &&
                       std::abs(moved.theta_rad) <= options_.angular_step_rad;
    if (local) {
      m.T_map_base = refined;
      m.fit = Fit(grid, scan, refined);
      ++m.evaluations;
    }
  }
  return m;
}

}  // namespace mapfuse::rbpf
