#include "mapfuse/core/shared_map.h"

#include <gtest/gtest.h>

#include <atomic>
#include <thread>

namespace mapfuse::core {
namespace {

OccupancyMap::Options Options() {
  OccupancyMap::Options o;
  o.resolution_m = 0.1;
  return o;
}

Points3f Line(float x) {
  Points3f p;
  for (float y = -1; y <= 1; y += 0.1f) p.emplace_back(x, y, 0);
  return p;
}

TEST(SharedMapTest, ReadersSeeConsistentVersionsWhileWriting) {
  SharedMap shared(OccupancyMap(Options()), 0);
  std::atomic<bool> stop{false};
  std::atomic<int> reads{0};
  std::atomic<int> inconsistent{0};
  // Version v has exactly v walls inserted: a reader checks the wall count against the version.
  auto reader = [&] {
    while (!stop) {
      shared.Read([&](const OccupancyMap& map, uint64_t version) {
        for (uint64_t v = 1; v <= 20; ++v) {
          const bool occupied = map.QueryPoint(Eigen::Vector3d(0.55 + 0.2 * v, 0.05, 0.05)).state == VoxelState::kOccupied;
          if (occupied != (v <= version)) ++inconsistent;
        }
      });
      ++reads;
    }
  };
  std::thread r1(reader), r2(reader);
  for (uint64_t v = 1; v <= 20; ++v) {
    auto write = shared.BeginWrite();
    // One wall per version, far enough apart that rays toward later walls do not cross earlier ones.
    write->Track(write->map().InsertPointCloud({Eigen::Vector3f(0.55f + 0.2f * v, 0.05f, 0.05f)},
                                               Eigen::Vector3f(0.55f + 0.2f * v, 0.05f, 0.05f)));
    write->Publish(v);
    write.reset();
    // Let the readers see this version before the next one.
    const int seen = reads.load();
    for (int spin = 0; spin < 2000 && reads.load() < seen + 2; ++spin) std::this_thread::sleep_for(std::chrono::microseconds(100));
  }
  stop = true;
  r1.join();
  r2.join();
  EXPECT_GT(reads.load(), 0);
  EXPECT_EQ(inconsistent.load(), 0);
  EXPECT_EQ(shared.version(), 20u);
  // Both copies converge.
  auto write = shared.BeginWrite();
  shared.Read([&](const OccupancyMap& map, uint64_t) { EXPECT_TRUE(write->map().DiffTo(map).empty()); });
}

TEST(SharedMapTest, UnpublishedWriteRollsBack) {
  SharedMap shared(OccupancyMap(Options()), 0);
  {
    auto write = shared.BeginWrite();
    write->Track(write->map().InsertPointCloud(Line(1.0f), Eigen::Vector3f::Zero()));
  }  // dropped without Publish
  auto write = shared.BeginWrite();
  EXPECT_EQ(write->map().NumNodes(), 0u);
  EXPECT_EQ(shared.version(), 0u);
}

TEST(SharedMapTest, DiscardRestoresThePublishedCopyAfterAnUntrackedChange) {
  SharedMap shared(OccupancyMap(Options()), 0);
  {
    auto write = shared.BeginWrite();
    write->Track(write->map().InsertPointCloud(Line(1.0f), Eigen::Vector3f::Zero()));
    write->Publish(1);
  }
  {
    auto write = shared.BeginWrite();
    (void)write->map().InsertPointCloud(Line(2.0f), Eigen::Vector3f::Zero());  // not tracked
    write->Discard();
  }
  auto write = shared.BeginWrite();
  shared.Read([&](const OccupancyMap& map, uint64_t) { EXPECT_TRUE(write->map().DiffTo(map).empty()); });
}

// A published change as big as the map (an import) is caught up by copying the published tree rather
// than replaying the change (BeginWrite): the copy must be the published map, and further writes
// and a rollback must work on it.
TEST(SharedMapTest, CatchUpAfterAChangeAsBigAsTheMapGivesThePublishedMap) {
  SharedMap shared(OccupancyMap(Options()), 0);
  OccupancyMap reference(Options());
  {
    auto write = shared.BeginWrite();
    write->Track(write->map().InsertPointCloud(Line(1.0f), Eigen::Vector3f::Zero()));
    (void)reference.InsertPointCloud(Line(1.0f), Eigen::Vector3f::Zero());
    write->Publish(1);
  }
  {
    // Many more leaves than the map had: the pending change is larger than half its nodes.
    Points3f wide;
    for (float x = 2.0f; x <= 4.0f; x += 0.1f)
      for (float z = -1.0f; z <= 1.0f; z += 0.1f) wide.emplace_back(x, 0.35f, z);
    auto write = shared.BeginWrite();
    write->Track(write->map().InsertPointCloud(wide, Eigen::Vector3f(0, 0.35f, 0)));
    (void)reference.InsertPointCloud(wide, Eigen::Vector3f(0, 0.35f, 0));
    write->Publish(2);
  }
  {
    auto write = shared.BeginWrite();  // catches up on the big change
    EXPECT_TRUE(write->map().DiffTo(reference).empty());
    EXPECT_EQ(write->base_version(), 2u);
    write->Track(write->map().InsertPointCloud(Line(-1.0f), Eigen::Vector3f::Zero()));
  }  // rolled back: not published
  auto write = shared.BeginWrite();
  EXPECT_TRUE(write->map().DiffTo(reference).empty());
  shared.Read([&](const OccupancyMap& map, uint64_t version) {
    EXPECT_EQ(version, 2u);
    EXPECT_TRUE(map.DiffTo(reference).empty());
  });
}

}  // namespace
}  // namespace mapfuse::core
