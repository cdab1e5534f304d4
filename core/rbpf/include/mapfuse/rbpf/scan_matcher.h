// GMapping's scan matcher (Grisetti et al. 2007, section IV; gmapping's scanmatcher.cpp): a score and
// a likelihood of a scan against a grid at a pose, from the distance of each beam end to the nearest
// occupied cell in a small kernel around it, and hill climbing on the score; then a point-to-line
// Gauss-Newton refinement on the walls (as PL-ICP, Censi 2008).
#pragma once

#include "mapfuse/rbpf/grid.h"
#include "mapfuse/rbpf/options.h"
#include "mapfuse/rbpf/pose2.h"
#include "mapfuse/rbpf/scan.h"

namespace mapfuse::rbpf {

/// Score and log-likelihood of one scan at one pose.
struct ScanFit {
  double score = 0.0;           ///< sum over used beams of exp(-d^2 / (2 sigma^2)), in [0, used beams]
  double log_likelihood = 0.0;  ///< sum over used beams of -d^2 / (2 lsigma^2), d capped at the kernel
  int matched_beams = 0;        ///< used beams that found an occupied cell in their kernel
};

/// Result of a hill climbing.
struct ScanMatch {
  Pose2 T_map_base;
  ScanFit fit;
  int evaluations = 0;
};

/// Matches scans of the base's laser (T_base_laser of RbpfOptions) against grids. Thread safe
/// (const; no state besides the options).
class ScanMatcher {
 public:
  explicit ScanMatcher(const RbpfOptions& options);

  /// The fit of `scan` taken with the base at T_map_base.
  [[nodiscard]] ScanFit Fit(const TiledGrid& grid, const PreparedScan& scan, const Pose2& T_map_base) const;

  /// Fit(...).log_likelihood without the score (cheaper).
  [[nodiscard]] double LogLikelihood(const TiledGrid& grid, const PreparedScan& scan,
                                     const Pose2& T_map_base) const;

  /// Hill climbing from `T_map_base_guess`: first the heading pre-search (rotation_presearch_steps),
  /// then six moves (+-x, +-y, +-theta) by the current steps, the best improving one taken, steps halved
  /// when none improves (matcher.refinements times), at most matcher.max_iterations fits; then the
  /// point-to-line refinement (icp_iterations), kept if it stays within one climbing step.
  [[nodiscard]] ScanMatch Match(const TiledGrid& grid, const PreparedScan& scan,
                                const Pose2& T_map_base_guess) const;

 private:
  /// The refinement of a pose (icp_iterations Gauss-Newton steps); returns the pose it ends at.
  [[nodiscard]] Pose2 Refine(const TiledGrid& grid, const PreparedScan& scan, const Pose2& T_map_base) const;
  template <bool kScore>
  [[nodiscard]] ScanFit FitImpl(const TiledGrid& grid, const PreparedScan& scan,
                                const Pose2& T_map_base) const;

  ScanMatcherOptions options_;
  double resolution_m_;
  Pose2 T_base_laser_;
};

}  // namespace mapfuse::rbpf
