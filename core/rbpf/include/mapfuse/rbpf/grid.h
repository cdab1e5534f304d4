// A growing 2D log-odds occupancy grid whose 64x64-cell tiles are shared copy-on-write: copying a
// grid copies a table of pointers, and a tile is cloned only when a grid that does not hold it alone
// writes to it. Each particle of the filter owns a grid, so memory grows with what particles changed,
// not with particles x map (as GMapping's shared map cells, Grisetti et al. 2007, section V).
#pragma once

#include <array>
#include <cstdint>
#include <memory>
#include <vector>

#include "mapfuse/rbpf/pose2.h"

namespace mapfuse::rbpf {

struct PreparedScan;

/// A grid as a picture, laid out like ROS nav_msgs/OccupancyGrid: cell (col, row) at
/// cells[row * width + col] covers [origin_x + col * res, +res) x [origin_y + row * res, +res); row 0 is
/// the lowest y. Values: occupancy probability in percent 0..100, -1 unknown.
struct GridImage {
  double origin_x_m = 0.0;  ///< map-frame position of the corner of cell (0, 0)
  double origin_y_m = 0.0;
  double resolution_m = 0.0;
  int width = 0;
  int height = 0;
  std::vector<int8_t> cells;
};

/// The cell that holds a point: (floor(x / res), floor(y / res)).
struct CellIndex {
  int x = 0;
  int y = 0;
};

/// Log-odds occupancy grid with copy-on-write tiles. 0 means unknown (a written cell that would land
/// on exactly 0 is nudged off it). Copying is cheap and shares all tiles. Not thread safe: one thread
/// at a time per grid, and grids that share tiles must be used from one thread (the shared counts are
/// atomic, the cells are not).
class TiledGrid {
 public:
  static constexpr int kTileBits = 6;
  static constexpr int kTileSize = 1 << kTileBits;  ///< cells per tile side
  /// One cell: its log-odds and, as GMapping's PointAccumulator, the mean of the beam ends that hit
  /// it (in 1/256 of the cell from its lower corner), which gives the matcher sub-cell precision.
  struct Cell {
    float log_odds = 0.0f;
    uint8_t mean_x = 128;
    uint8_t mean_y = 128;
    uint8_t hits = 0;  ///< saturates at 255: the mean becomes a moving average
    uint8_t unused = 0;
  };
  struct Tile {
    std::array<Cell, kTileSize * kTileSize> cells{};
    /// Bit x of occupied[y]: cells[y * 64 + x].log_odds > 0; lets the matcher test a kernel row in one load.
    std::array<uint64_t, kTileSize> occupied{};
  };

  /// An empty grid of cells `resolution_m` wide (> 0; checked by RbpfOptions' Validate).
  explicit TiledGrid(double resolution_m);

  [[nodiscard]] double resolution_m() const { return resolution_m_; }
  [[nodiscard]] CellIndex CellOf(double x_m, double y_m) const;

  /// The cell's log-odds; 0 when unknown or outside the grid.
  [[nodiscard]] float LogOdds(int cx, int cy) const {
    const Cell* cell = CellAt(cx, cy);
    return cell == nullptr ? 0.0f : cell->log_odds;
  }

  /// The cell, or null when its tile was never written.
  [[nodiscard]] const Cell* CellAt(int cx, int cy) const {
    const int tx = (cx >> kTileBits) - tile_x0_;
    const int ty = (cy >> kTileBits) - tile_y0_;
    if (tx < 0 || ty < 0 || tx >= tiles_w_ || ty >= tiles_h_) return nullptr;
    const Tile* tile = tiles_[static_cast<size_t>(ty) * tiles_w_ + tx].get();
    if (tile == nullptr) return nullptr;
    return &tile->cells[((cy & (kTileSize - 1)) << kTileBits) | (cx & (kTileSize - 1))];
  }

  /// The tile holding cell (cx, cy), or null when never written (for fast scans over a block).
  [[nodiscard]] const Tile* TileOf(int cx, int cy) const {
    const int tx = (cx >> kTileBits) - tile_x0_;
    const int ty = (cy >> kTileBits) - tile_y0_;
    if (tx < 0 || ty < 0 || tx >= tiles_w_ || ty >= tiles_h_) return nullptr;
    return tiles_[static_cast<size_t>(ty) * tiles_w_ + tx].get();
  }

  /// The mean hit position of a cell in the map frame (its centre when never hit).
  void MeanHit(int cx, int cy, const Cell& cell, double& x_m, double& y_m) const {
    x_m = (cx + (cell.mean_x + 0.5) / 256.0) * resolution_m_;
    y_m = (cy + (cell.mean_y + 0.5) / 256.0) * resolution_m_;
  }

  /// Adds `delta` to the cell's log-odds, clamped to [min, max]; grows the grid and clones a shared tile
  /// as needed.
  void Add(int cx, int cy, float delta, float min, float max);

  /// Ray-casts a scan taken at T_map_laser: each beam's cells from the laser up to (not including) its
  /// end get `miss`, the end cell of a hit beam gets `hit`; clamped to [min, max].
  void IntegrateScan(const Pose2& T_map_laser, const PreparedScan& scan, float hit, float miss, float min,
                     float max);

  /// The grid as percentages over the box of its allocated tiles (empty image for an empty grid).
  [[nodiscard]] GridImage Export() const;

  /// Allocated tiles, and those this grid holds alone (the rest is shared with other grids).
  [[nodiscard]] size_t TileCount() const;
  [[nodiscard]] size_t OwnedTileCount() const;
  /// Bytes attributable to this grid: its table plus each tile divided by the grids sharing it.
  [[nodiscard]] double MemoryBytes() const;
  /// Whether the tile holding cell (cx, cy) is the same object in both grids (for tests).
  [[nodiscard]] bool SharesTileAt(const TiledGrid& other, int cx, int cy) const;

 private:
  /// Makes the tile table cover tiles [tx_min, tx_max] x [ty_min, ty_max] (tile coordinates).
  void Cover(int tx_min, int ty_min, int tx_max, int ty_max);
  /// The tile at table slot (tx, ty) (already covered), allocated or cloned so this grid owns it alone.
  Tile* MutableTile(int tx, int ty);

  double resolution_m_;
  int tile_x0_ = 0;  ///< tile coordinates of table slot (0, 0)
  int tile_y0_ = 0;
  int tiles_w_ = 0;
  int tiles_h_ = 0;
  std::vector<std::shared_ptr<Tile>> tiles_;  ///< row-major, null = never written
};

}  // namespace mapfuse::rbpf
