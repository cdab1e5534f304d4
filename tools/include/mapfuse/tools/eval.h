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

}  // namespace mapfuse::tools
