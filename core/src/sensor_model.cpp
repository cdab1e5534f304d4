#include "mapfuse/core/sensor_model.h"

#include <octomap/octomap_utils.h>

#include <cmath>
#include <string>

#include "mapfuse/core/error.h"

namespace mapfuse::core {
namespace {
void Check(bool ok, const char* field, const std::string& rule, double value) {
  if (!ok) {
    ThrowInvalid("invalid_sensor_model",
                 std::string("sensor_model.") + field + " must be " + rule + " (got " + std::to_string(value) + ")");
  }
}
}  // namespace

void Validate(const SensorModel& m) {
  const double values[] = {m.prob_hit, m.prob_miss, m.clamp_min, m.clamp_max, m.occupancy_threshold};
  for (double v : values) {
    if (!std::isfinite(v)) ThrowInvalid("invalid_sensor_model", "sensor_model values must be finite numbers");
  }
  Check(m.prob_hit > 0.5 && m.prob_hit < 1.0, "prob_hit", "in (0.5, 1)", m.prob_hit);
  Check(m.prob_miss > 0.0 && m.prob_miss < 0.5, "prob_miss", "in (0, 0.5)", m.prob_miss);
  Check(m.occupancy_threshold > 0.0 && m.occupancy_threshold < 1.0, "occupancy_threshold", "in (0, 1)",
        m.occupancy_threshold);
  Check(m.clamp_min > 0.0 && m.clamp_min < m.occupancy_threshold, "clamp_min", "in (0, occupancy_threshold)",
        m.clamp_min);
  Check(m.clamp_max > m.occupancy_threshold && m.clamp_max < 1.0, "clamp_max", "in (occupancy_threshold, 1)",
        m.clamp_max);
}

float LogOdds(double probability) { return octomap::logodds(probability); }

double Probability(float log_odds) { return octomap::probability(log_odds); }

}  // namespace mapfuse::core
