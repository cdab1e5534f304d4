#include "mapfuse/rbpf/grid.h"

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <limits>

#include "mapfuse/rbpf/scan.h"

namespace mapfuse::rbpf {
namespace {

constexpr int kGrowMarginTiles = 2;  // tiles added beyond what a write needs, so growth is rare
constexpr float kNudge = 1e-3f;      // a written cell never holds exactly 0 (= unknown)

float Apply(float old, float delta, float min, float max) {
  float v = std::clamp(old + delta, min, max);
  if (v == 0.0f) v = delta > 0.0f ? kNudge : -kNudge;
  return v;
}

void SetOccupied(TiledGrid::Tile& tile, int lx, int ly, float log_odds) {
  const uint64_t bit = uint64_t{1} << lx;
  if (log_odds > 0.0f) {
    tile.occupied[static_cast<size_t>(ly)] |= bit;
  } else {
    tile.occupied[static_cast<size_t>(ly)] &= ~bit;
  }
}

}  // namespace

TiledGrid::TiledGrid(double resolution_m) : resolution_m_(resolution_m) {}

CellIndex TiledGrid::CellOf(double x_m, double y_m) const {
  return {static_cast<int>(std::floor(x_m / resolution_m_)),
          static_cast<int>(std::floor(y_m / resolution_m_))};
}

void TiledGrid::Cover(int tx_min, int ty_min, int tx_max, int ty_max) {
  if (tiles_w_ > 0 && tx_min >= tile_x0_ && ty_min >= tile_y0_ && tx_max < tile_x0_ + tiles_w_ &&
      ty_max < tile_y0_ + tiles_h_) {
    return;
  }
  int nx0 = tx_min - kGrowMarginTiles;
  int ny0 = ty_min - kGrowMarginTiles;
  int nx1 = tx_max + kGrowMarginTiles;
  int ny1 = ty_max + kGrowMarginTiles;
  if (tiles_w_ > 0) {
    nx0 = std::min(nx0, tile_x0_);
    ny0 = std::min(ny0, tile_y0_);
    nx1 = std::max(nx1, tile_x0_ + tiles_w_ - 1);
    ny1 = std::max(ny1, tile_y0_ + tiles_h_ - 1);
  }
  const int nw = nx1 - nx0 + 1;
  const int nh = ny1 - ny0 + 1;
  std::vector<std::shared_ptr<Tile>> next(static_cast<size_t>(nw) * nh);
  for (int y = 0; y < tiles_h_; ++y) {
    for (int x = 0; x < tiles_w_; ++x) {
      next[static_cast<size_t>(y + tile_y0_ - ny0) * nw + (x + tile_x0_ - nx0)] =
          std::move(tiles_[static_cast<size_t>(y) * tiles_w_ + x]);
    }
  }
  tiles_ = std::move(next);
  tile_x0_ = nx0;
  tile_y0_ = ny0;
  tiles_w_ = nw;
  tiles_h_ = nh;
}

TiledGrid::Tile* TiledGrid::MutableTile(int tx, int ty) {
  std::shared_ptr<Tile>& slot = tiles_[static_cast<size_t>(ty - tile_y0_) * tiles_w_ + (tx - tile_x0_)];
  if (!slot) {
    slot = std::make_shared<Tile>();
  } else if (slot.use_count() > 1) {
    slot = std::make_shared<Tile>(*slot);  // copy on write: the other holders keep the old cells
  }
  return slot.get();
}

void TiledGrid::Add(int cx, int cy, float delta, float min, float max) {
  const int tx = cx >> kTileBits;
  const int ty = cy >> kTileBits;
  Cover(tx, ty, tx, ty);
  Tile* tile = MutableTile(tx, ty);
  float& cell = tile->cells[((cy & (kTileSize - 1)) << kTileBits) | (cx & (kTileSize - 1))].log_odds;
  cell = Apply(cell, delta, min, max);
  SetOccupied(*tile, cx & (kTileSize - 1), cy & (kTileSize - 1), cell);
}

void TiledGrid::IntegrateScan(const Pose2& T_map_laser, const PreparedScan& scan, float hit, float miss,
                              float min, float max) {
  if (scan.beams.empty()) return;
  const double c = std::cos(T_map_laser.theta_rad);
  const double s = std::sin(T_map_laser.theta_rad);
  const CellIndex start = CellOf(T_map_laser.x_m, T_map_laser.y_m);
  std::vector<CellIndex> ends(scan.beams.size());
  std::vector<std::pair<double, double>> ends_m(scan.beams.size());
  int x_lo = start.x, x_hi = start.x, y_lo = start.y, y_hi = start.y;
  for (size_t i = 0; i < scan.beams.size(); ++i) {
    const Beam& b = scan.beams[i];
    ends_m[i] = {T_map_laser.x_m + c * b.x_m - s * b.y_m, T_map_laser.y_m + s * b.x_m + c * b.y_m};
    ends[i] = CellOf(ends_m[i].first, ends_m[i].second);
    x_lo = std::min(x_lo, ends[i].x);
    x_hi = std::max(x_hi, ends[i].x);
    y_lo = std::min(y_lo, ends[i].y);
    y_hi = std::max(y_hi, ends[i].y);
  }
  Cover(x_lo >> kTileBits, y_lo >> kTileBits, x_hi >> kTileBits, y_hi >> kTileBits);

  int cached_tx = std::numeric_limits<int>::min();
  int cached_ty = 0;
  Tile* cached = nullptr;
  const auto update = [&](int cx, int cy, float delta) -> Cell& {
    const int tx = cx >> kTileBits;
    const int ty = cy >> kTileBits;
    if (tx != cached_tx || ty != cached_ty) {
      cached = MutableTile(tx, ty);
      cached_tx = tx;
      cached_ty = ty;
    }
    Cell& cell = cached->cells[((cy & (kTileSize - 1)) << kTileBits) | (cx & (kTileSize - 1))];
    cell.log_odds = Apply(cell.log_odds, delta, min, max);
    SetOccupied(*cached, cx & (kTileSize - 1), cy & (kTileSize - 1), cell.log_odds);
    return cell;
  };
  const double inv_res = 1.0 / resolution_m_;
  const auto sub_cell = [](double v) { return std::clamp(v * 256.0, 0.0, 255.0); };

  for (size_t i = 0; i < scan.beams.size(); ++i) {
    // Bresenham from the laser's cell to the end cell; the end cell itself is handled after.
    const CellIndex end = ends[i];
    int x = start.x, y = start.y;
    const int dx = std::abs(end.x - x), dy = -std::abs(end.y - y);
    const int sx = x < end.x ? 1 : -1, sy = y < end.y ? 1 : -1;
    int err = dx + dy;
    while (x != end.x || y != end.y) {
      update(x, y, miss);
      const int e2 = 2 * err;
      if (e2 >= dy) {
        err += dy;
        x += sx;
      }
      if (e2 <= dx) {
        err += dx;
        y += sy;
      }
    }
    if (!scan.beams[i].hit) {
      update(end.x, end.y, miss);
      continue;
    }
    Cell& cell = update(end.x, end.y, hit);
    // Running mean of the hit positions (a moving average once the count saturates).
    const double fx = sub_cell(ends_m[i].first * inv_res - end.x);
    const double fy = sub_cell(ends_m[i].second * inv_res - end.y);
    if (cell.hits < 255) ++cell.hits;
    const double k = 1.0 / cell.hits;
    cell.mean_x =
        static_cast<uint8_t>(std::lround(std::clamp(cell.mean_x + k * (fx - 0.5 - cell.mean_x), 0.0, 255.0)));
    cell.mean_y =
        static_cast<uint8_t>(std::lround(std::clamp(cell.mean_y + k * (fy - 0.5 - cell.mean_y), 0.0, 255.0)));
  }
}

GridImage TiledGrid::Export() const {
  GridImage image;
  image.resolution_m = resolution_m_;
  int x_lo = std::numeric_limits<int>::max(), y_lo = x_lo, x_hi = std::numeric_limits<int>::min(),
      y_hi = x_hi;
  for (int ty = 0; ty < tiles_h_; ++ty) {
    for (int tx = 0; tx < tiles_w_; ++tx) {
      if (!tiles_[static_cast<size_t>(ty) * tiles_w_ + tx]) continue;
      x_lo = std::min(x_lo, tx);
      x_hi = std::max(x_hi, tx);
      y_lo = std::min(y_lo, ty);
      y_hi = std::max(y_hi, ty);
    }
  }
  if (x_hi < x_lo) return image;
  const int cx0 = (x_lo + tile_x0_) * kTileSize;
  const int cy0 = (y_lo + tile_y0_) * kTileSize;
  image.width = (x_hi - x_lo + 1) * kTileSize;
  image.height = (y_hi - y_lo + 1) * kTileSize;
  image.origin_x_m = cx0 * resolution_m_;
  image.origin_y_m = cy0 * resolution_m_;
  image.cells.assign(static_cast<size_t>(image.width) * image.height, -1);
  for (int row = 0; row < image.height; ++row) {
    for (int col = 0; col < image.width; ++col) {
      const float l = LogOdds(cx0 + col, cy0 + row);
      if (l == 0.0f) continue;
      const double p = 1.0 - 1.0 / (1.0 + std::exp(static_cast<double>(l)));
      image.cells[static_cast<size_t>(row) * image.width + col] = static_cast<int8_t>(std::lround(100.0 * p));
    }
  }
  return image;
}

size_t TiledGrid::TileCount() const {
  return static_cast<size_t>(
      std::count_if(tiles_.begin(), tiles_.end(), [](const auto& t) { return t != nullptr; }));
}

size_t TiledGrid::OwnedTileCount() const {
  return static_cast<size_t>(std::count_if(tiles_.begin(), tiles_.end(),
                                           [](const auto& t) { return t != nullptr && t.use_count() == 1; }));
}

double TiledGrid::MemoryBytes() const {
  double bytes = sizeof(*this) + static_cast<double>(tiles_.capacity() * sizeof(std::shared_ptr<Tile>));
  for (const auto& t : tiles_) {
    if (t) bytes += static_cast<double>(sizeof(Tile) + 16) / static_cast<double>(t.use_count());
  }
  return bytes;
}

bool TiledGrid::SharesTileAt(const TiledGrid& other, int cx, int cy) const {
  const Tile* a = TileOf(cx, cy);
  return a != nullptr && a == other.TileOf(cx, cy);
}

}  // namespace mapfuse::rbpf
