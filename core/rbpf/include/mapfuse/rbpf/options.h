// Options of the Rao-Blackwellized particle filter (docs/rbpf.md). Defaults follow GMapping's
// (Grisetti, Stachniss, Burgard 2007) where it has the same knob, under the same name in snake_case.
#pragma once

#include <cstdint>

#include "mapfuse/rbpf/pose2.h"

namespace mapfuse::rbpf {

/// What a beam with no return (a range at or over the scan's range_max, or over max_range_m) does.
enum class NoReturnPolicy {
  kSkip,                ///< ignored by the map and the matcher (GMapping's behaviour)
  kClearToUsableRange,  ///< clears cells along the beam up to max_usable_range_m, marks no hit
};

/// The odometry motion model of Thrun, Burgard, Fox, "Probabilistic Robotics" (table 5.6): an
/// increment is rot1, trans, rot2, each perturbed by zero-mean Gaussian noise of variance
///   rot1, rot2: alpha1 * rot^2 + alpha2 * trans^2,   trans: alpha3 * trans^2 + alpha4 * (rot1^2 + rot2^2).
struct MotionModelOptions {
  double alpha1 = 0.005;   ///< rad^2 / rad^2: rotation noise from rotation; >= 0 (7 %)
  double alpha2 = 0.0015;  ///< rad^2 / m^2: rotation noise from translation; >= 0 (2.2 deg/m)
  double alpha3 = 0.003;   ///< m^2 / m^2: translation noise from translation; >= 0 (5.5 %)
  double alpha4 = 0.001;   ///< m^2 / rad^2: translation noise from rotation; >= 0
  /// Floors of the standard deviations so that a standing robot still spreads a little; >= 0.
  double min_sigma_trans_m = 0.005;
  double min_sigma_rot_rad = 0.005;
};

/// The scan matcher (GMapping's ScanMatcher): hill climbing on a score that, for each beam end,
/// looks in a (2k+1)^2 kernel of cells for the nearest mean hit point d of an occupied cell whose cell
/// one step back along the beam (-dir * sqrt(2) rounded to whole cells, as GMapping) is not occupied,
/// and adds exp(-d^2 / (2 sigma^2)). GMapping writes
/// exp(-d^2 / sigma) with sigma = 0.05 and -d^2 / lsigma with lsigma = 0.075; the defaults here are the
/// same functions (sigma_m = sqrt(0.05 / 2), likelihood_sigma_m = sqrt(0.075 / 2)).
struct ScanMatcherOptions {
  double linear_step_m = 0.05;     ///< first step of the hill climbing in x and y; > 0
  double angular_step_rad = 0.05;  ///< first step in theta; > 0
  int refinements = 2;             ///< the steps are halved this many times when no move improves; [0, 20]
  int max_iterations = 100;        ///< score evaluations of a match at most; [1, 10000]
  /// Before the climb, headings start +- i * angular_step_rad / 2 for i = 1..n are tried at the start
  /// position (a heading error otherwise sends the climb to a translation that makes up for it). [0, 10]
  int rotation_presearch_steps = 2;
  /// After the climb, at most this many Gauss-Newton steps that align the beam ends with the mean hit
  /// points the kernel search pairs them with, along the normal of the wall the neighbouring surface
  /// cells' mean hit points form (point to line; pairs where they form no line are left out). The
  /// climb's score is flat below a centimetre; this gives the sub-cell pose. Kept only if it moved less
  /// than linear_step_m and angular_step_rad from the climb's pose. [0, 20]
  int icp_iterations = 5;
  int kernel_size = 1;                ///< k of the (2k+1)^2 search kernel, in cells; [0, 5]
  double sigma_m = 0.158;             ///< width of the score's Gaussian; > 0
  double likelihood_sigma_m = 0.194;  ///< width of the likelihood's Gaussian per beam; > 0
  /// Log-likelihood of a beam that found no occupied cell in its kernel (GMapping: -0.5 / lsigma); < 0.
  double unmatched_log_likelihood = -6.67;
  int skip_beams = 1;  ///< use every (skip+1)-th beam for matching (score and ICP); [0, 100]
  /// Every (n+1)-th beam for the likelihood (the 27 proposal points and the weights; GMapping's lskip). [0,
  /// 100]
  int likelihood_skip_beams = 1;
  /// Below this score (sum over used beams, in [0, used beams]) the match failed: the pose comes from the
  /// motion model and the weight from the scan likelihood there. GMapping's minimumScore.
  double min_score = 20.0;
  /// Gain on the scan log-likelihood in the proposal (the Gaussian fit and the fallback weight); below
  /// 1 widens the proposal for beams that are not independent. In (0, 1].
  double likelihood_gain = 1.0;
  /// The K points of the Gaussian fit around the match: a 3x3x3 grid with these spacings.
  double proposal_delta_m = 0.01;     ///< > 0 (GMapping's llsamplestep)
  double proposal_delta_rad = 0.005;  ///< > 0 (GMapping's lasamplestep)
};

/// All options of one filter. Units are in the names.
struct RbpfOptions {
  int particles = 30;          ///< [1, 10000]
  double resolution_m = 0.05;  ///< grid cell side; [0.005, 1]
  MotionModelOptions motion;
  ScanMatcherOptions matcher;
  /// The filter updates only after the robot moved this far or turned this much since the last update
  /// (GMapping's linearUpdate / angularUpdate); either at 0 = every scan. >= 0.
  double linear_update_m = 0.5;
  double angular_update_rad = 0.25;
  /// A match further than this many standard deviations (Mahalanobis, in the motion model's 3D
  /// Gaussian) from the odometry's prediction is taken as failed: along a corridor the score is flat and
  /// the climb can slide by tens of centimetres. > 0; large values turn the gate off.
  double match_gate_sigma = 8.0;
  /// false (GMapping's code): a matched particle takes the refined match as its pose. true (the paper's
  /// eq. 9-11): it draws its pose from N(mu, Sigma) of the K points. The weight (eta) is the same.
  bool sample_proposal = true;
  /// Resample when N_eff < resample_threshold * particles (GMapping's resampleThreshold); [0, 1].
  double resample_threshold = 0.5;
  /// GMapping's obsSigmaGain: the normalised weights are exp((log w - max log w) / (observation_gain *
  /// particles)), which keeps a few dozen dependent beams from making the weights collapse at every
  /// update (and the filter resample away its diversity). The best particle is the one of highest
  /// log w whatever the gain. [1, 1e6].
  double observation_gain = 3.0;
  /// Ranges beyond it are cut to it: cells along the beam are cleared, no hit is marked, the matcher
  /// ignores the beam (GMapping's maxUrange). > 0.
  double max_usable_range_m = 30.0;
  /// Ranges at or beyond it are no return whatever the scan's range_max says (GMapping's maxRange);
  /// > 0. The effective no-return limit is min(max_range_m, scan.range_max).
  double max_range_m = 80.0;
  NoReturnPolicy no_return = NoReturnPolicy::kSkip;
  /// Log-odds added to a cell per hit / per pass of a beam, and the clamp (in log-odds).
  double log_odds_hit = 0.85;   ///< > 0 (p = 0.7)
  double log_odds_miss = -0.4;  ///< < 0 (p = 0.4)
  double log_odds_min = -4.0;   ///< < 0
  double log_odds_max = 4.0;    ///< > 0
  /// The laser in the robot's base frame (the session's T_base_sensor, flattened to the plane).
  Pose2 T_base_laser{};
  /// An odometry increment between two consecutive scans longer than this is refused as a jump
  /// (Error "rbpf_odometry_jump"); > 0.
  double max_odometry_step_m = 10.0;
  /// Process() reports trajectory_changed when a pose of the best trajectory moved by more than
  /// these against the trajectory reported before. >= 0.
  double correction_tolerance_m = 0.02;
  double correction_tolerance_rad = 0.01;
  uint64_t seed = 1;  ///< the filter's only source of randomness (std::mt19937_64)
};

/// Throws core::Error(kInvalidArgument, "invalid_rbpf_options") naming the first bad field
/// (e.g. "matcher.kernel_size must be in [0, 5]"). Non-finite values are bad.
void Validate(const RbpfOptions& options);

}  // namespace mapfuse::rbpf
