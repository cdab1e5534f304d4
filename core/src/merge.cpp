#include "mapfuse/core/merge.h"

#include <algorithm>
#include <cmath>
#include <limits>

#include "mapfuse/core/error.h"

namespace mapfuse::core {
namespace {

[[noreturn]] void Bad(const std::string& message) { ThrowInvalid("invalid_merge", message); }

bool InOpen(double p, double lo, double hi) { return std::isfinite(p) && p > lo && p < hi; }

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

OccupancyMap BuildMerged(const OccupancyMap::Options& map_options, const InitialGuessPoints& ig,
                         const std::vector<RecordedScan>& measurements, const MergeOptions& options,
                         MergeReport* report) {
  Validate(options, map_options.sensor_model);
  OccupancyMap map(map_options);
  MergeReport r;
  r.measurements = measurements.size();
  const std::vector<uint64_t> surface = map.VoxelCodes(ig.surface_map);
  r.ig_surface_voxels = surface.size();
  const UpdateWeights ig_weights{LogOdds(options.ig_probability), LogOdds(map_options.sensor_model.prob_miss)};

  auto insert_ig = [&] {
    ++r.ig_insertions;
    if (options.ig_origin_map) {
      map.Replay(RecordedScan{*options.ig_origin_map, -1.0, surface}, ig_weights);
    } else {
      map.UpdateVoxels(ig.surface_map, ig_weights.hit, {}, 0.0f);
    }
  };
  auto replay_all = [&] {
    ++r.slam_insertions;
    for (const RecordedScan& scan : measurements) map.Replay(scan);
  };

  switch (options.strategy) {
    case MergeStrategy::kIterative:
      for (MergeStep step : options.sequence) {
        if (step == MergeStep::kInitialGuess) {
          insert_ig();
        } else {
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
      std::vector<uint64_t> enclosed = options.enclosed != EnclosedPrior::kNone ? map.VoxelCodes(ig.enclosed_map)
                                                                               : std::vector<uint64_t>{};
      // The free space the model implies: what rays from ig_origin to its surface cross, less what
      // the model itself occupies (surface, and a solid's volume, which rays to outer faces cross).
      Points3f free_space;
      if (options.ig_origin_map) {
        OccupancyMap rays(map_options);
        rays.Replay(RecordedScan{*options.ig_origin_map, -1.0, surface}, UpdateWeights{1.0f, -1.0f});
        std::vector<LeafInfo> leaves;
        const Box3d all{Eigen::Vector3d::Constant(-1e9), Eigen::Vector3d::Constant(1e9)};
        rays.LeavesInBox(all, VoxelState::kFree, std::numeric_limits<size_t>::max(), leaves);
        const double res = map_options.resolution_m;
        for (const LeafInfo& leaf : leaves) {
          const auto n = std::max<int64_t>(1, std::llround(leaf.size_m / res));
          const Eigen::Vector3d first = leaf.center_map - Eigen::Vector3d::Constant(leaf.size_m / 2 - res / 2);
          for (int64_t i = 0; i < n; ++i) {
            for (int64_t j = 0; j < n; ++j) {
              for (int64_t k = 0; k < n; ++k) free_space.push_back((first + res * Eigen::Vector3d(i, j, k)).cast<float>());
            }
          }
        }
        if (options.enclosed == EnclosedPrior::kOccupied && !enclosed.empty()) {
          const std::vector<uint64_t> codes = map.VoxelCodes(free_space);
          Points3f kept;
          for (uint64_t c : codes) {
            if (!std::binary_search(enclosed.begin(), enclosed.end(), c)) kept.push_back(map.VoxelCentre(c));
          }
          free_space.swap(kept);
        }
      }
      if (options.enclosed == EnclosedPrior::kFree) {
        for (uint64_t c : enclosed) free_space.push_back(map.VoxelCentre(c));
      }
      // Surface first, with the free space (occupied wins where both apply).
      const float free_prior =
          options.enclosed == EnclosedPrior::kFree ? enclosed_prior : LogOdds(options.free_probability);
      map.UpdateVoxels(ig.surface_map, surface_prior, free_space, free_prior);
      r.ig_free_voxels = map.VoxelCodes(free_space).size();
      if (options.enclosed == EnclosedPrior::kOccupied) {
        Points3f inside_only;
        const OccupancyMap& view = map;
        for (uint64_t c : enclosed) {
          const Eigen::Vector3f centre = map.VoxelCentre(c);
          if (view.QueryPoint(centre.cast<double>()).state == VoxelState::kUnknown) inside_only.push_back(centre);
        }
        r.ig_enclosed_voxels = inside_only.size();
        map.UpdateVoxels(inside_only, enclosed_prior, {}, 0.0f);
      } else if (options.enclosed == EnclosedPrior::kFree) {
        r.ig_enclosed_voxels = enclosed.size();
      }
      replay_all();
      break;
    }
  }
  if (report != nullptr) *report = r;
  return map;
}

const char* ToString(MergeStrategy s) {
  switch (s) {
    case MergeStrategy::kIterative: return "iterative";
    case MergeStrategy::kOnline: return "online";
    case MergeStrategy::kPrior: return "prior";
  }
  return "?";
}
const char* ToString(MergeStep s) { return s == MergeStep::kInitialGuess ? "ig" : "sl"; }
const char* ToString(EnclosedPrior e) {
  switch (e) {
    case EnclosedPrior::kNone: return "none";
    case EnclosedPrior::kOccupied: return "occupied";
    case EnclosedPrior::kFree: return "free";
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
