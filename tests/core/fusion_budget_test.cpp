// Fusion budgets (FusionBudget): refused before the tree changes; within them, the same tree.
#include <gtest/gtest.h>

#include <cmath>
#include <string>

#include "mapfuse/core/error.h"
#include "mapfuse/core/occupancy_map.h"

namespace mapfuse::core {
namespace {

constexpr double kResolution = 0.05;

OccupancyMap::Options Options() {
  OccupancyMap::Options o;
  o.resolution_m = kResolution;
  return o;
}

// Issue 9: a 48 KB scan (4 000 points) created 13.2 M leaves: its points far from the origin.
// A quarter of such a scan here (each refusal still casts its rays).
Points3f FarScan() {
  Points3f points;
  for (int i = 0; i < 1000; ++i) {
    const float a = 0.0064f * static_cast<float>(i);
    points.emplace_back(160.0f * std::cos(a), 160.0f * std::sin(a), 0.05f * static_cast<float>(i % 40));
  }
  return points;
}

std::string ReasonOf(OccupancyMap& map, const Points3f& points, const FusionBudget& budget,
                     double max_range_m = -1.0) {
  try {
    (void)map.InsertPointCloud(points, Eigen::Vector3f::Zero(), max_range_m, nullptr, budget);
  } catch (const Error& e) {
    return e.reason();
  }
  return "";
}

TEST(FusionBudgetTest, ScanWhoseRaysCrossTooManyVoxelsIsRefusedBeforeItChangesTheMap) {
  OccupancyMap map(Options());
  map.InsertPointCloud({{1.0f, 0.0f, 0.0f}}, Eigen::Vector3f::Zero());
  const ChangeSet before = map.Snapshot();
  EXPECT_EQ(ReasonOf(map, FarScan(), {.max_ray_voxels = 1'000'000}), "scan_too_expensive");
  EXPECT_EQ(map.Snapshot(), before);
  try {
    (void)map.InsertPointCloud(FarScan(), Eigen::Vector3f::Zero(), -1.0, nullptr,
                               {.max_ray_voxels = 1'000'000});
  } catch (const Error& e) {
    EXPECT_EQ(e.code(), ErrorCode::kPayloadTooLarge);
    EXPECT_NE(std::string(e.what()).find("1000000"), std::string::npos) << e.what();
  }
}

TEST(FusionBudgetTest, MaxRangeCutsTheRaysTheBudgetCounts) {
  OccupancyMap map(Options());
  EXPECT_EQ(ReasonOf(map, FarScan(), {.max_ray_voxels = 1'000'000}, /*max_range_m=*/2.0), "");
}

TEST(FusionBudgetTest, ScanThatWouldCreateTooManyLeavesIsRefusedAndChangesNothing) {
  OccupancyMap map(Options());
  map.InsertPointCloud({{1.0f, 0.0f, 0.0f}}, Eigen::Vector3f::Zero());
  const ChangeSet before = map.Snapshot();
  EXPECT_EQ(ReasonOf(map, FarScan(), {.max_updated_voxels = 100'000}), "too_many_new_leaves");
  EXPECT_EQ(map.Snapshot(), before);
}

TEST(FusionBudgetTest, WithinTheBudgetTheTreeIsTheUnboundedOne) {
  OccupancyMap bounded(Options()), unbounded(Options());
  const ChangeSet a =
      bounded.InsertPointCloud(FarScan(), Eigen::Vector3f::Zero(), 10.0, nullptr,
                               {.max_ray_voxels = 50'000'000, .max_updated_voxels = 10'000'000});
  const ChangeSet b = unbounded.InsertPointCloud(FarScan(), Eigen::Vector3f::Zero(), 10.0);
  EXPECT_EQ(a, b);
  EXPECT_TRUE(bounded.DiffTo(unbounded).empty());
}

}  // namespace
}  // namespace mapfuse::core
