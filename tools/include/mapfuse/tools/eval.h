// `mapfuse eval relations`: the relation error of Kuemmerle et al. 2009 ("On measuring the accuracy
// of SLAM algorithms") between a reference trajectory and an estimate, in TUM or CARMEN files
// (docs/rbpf.md#evaluation). The relations and the error are core/rbpf's (rbpf::MakeRelations,
// rbpf::ComputeRelationError); this file reads the trajectories and associates them by stamp.
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

#include "mapfuse/tools/carmen.h"

namespace mapfuse::tools {

/// A planar pose with its stamp.
struct StampedPlanar {
  int64_t stamp_ns = 0;
  double x_m = 0, y_m = 0, theta_rad = 0;
};

/// A TUM trajectory ("timestamp tx ty tz qx qy qz qw" per line, '#' comments) flattened to the plane
/// (x, y, heading of the x axis). Throws InputError naming the line for a malformed one.
[[nodiscard]] std::vector<StampedPlanar> ReadTumPlanar(const std::string& path);

/// A CARMEN log's FLASER poses with the stamps a replay sends them with (CarmenScanPoses), or a TUM
/// file: CARMEN when the name ends in .log or .log.gz, TUM otherwise.
[[nodiscard]] std::vector<StampedPlanar> ReadTrajectory(const std::string& path, const CarmenReplayOptions& options);

struct RelationOptions {
  size_t random_pairs = 500;     ///< besides every consecutive pair
  size_t max_separation = 50;    ///< of a random pair, in reference poses
  uint64_t seed = 1;             ///< of the random pairs
  double max_stamp_gap_s = 0.01; ///< an estimate pose is matched to the reference pose this near
};

struct RelationReport {
  double translation_mean_m = 0, translation_std_m = 0;
  double rotation_mean_rad = 0, rotation_std_rad = 0;
  size_t relations = 0;
  size_t unmatched = 0;  ///< relations skipped: an end had no estimate pose within the gap
};

/// The relation error of `estimate` against `reference` over consecutive and random pairs of the
/// reference's poses. Thread safe.
[[nodiscard]] RelationReport RelationError(const std::vector<StampedPlanar>& reference,
                                           const std::vector<StampedPlanar>& estimate,
                                           const RelationOptions& options);

/// The occupancy entropy of a 2D grid (`mapfuse eval entropy`; lower = crisper): per known cell of
/// occupancy probability p, H = -p log2 p - (1 - p) log2 (1 - p) bits, as in Stachniss et al. 2005 and
/// the mean map entropy of RBPF papers. Unknown cells (-1) are not counted.
struct GridEntropy {
  size_t known_cells = 0;
  size_t occupied_cells = 0;  ///< p > 0.5
  double mean_bits = 0;       ///< mean H over the known cells
  double sum_bits = 0;        ///< the map's total entropy over its known cells
  bool trinary = true;        ///< every known cell is 0 or 100: the entropy says nothing
};

/// Scores `data` of a grid in `nav_msgs/OccupancyGrid` values (-1 unknown, 0..100 percent). Throws
/// InputError for a value outside -1..100.
[[nodiscard]] GridEntropy ComputeGridEntropy(const std::vector<int>& data);

/// Reads a grid JSON as `GET .../grid?format=json` answers it (`width`, `height`, `data`). Throws
/// InputError when it is not one (bad JSON, `data` not width x height integers).
[[nodiscard]] std::vector<int> ReadGridJson(const std::string& text, const std::string& where);

}  // namespace mapfuse::tools
