// A synthetic map for the benches that need a big one: a cube of full-depth leaves that does not prune.
#pragma once

#include <cmath>
#include <cstddef>
#include <cstdint>

#include "mapfuse/core/change_set.h"
#include "mapfuse/core/occupancy_map.h"

namespace mapfuse::bench {

// A cube of `leaves` voxels at full depth around the origin, with log-odds that differ between
// siblings so that nothing prunes: the tree holds exactly that many leaves.
inline mapfuse::core::OccupancyMap SyntheticMap(size_t leaves, double resolution_m) {
  mapfuse::core::OccupancyMap::Options options;
  options.resolution_m = resolution_m;
  mapfuse::core::OccupancyMap map(options);
  const int side = static_cast<int>(std::ceil(std::cbrt(static_cast<double>(leaves))));
  const int base = 32768 - side / 2;
  mapfuse::core::ChangeSet changes;
  changes.changes.reserve(leaves);
  for (int x = 0; x < side && changes.size() < leaves; ++x) {
    for (int y = 0; y < side && changes.size() < leaves; ++y) {
      for (int z = 0; z < side && changes.size() < leaves; ++z) {
        mapfuse::core::LeafChange c;
        c.address.morton =
            mapfuse::core::MortonEncode(static_cast<uint16_t>(base + x), static_cast<uint16_t>(base + y),
                                        static_cast<uint16_t>(base + z));
        c.address.depth = mapfuse::core::kTreeDepth;
        c.after.is_leaf = true;
        // Siblings differ (the low 3 bits), and a hash spreads the values over [-2, 3.5] in 1/128
        // steps, so the stored snapshot compresses about as a real map's does, not to nothing.
        uint64_t h = c.address.morton * 0x9E3779B97F4A7C15ull;
        h ^= h >> 29;
        const int level = static_cast<int>(h % 88) * 8 + static_cast<int>(c.address.morton & 7u);
        c.after.log_odds = -2.0f + static_cast<float>(level) / 128.0f;
        changes.changes.push_back(c);
      }
    }
  }
  mapfuse::core::Normalize(changes);
  map.Apply(changes);
  return map;
}

}  // namespace mapfuse::bench
