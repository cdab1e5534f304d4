// Merging an initial-guess model (IG) with a map's measurements (issue 4, docs/merging.md): the
// paper's iterative and online strategies and our prior strategy. Pure: builds a new map from the
// inputs; the caller commits it as a version.
#pragma once

#include <Eigen/Core>
#include <atomic>
#include <cstddef>
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "mapfuse/core/geometry.h"
#include "mapfuse/core/occupancy_map.h"

namespace mapfuse::core {

/// The IG as the merge uses it, in the map frame.
struct InitialGuessPoints {
  Points3f surface_map;   ///< surface samples of a mesh (spacing <= resolution / 2), or a cloud's points
  Points3f enclosed_map;  ///< centres of the voxels inside a closed mesh (empty for clouds)
};

enum class MergeStrategy : uint8_t { kIterative, kOnline, kPrior };
/// One step of an iterative sequence: insert the IG, or the map's measured cloud as one cloud.
enum class MergeStep : uint8_t { kInitialGuess, kSlam };
/// What the prior strategy does with the volume a closed IG mesh encloses.
enum class EnclosedPrior : uint8_t {
  kNone,      ///< nothing
  kOccupied,  ///< a solid model (walls with their thickness): the volume is occupied
  kFree,      ///< a hollow model (a box around the room's air): the volume is free
};

struct MergeOptions {
  MergeStrategy strategy = MergeStrategy::kPrior;
  std::vector<MergeStep> sequence;  ///< kIterative: 1..32 steps
  /// kIterative, kOnline: the IG is inserted as a measurement whose end points have this occupancy
  /// probability (the paper's "IG occupancy probability"), in (0.5, 1).
  double ig_probability = 0.7;
  /// kIterative, kOnline: rays are cast from here to every IG point (free space, the map's miss
  /// probability), as when the paper inserts the IG cloud with a sensor origin; nullopt: end points only.
  /// kPrior: the voxels those rays cross (and the model does not occupy) get the free prior.
  std::optional<Eigen::Vector3f> ig_origin_map;
  /// kPrior: prior occupancy probability of the free space the model implies (see ig_origin_map), in
  /// [clamp_min, 0.5).
  double free_probability = 0.4;
  /// kPrior: prior occupancy probability of the IG's surface voxels, in (0.5, clamp_max].
  double prior_probability = 0.7;
  EnclosedPrior enclosed = EnclosedPrior::kOccupied;
  /// kPrior: prior occupancy probability of the enclosed voxels, > 0.5 for kOccupied and < 0.5 for
  /// kFree, within the map's clamping bounds.
  double enclosed_probability = 0.7;
};

/// Throws Error(kInvalidArgument, "invalid_merge") naming the bad parameter.
void Validate(const MergeOptions& options, const SensorModel& model);

/// What a merge did.
struct MergeReport {
  size_t ig_surface_voxels = 0;   ///< distinct voxels of the IG surface
  size_t ig_enclosed_voxels = 0;  ///< distinct enclosed voxels given a prior (kPrior)
  size_t ig_free_voxels = 0;      ///< voxels given the free prior (kPrior)
  size_t measurements = 0;        ///< recorded scans used
  size_t ig_insertions = 0;
  size_t slam_insertions = 0;  ///< kIterative: one-cloud insertions; kOnline/kPrior: 1 (scan by scan)
};

/// Builds the merged map from empty at `options.resolution_m` with its sensor model:
///  - kIterative: each step in order — kInitialGuess inserts the IG (ig_probability, rays from
///    ig_origin_map), kSlam inserts every measurement as one cloud (OccupancyMap::InsertAsOneCloud):
///    the paper's "final SLAM cloud", each voxel updated once per step.
///  - kOnline: the IG once, then every measurement scan by scan, as if the IG had been the map's
///    first version and the robots had streamed onto it.
///  - kPrior: the IG's voxels start at the prior log-odds (surface and, per `enclosed`, the volume
///    inside; the space between ig_origin_map and the model free), then every measurement scan by scan. The
///    IG is not evidence: it is counted once as a prior, never added to itself.
///
/// `cancelled`, if given, is polled between insertions (every step, every scan of a scan-by-scan
/// replay, every 64 Ki enclosed voxels): once it is true the build stops with
/// Error(kUnavailable, "cancelled"). One "sl" step of kIterative is one insertion, so it runs to its
/// end; EstimateMergeVoxelVisits bounds it. Thread safe for distinct inputs (pure).
[[nodiscard]] OccupancyMap BuildMerged(const OccupancyMap::Options& map_options, const InitialGuessPoints& ig,
                                       const std::vector<RecordedScan>& measurements,
                                       const MergeOptions& options, MergeReport* report = nullptr,
                                       const std::atomic<bool>* cancelled = nullptr);

/// What BuildMerged will cost, estimated before any of it runs, in voxel visits: for every
/// insertion of the IG or of the measurements, each point's ray length in voxels (|dx| + |dy| + |dz|
/// over the resolution, as a 3-D DDA steps, capped at the scan's range) plus its end point; the
/// prior's enclosed volume once per voxel. Linear in the inputs (no ray is cast). A merge runs at
/// a few 10^7 visits per second of one core (docs/operations.md).
[[nodiscard]] uint64_t EstimateMergeVoxelVisits(const OccupancyMap::Options& map_options,
                                                const InitialGuessPoints& ig,
                                                const std::vector<RecordedScan>& measurements,
                                                const MergeOptions& options);

/// Wire names: "iterative", "online", "prior"; "ig", "sl"; "none", "occupied", "free".
[[nodiscard]] const char* ToString(MergeStrategy strategy);
[[nodiscard]] const char* ToString(MergeStep step);
[[nodiscard]] const char* ToString(EnclosedPrior enclosed);
[[nodiscard]] std::optional<MergeStrategy> ParseMergeStrategy(const std::string& name);
[[nodiscard]] std::optional<MergeStep> ParseMergeStep(const std::string& name);
[[nodiscard]] std::optional<EnclosedPrior> ParseEnclosedPrior(const std::string& name);

}  // namespace mapfuse::core
