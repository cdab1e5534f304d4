#include "mapfuse/core/merge.h"

#include <algorithm>
#include <cmath>
#include <limits>

#include "mapfuse/core/error.h"

namespace mapfuse::core {
namespace {

// The initial guess's surface as a record seen from `origin` (replayed like a scan).
RecordedScan SurfaceRecord(const Eigen::Vector3f& origin, const std::vector<uint64_t>& surface) {
  RecordedScan scan;
  scan.origin_map = origin;
  scan.endpoints = surface;
  return scan;
}

[[noreturn]] void Bad(const std::string& message) { ThrowInvalid("invalid_merge", message); }

bool InOpen(double p, double lo, double hi) { return std::isfinite(p) && p > lo && p < hi; }

void ThrowIfCancelled(const std::atomic<bool>* cancelled) {
  if (cancelled != nullptr && cancelled->load(std::memory_order_relaxed)) {
    throw Error(ErrorCode::kUnavailable, "cancelled", "the merge was cancelled");
  }
}

/// Sum over `endpoints` (voxel centres) of the DDA steps from `origin` (end point included), each
/// ray capped at `max_range_m` when that is > 0.
double RayVisits(const OccupancyMap& scratch, const Eigen::Vector3f& origin, double max_range_m,
                 const std::vector<uint64_t>& endpoints) {
  const double resolution = scratch.options().resolution_m;
  double visits = 0;
  for (uint64_t code : endpoints) {
    const Eigen::Vector3f d = scratch.VoxelCentre(code) - origin;
    double l1 = std::abs(d.x()) + std::abs(d.y()) + std::abs(d.z());
    // The L1 length of a ray capped at max_range_m (Euclidean) shrinks in proportion.
    if (max_range_m > 0) {
      const double l2 = d.cast<double>().norm();
      if (l2 > max_range_m) l1 *= max_range_m / l2;
    }
    visits += l1 / resolution + 1.0;
  }
  return visits;
}

}  // namespace

void Validate(const MergeOptions& o, const SensorModel& model) {
  switch (o.strategy) {
    case MergeStrategy::kIterative:
      if (o.sequence.empty() || o.sequence.size() > 32) Bad("sequence must have 1 to 32 steps");
      [[fallthrough]];
    case MergeStrategy::kOnline:
      if (!InOpen(o.ig_probability, 0.5, 1.0)) Bad("ig_probability must be in (0.5, 1)");
      if (o.ig_origin_map && !o.ig_origin_map->allFinite()) Bad("ig_origin must be finite");
      break;
    case MergeStrategy::kPrior:
      if (!(InOpen(o.prior_probability, 0.5, 1.0) && o.prior_probability <= model.clamp_max)) {
        Bad("prior_probability must be in (0.5, clamp_max = " + std::to_string(model.clamp_max) + "]");
      }
      if (o.enclosed == EnclosedPrior::kOccupied &&
          !(InOpen(o.enclosed_probability, 0.5, 1.0) && o.enclosed_probability <= model.clamp_max)) {
        Bad("enclosed_probability must be in (0.5, clamp_max] for an occupied enclosed volume");
      }
      if (o.enclosed == EnclosedPrior::kFree &&
          !(InOpen(o.enclosed_probability, 0.0, 0.5) && o.enclosed_probability >= model.clamp_min)) {
        Bad("enclosed_probability must be in [clamp_min = " + std::to_string(model.clamp_min) +
            ", 0.5) for a free enclosed volume");
      }
      if (!(InOpen(o.free_probability, 0.0, 0.5) && o.free_probability >= model.clamp_min)) {
        Bad("free_probability must be in [clamp_min, 0.5)");
      }
      if (o.ig_origin_map && !o.ig_origin_map->allFinite()) Bad("ig_origin must be finite");
      break;
  }
}

uint64_t EstimateMergeVoxelVisits(const OccupancyMap::Options& map_options, const InitialGuessPoints& ig,
                                  const std::vector<RecordedScan>& measurements,
                                  const MergeOptions& options) {
  const OccupancyMap scratch(map_options);
  double log_visits = 0;
  for (const RecordedScan& scan : measurements) {
    log_visits += RayVisits(scratch, scan.origin_map, scan.max_range_m, scan.endpoints);
  }
  const std::vector<uint64_t> surface = scratch.VoxelCodes(ig.surface_map);
  const double ig_visits = options.ig_origin_map ? RayVisits(scratch, *options.ig_origin_map, -1.0, surface)
                                                 : static_cast<double>(surface.size());
  double total = 0;
  switch (options.strategy) {
    case MergeStrategy::kIterative:
      for (MergeStep step : options.sequence)
        total += step == MergeStep::kInitialGuess ? ig_visits : log_visits;
      break;
    case MergeStrategy::kOnline:
      total = ig_visits + log_visits;
      break;
    case MergeStrategy::kPrior:
      total = ig_visits + log_visits;
      if (options.enclosed != EnclosedPrior::kNone) total += static_cast<double>(ig.enclosed_map.size());
      break;
  }
  return total >= 1.8e19 ? std::numeric_limits<uint64_t>::max() : static_cast<uint64_t>(total);
}

OccupancyMap BuildMerged(const OccupancyMap::Options& map_options, const InitialGuessPoints& ig,
                         const std::vector<RecordedScan>& measurements, const MergeOptions& options,
                         MergeReport* report, const std::atomic<bool>* cancelled) {
  Validate(options, map_options.sensor_model);
  ThrowIfCancelled(cancelled);
  OccupancyMap map(map_options);
  MergeReport r;
  r.measurements = measurements.size();
  const std::vector<uint64_t> surface = map.VoxelCodes(ig.surface_map);
  r.ig_surface_voxels = surface.size();
  const UpdateWeights ig_weights{LogOdds(options.ig_probability),
                                 LogOdds(map_options.sensor_model.prob_miss)};

  auto insert_ig = [&] {
    ThrowIfCancelled(cancelled);
    ++r.ig_insertions;
    if (options.ig_origin_map) {
      map.Replay(SurfaceRecord(*options.ig_origin_map, surface), ig_weights);
    } else {
      map.UpdateVoxels(ig.surface_map, ig_weights.hit, {}, 0.0f);
    }
  };
  auto replay_all = [&] {
    ++r.slam_insertions;
    // Exactly Replay of each in order; the next scans' ray casting overlaps this one's tree update.
    ReplayInOrder(map, measurements, [&] { ThrowIfCancelled(cancelled); });
  };

  switch (options.strategy) {
    case MergeStrategy::kIterative:
      for (MergeStep step : options.sequence) {
        if (step == MergeStep::kInitialGuess) {
          insert_ig();
        } else {
          ThrowIfCancelled(cancelled);
          ++r.slam_insertions;
          map.InsertAsOneCloud(measurements);
        }
      }
      break;
    case MergeStrategy::kOnline:
      insert_ig();
      replay_all();
      break;
    case MergeStrategy::kPrior: {
      const float surface_prior = LogOdds(options.prior_probability);
      const float enclosed_prior = LogOdds(options.enclosed_probability);
      const float free_prior = LogOdds(options.free_probability);
      // Surface voxels at the surface prior and, with an origin, the space the rays from it to the
      // surface cross at the free prior (occupied wins): one update of the empty map sets both.
      if (options.ig_origin_map) {
        map.Replay(SurfaceRecord(*options.ig_origin_map, surface),
                   UpdateWeights{surface_prior, free_prior});
      } else {
        map.UpdateVoxels(ig.surface_map, surface_prior, {}, 0.0f);
      }
      // The enclosed volume is set to its prior where it is still unknown or only crossed by a ray
      // (rays to a solid's outer faces cross it); surface voxels keep theirs.
      if (options.enclosed != EnclosedPrior::kNone) {
        Points3f unknown, crossed;
        const OccupancyMap& view = map;
        size_t visited = 0;
        for (uint64_t c : map.VoxelCodes(ig.enclosed_map)) {
          if ((++visited & 0xffff) == 0) ThrowIfCancelled(cancelled);
          const Eigen::Vector3f centre = map.VoxelCentre(c);
          const VoxelState state = view.QueryPoint(centre.cast<double>()).state;
          if (state == VoxelState::kUnknown) unknown.push_back(centre);
          if (state == VoxelState::kFree) crossed.push_back(centre);
        }
        r.ig_enclosed_voxels = unknown.size() + crossed.size();
        // UpdateVoxels adds: the first set gets its value, the second the difference to its free prior.
        map.UpdateVoxels(unknown, enclosed_prior, {}, 0.0f);
        map.UpdateVoxels(crossed, enclosed_prior - free_prior, {}, 0.0f);
      }
      {
        std::vector<LeafInfo> leaves;
        const Box3d all{Eigen::Vector3d::Constant(-1e9), Eigen::Vector3d::Constant(1e9)};
        static_cast<const OccupancyMap&>(map).LeavesInBox(all, VoxelState::kFree,
                                                          std::numeric_limits<size_t>::max(), leaves);
        for (const LeafInfo& leaf : leaves) r.ig_free_voxels += size_t{1} << (3 * (kTreeDepth - leaf.depth));
      }
      replay_all();
      break;
    }
  }
  ThrowIfCancelled(cancelled);
  if (report != nullptr) *report = r;
  return map;
}

const char* ToString(MergeStrategy s) {
  switch (s) {
    case MergeStrategy::kIterative:
      return "iterative";
    case MergeStrategy::kOnline:
      return "online";
    case MergeStrategy::kPrior:
      return "prior";
  }
  return "?";
}
const char* ToString(MergeStep s) { return s == MergeStep::kInitialGuess ? "ig" : "sl"; }
const char* ToString(EnclosedPrior e) {
  switch (e) {
    case EnclosedPrior::kNone:
      return "none";
    case EnclosedPrior::kOccupied:
      return "occupied";
    case EnclosedPrior::kFree:
      return "free";
  }
  return "?";
}
std::optional<MergeStrategy> ParseMergeStrategy(const std::string& n) {
  if (n == "iterative") return MergeStrategy::kIterative;
  if (n == "online") return MergeStrategy::kOnline;
  if (n == "prior") return MergeStrategy::kPrior;
  return std::nullopt;
}
std::optional<MergeStep> ParseMergeStep(const std::string& n) {
  if (n == "ig") return MergeStep::kInitialGuess;
  if (n == "sl") return MergeStep::kSlam;
  return std::nullopt;
}
std::optional<EnclosedPrior> ParseEnclosedPrior(const std::string& n) {
  if (n == "none") return EnclosedPrior::kNone;
  if (n == "occupied") return EnclosedPrior::kOccupied;
  if (n == "free") return EnclosedPrior::kFree;
  return std::nullopt;
}

}  // namespace mapfuse::core
