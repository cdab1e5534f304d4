#include "mapfuse/rbpf/grid.h"

#include <gtest/gtest.h>

#include "mapfuse/rbpf/scan.h"

namespace mapfuse::rbpf {
namespace {

constexpr double kResolution = 0.05;
constexpr float kHit = 0.85f, kMiss = -0.4f, kMin = -4.0f, kMax = 4.0f;

TEST(TiledGridTest, CopyOnWriteLeavesTheOtherGridsCells) {
  TiledGrid a(kResolution);
  a.Add(3, 4, kHit, kMin, kMax);
  a.Add(200, -150, kHit, kMin, kMax);  // another tile
  const TiledGrid b_before = a;
  TiledGrid b = a;
  EXPECT_TRUE(b.SharesTileAt(a, 3, 4));
  EXPECT_TRUE(b.SharesTileAt(a, 200, -150));
  EXPECT_EQ(a.OwnedTileCount(), 0u);  // every tile is held by a, b and b_before

  b.Add(5, 5, kHit, kMin, kMax);
  EXPECT_EQ(a.LogOdds(5, 5), 0.0f);  // a never sees b's write
  EXPECT_FLOAT_EQ(b.LogOdds(5, 5), kHit);
  EXPECT_FLOAT_EQ(b.LogOdds(3, 4), kHit);  // the clone kept the cells
  EXPECT_FALSE(b.SharesTileAt(a, 3, 4));
  EXPECT_TRUE(b.SharesTileAt(a, 200, -150));  // the untouched tile is still shared
  EXPECT_TRUE(a.SharesTileAt(b_before, 3, 4));
}

TEST(TiledGridTest, SharedTilesCountOnceInMemory) {
  TiledGrid a(kResolution);
  for (int i = 0; i < 10; ++i) a.Add(i * 64, 0, kHit, kMin, kMax);
  const double alone = a.MemoryBytes();
  const TiledGrid b = a;
  const double tiles = 10.0 * sizeof(TiledGrid::Tile);
  EXPECT_GT(alone, tiles);
  EXPECT_LT(a.MemoryBytes() + b.MemoryBytes(), alone + 0.1 * tiles);  // tiles split between the two
}

TEST(TiledGridTest, ScanClearsAlongTheBeamAndMarksTheHit) {
  RbpfOptions options;
  core::LaserScan scan;
  scan.angle_min = 0.0f;
  scan.angle_increment = 0.01f;
  scan.range_max = 30.0f;
  scan.ranges = {1.0f};
  TiledGrid grid(kResolution);
  grid.IntegrateScan({0.025, 0.025, 0.0}, PrepareScan(scan, options), kHit, kMiss, kMin, kMax);
  const CellIndex hit = grid.CellOf(1.025, 0.025);
  EXPECT_GT(grid.LogOdds(hit.x, hit.y), 0.0f);
  for (int x = 0; x < hit.x; ++x) EXPECT_LT(grid.LogOdds(x, 0), 0.0f) << x;
  EXPECT_EQ(grid.LogOdds(hit.x + 1, 0), 0.0f);  // beyond the hit: unknown
  EXPECT_EQ(grid.LogOdds(0, 3), 0.0f);
}

TEST(TiledGridTest, GrowsTowardsNegativeCoordinates) {
  TiledGrid grid(kResolution);
  grid.Add(0, 0, kHit, kMin, kMax);
  grid.Add(-1000, -700, kHit, kMin, kMax);
  EXPECT_FLOAT_EQ(grid.LogOdds(0, 0), kHit);
  EXPECT_FLOAT_EQ(grid.LogOdds(-1000, -700), kHit);
  EXPECT_EQ(grid.TileCount(), 2u);
}

TEST(TiledGridTest, ExportLooksLikeAnOccupancyGrid) {
  TiledGrid grid(kResolution);
  EXPECT_EQ(grid.Export().width, 0);
  grid.Add(-3, 2, 4.0f, kMin, kMax);
  grid.Add(-2, 2, -4.0f, kMin, kMax);
  const GridImage image = grid.Export();
  EXPECT_EQ(image.width, TiledGrid::kTileSize);
  EXPECT_EQ(image.height, TiledGrid::kTileSize);
  EXPECT_DOUBLE_EQ(image.origin_x_m, -TiledGrid::kTileSize * kResolution);
  EXPECT_DOUBLE_EQ(image.origin_y_m, 0.0);
  const auto at = [&](int cx, int cy) {
    const int col = cx - static_cast<int>(std::lround(image.origin_x_m / kResolution));
    const int row = cy - static_cast<int>(std::lround(image.origin_y_m / kResolution));
    return image.cells[static_cast<size_t>(row) * image.width + col];
  };
  EXPECT_EQ(at(-3, 2), 98);  // p = 1 / (1 + e^-4)
  EXPECT_EQ(at(-2, 2), 2);
  EXPECT_EQ(at(-1, 2), -1);
}

}  // namespace
}  // namespace mapfuse::rbpf
