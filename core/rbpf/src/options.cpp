#include "mapfuse/rbpf/options.h"

#include <cmath>
#include <string>

#include "mapfuse/core/error.h"

namespace mapfuse::rbpf {
namespace {

[[noreturn]] void Bad(const std::string& message) { core::ThrowInvalid("invalid_rbpf_options", message); }

void Finite(double v, const char* name) {
  if (!std::isfinite(v)) Bad(std::string(name) + " must be finite");
}
void AtLeast(double v, double min, const char* name) {
  Finite(v, name);
  if (v < min) Bad(std::string(name) + " must be >= " + std::to_string(min));
}
void Positive(double v, const char* name) {
  Finite(v, name);
  if (v <= 0.0) Bad(std::string(name) + " must be > 0");
}
void InRange(double v, double min, double max, const char* name) {
  Finite(v, name);
  if (v < min || v > max)
    Bad(std::string(name) + " must be in [" + std::to_string(min) + ", " + std::to_string(max) + "]");
}
void IntRange(int v, int min, int max, const char* name) {
  if (v < min || v > max)
    Bad(std::string(name) + " must be in [" + std::to_string(min) + ", " + std::to_string(max) + "]");
}

}  // namespace

void Validate(const RbpfOptions& o) {
  IntRange(o.particles, 1, 10000, "particles");
  InRange(o.resolution_m, 0.005, 1.0, "resolution_m");
  AtLeast(o.motion.alpha1, 0.0, "motion.alpha1");
  AtLeast(o.motion.alpha2, 0.0, "motion.alpha2");
  AtLeast(o.motion.alpha3, 0.0, "motion.alpha3");
  AtLeast(o.motion.alpha4, 0.0, "motion.alpha4");
  AtLeast(o.motion.min_sigma_trans_m, 0.0, "motion.min_sigma_trans_m");
  AtLeast(o.motion.min_sigma_rot_rad, 0.0, "motion.min_sigma_rot_rad");
  const ScanMatcherOptions& m = o.matcher;
  Positive(m.linear_step_m, "matcher.linear_step_m");
  Positive(m.angular_step_rad, "matcher.angular_step_rad");
  IntRange(m.refinements, 0, 20, "matcher.refinements");
  IntRange(m.max_iterations, 1, 10000, "matcher.max_iterations");
  IntRange(m.rotation_presearch_steps, 0, 10, "matcher.rotation_presearch_steps");
  IntRange(m.icp_iterations, 0, 20, "matcher.icp_iterations");
  IntRange(m.kernel_size, 0, 5, "matcher.kernel_size");
  Finite(m.unmatched_log_likelihood, "matcher.unmatched_log_likelihood");
  if (m.unmatched_log_likelihood >= 0.0) Bad("matcher.unmatched_log_likelihood must be < 0");
  Positive(m.sigma_m, "matcher.sigma_m");
  Positive(m.likelihood_sigma_m, "matcher.likelihood_sigma_m");
  IntRange(m.skip_beams, 0, 100, "matcher.skip_beams");
  IntRange(m.likelihood_skip_beams, 0, 100, "matcher.likelihood_skip_beams");
  AtLeast(m.min_score, 0.0, "matcher.min_score");
  InRange(m.likelihood_gain, 1e-6, 1.0, "matcher.likelihood_gain");
  Positive(m.proposal_delta_m, "matcher.proposal_delta_m");
  Positive(m.proposal_delta_rad, "matcher.proposal_delta_rad");
  AtLeast(o.linear_update_m, 0.0, "linear_update_m");
  AtLeast(o.angular_update_rad, 0.0, "angular_update_rad");
  InRange(o.resample_threshold, 0.0, 1.0, "resample_threshold");
  InRange(o.observation_gain, 1.0, 1e6, "observation_gain");
  Positive(o.match_gate_sigma, "match_gate_sigma");
  Positive(o.max_usable_range_m, "max_usable_range_m");
  Positive(o.max_range_m, "max_range_m");
  if (o.no_return != NoReturnPolicy::kSkip && o.no_return != NoReturnPolicy::kClearToUsableRange)
    Bad("no_return is not a policy");
  Positive(o.log_odds_hit, "log_odds_hit");
  Finite(o.log_odds_miss, "log_odds_miss");
  if (o.log_odds_miss >= 0.0) Bad("log_odds_miss must be < 0");
  Finite(o.log_odds_min, "log_odds_min");
  if (o.log_odds_min >= 0.0) Bad("log_odds_min must be < 0");
  Positive(o.log_odds_max, "log_odds_max");
  if (!IsFinite(o.T_base_laser)) Bad("T_base_laser must be finite");
  Positive(o.max_odometry_step_m, "max_odometry_step_m");
  AtLeast(o.correction_tolerance_m, 0.0, "correction_tolerance_m");
  AtLeast(o.correction_tolerance_rad, 0.0, "correction_tolerance_rad");
}

}  // namespace mapfuse::rbpf
