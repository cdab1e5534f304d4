// Occupancy sensor model: the inverse sensor model probabilities and clamping bounds of OctoMap.
#pragma once

namespace mapfuse::core {

/// Probabilities (not log-odds) of the occupancy update, OctoMap's defaults.
struct SensorModel {
  double prob_hit = 0.7;             ///< P(occupied | end point in voxel), in (0.5, 1)
  double prob_miss = 0.4;            ///< P(occupied | ray passes through), in (0, 0.5)
  double clamp_min = 0.1192;         ///< lower clamping bound, in (0, occupancy_threshold)
  double clamp_max = 0.971;          ///< upper clamping bound, in (occupancy_threshold, 1)
  double occupancy_threshold = 0.5;  ///< a voxel is occupied when P >= threshold (OctoMap), in (0, 1)

  bool operator==(const SensorModel&) const = default;
};

/// Throws core::Error (kInvalidArgument, reason "invalid_sensor_model") naming the bad field.
void Validate(const SensorModel& model);

/// Log-odds of a probability, as OctoMap computes it (float).
[[nodiscard]] float LogOdds(double probability);

/// Probability of a log-odds value, as OctoMap computes it.
[[nodiscard]] double Probability(float log_odds);

}  // namespace mapfuse::core
