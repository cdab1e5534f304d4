// The filter of Grisetti, Stachniss, Burgard 2007 (see rbpf.h). The proposal of section IV: per
// particle, the odometry's prediction is the start of a scan match on the particle's own grid; the
// likelihood times the motion density is evaluated at K = 27 points around the match (a 3x3x3 grid,
// proposal_delta_m/_rad apart), and eq. 9-11 give the Gaussian's mean, covariance and normaliser eta,
// which becomes the weight factor (eta also carries the sample points' cell volume so that it
// estimates the same integral as the fallback's single likelihood). Resampling follows section V
// (N_eff, low-variance), and scans are integrated after resampling, as GMapping does, so only
// survivors pay for the map update.
#include "mapfuse/rbpf/rbpf.h"

#include <Eigen/Cholesky>
#include <Eigen/Core>
#include <algorithm>
#include <cmath>
#include <limits>
#include <unordered_set>

#include "mapfuse/core/error.h"

namespace mapfuse::rbpf {

/// A trajectory tree node: the particle's pose at one update. Lineages share their common past.
struct Rbpf::Node {
  Pose2 T_map_base;
  size_t scan_index = 0;
  std::shared_ptr<Node> parent;

  Node(const Pose2& pose, size_t index, std::shared_ptr<Node> up)
      : T_map_base(pose), scan_index(index), parent(std::move(up)) {}
  Node(const Node&) = delete;
  Node& operator=(const Node&) = delete;
  // Iterative: a chain of thousands of nodes that dies at once would recurse that deep otherwise.
  ~Node() {
    std::shared_ptr<Node> up = std::move(parent);
    while (up && up.use_count() == 1) up = std::move(up->parent);
  }
};

struct Rbpf::Particle {
  Pose2 T_map_base;
  TiledGrid grid;
  double log_weight = 0.0;
  std::shared_ptr<Node> node;
};

Rbpf::Rbpf(const RbpfOptions& options, const Pose2& T_map_base_initial)
    : options_((Validate(options), options)),
      motion_(options.motion),
      matcher_(options),
      rng_(options.seed),
      initial_(T_map_base_initial) {
  if (!IsFinite(T_map_base_initial))
    core::ThrowInvalid("invalid_rbpf_options", "initial pose must be finite");
  initial_.theta_rad = NormalizeAngle(initial_.theta_rad);
}

Rbpf::~Rbpf() = default;
Rbpf::Rbpf(Rbpf&&) noexcept = default;
Rbpf& Rbpf::operator=(Rbpf&&) noexcept = default;

UpdateResult Rbpf::Process(const Odometry2& odom, const LaserScan2& scan) {
  // Every check before any change, so that a refused input leaves the filter as it was.
  CheckScanGeometry(scan.scan);
  if (have_geometry_ && (scan.scan.ranges.size() != beam_count_ || scan.scan.angle_min != angle_min_ ||
                         scan.scan.angle_increment != angle_increment_)) {
    core::ThrowInvalid("rbpf_beam_count", "scan has " + std::to_string(scan.scan.ranges.size()) +
                                              " beams or other angles; the sensor's first scan had " +
                                              std::to_string(beam_count_));
  }
  if (!IsFinite(odom.T_odom_base))
    core::ThrowInvalid("rbpf_invalid_odometry", "odometry pose must be finite");
  if (!scans_.empty()) {
    if (scan.stamp_ns < scans_.back().stamp_ns || odom.stamp_ns < odom_stamp_ns_) {
      core::ThrowInvalid("rbpf_out_of_order", "scan or odometry stamp is older than the previous one");
    }
    const double step = std::hypot(odom.T_odom_base.x_m - scans_.back().odom.x_m,
                                   odom.T_odom_base.y_m - scans_.back().odom.y_m);
    if (step > options_.max_odometry_step_m) {
      core::ThrowInvalid("rbpf_odometry_jump", "odometry moved " + std::to_string(step) +
                                                   " m since the previous scan (max_odometry_step_m " +
                                                   std::to_string(options_.max_odometry_step_m) + ")");
    }
  }

  const PreparedScan prepared = PrepareScan(scan.scan, options_);
  Pose2 odom_pose = odom.T_odom_base;
  odom_pose.theta_rad = NormalizeAngle(odom_pose.theta_rad);
  UpdateResult result;
  result.scan_index = scans_.size();
  if (!scans_.empty()) {
    const Pose2 step = Between(scans_.back().odom, odom_pose);
    linear_since_update_m_ += std::hypot(step.x_m, step.y_m);
    angular_since_update_rad_ += std::abs(step.theta_rad);
  }
  scans_.push_back({scan.id, scan.stamp_ns, odom_pose});
  odom_stamp_ns_ = odom.stamp_ns;

  if (!have_geometry_) {
    have_geometry_ = true;
    beam_count_ = scan.scan.ranges.size();
    angle_min_ = scan.scan.angle_min;
    angle_increment_ = scan.scan.angle_increment;
    Initialise(prepared);
    result.updated = true;
    result.n_eff = static_cast<double>(particles_.size());
  } else if (linear_since_update_m_ >= options_.linear_update_m ||
             angular_since_update_rad_ >= options_.angular_update_rad) {
    Update(prepared, result);
    result.updated = true;
  } else {
    result.n_eff = std::numeric_limits<double>::quiet_NaN();
  }
  if (!result.updated) {
    // Between updates nothing but the newest pose can change: the best particle is the same.
    result.T_map_base = PoseAt(*particles_[best_].node, result.scan_index);
    reported_.push_back(result.T_map_base);
    return result;
  }
  result.T_map_base = particles_[best_].T_map_base;
  CheckCorrection(result);
  return result;
}

void Rbpf::Initialise(const PreparedScan& scan) {
  const size_t n = static_cast<size_t>(options_.particles);
  TiledGrid grid(options_.resolution_m);
  grid.IntegrateScan(Compose(initial_, options_.T_base_laser), scan,
                     static_cast<float>(options_.log_odds_hit), static_cast<float>(options_.log_odds_miss),
                     static_cast<float>(options_.log_odds_min), static_cast<float>(options_.log_odds_max));
  const auto node = std::make_shared<Node>(initial_, 0, nullptr);
  particles_.assign(n, Particle{initial_, grid, 0.0, node});
  best_ = 0;
  odom_last_update_ = scans_.back().odom;
  linear_since_update_m_ = angular_since_update_rad_ = 0.0;
  updates_ = 1;
}

void Rbpf::Update(const PreparedScan& scan, UpdateResult& result) {
  const Pose2& odom_prev = odom_last_update_;
  const Pose2& odom_now = scans_.back().odom;
  const ScanMatcherOptions& mo = options_.matcher;
  const double gain = mo.likelihood_gain;
  const double dxy = mo.proposal_delta_m;
  const double dth = mo.proposal_delta_rad;
  const double log_cell_volume = std::log(dxy * dxy * dth);
  std::normal_distribution<double> n01(0.0, 1.0);
  const Pose2 odom_step = Between(odom_prev, odom_now);
  const double gate_q_max = options_.match_gate_sigma * options_.match_gate_sigma;

  for (Particle& p : particles_) {
    // The match starts at the odometry's prediction x_{t-1} + u (section IV of the paper), not at a
    // motion-model sample: a sample starts it up to several degrees off, where the climb often stops
    // in another local optimum of the score (docs/rbpf.md, "What limits it").
    const Pose2 predicted = Compose(p.T_map_base, odom_step);
    const ScanMatch match = matcher_.Match(p.grid, scan, predicted);
    // Mahalanobis distance of the match from the odometry's prediction (where the density peaks).
    const double gate_q = 2.0 * (motion_.LogDensity(predicted, p.T_map_base, odom_prev, odom_now) -
                                 motion_.LogDensity(match.T_map_base, p.T_map_base, odom_prev, odom_now));
    if (match.fit.score < mo.min_score || gate_q > gate_q_max) {
      // Matching failed (little map, few hits): the motion model is the proposal, the likelihood the weight.
      const Pose2 sampled = motion_.Sample(p.T_map_base, odom_prev, odom_now, rng_);
      p.log_weight += gain * matcher_.LogLikelihood(p.grid, scan, sampled);
      p.T_map_base = sampled;
      continue;
    }
    ++result.matched_particles;
    // Eq. 9-11 on K = 27 points around the match: offsets relative to it (theta unwrapped there).
    double l[27];
    Eigen::Vector3d x[27];
    double l_max = -std::numeric_limits<double>::infinity();
    int j = 0;
    for (int ix = -1; ix <= 1; ++ix) {
      for (int iy = -1; iy <= 1; ++iy) {
        for (int it = -1; it <= 1; ++it, ++j) {
          x[j] = {ix * dxy, iy * dxy, it * dth};
          const Pose2 xj{match.T_map_base.x_m + x[j].x(), match.T_map_base.y_m + x[j].y(),
                         NormalizeAngle(match.T_map_base.theta_rad + x[j].z())};
          l[j] = gain * matcher_.LogLikelihood(p.grid, scan, xj) +
                 motion_.LogDensity(xj, p.T_map_base, odom_prev, odom_now);
          l_max = std::max(l_max, l[j]);
        }
      }
    }
    double eta = 0.0;
    Eigen::Vector3d mu = Eigen::Vector3d::Zero();
    double w[27];
    for (j = 0; j < 27; ++j) {
      w[j] = std::exp(l[j] - l_max);
      eta += w[j];
      mu += w[j] * x[j];
    }
    mu /= eta;
    Eigen::Matrix3d sigma = Eigen::Matrix3d::Zero();
    for (j = 0; j < 27; ++j) sigma += w[j] * (x[j] - mu) * (x[j] - mu).transpose();
    sigma /= eta;
    // A floor of a tenth of the spacing keeps the Cholesky factor defined when one point takes all.
    sigma.diagonal() += Eigen::Vector3d(dxy * dxy, dxy * dxy, dth * dth) * 0.01;
    if (options_.sample_proposal) {
      const Eigen::Matrix3d chol = sigma.llt().matrixL();
      const Eigen::Vector3d draw = mu + chol * Eigen::Vector3d(n01(rng_), n01(rng_), n01(rng_));
      p.T_map_base = {match.T_map_base.x_m + draw.x(), match.T_map_base.y_m + draw.y(),
                      NormalizeAngle(match.T_map_base.theta_rad + draw.z())};
    } else {
      // GMapping's scanMatch: the particle takes the (refined) match. mu is the mean of a 1 cm / 0.3 deg
      // lattice swayed by beams that (un)match at the kernel's edge (-6.67 each), and the likelihood is
      // so flat that Sigma is about the lattice spacing: the draw put ~1 cm of noise into every update.
      p.T_map_base = match.T_map_base;
    }
    p.log_weight += l_max + std::log(eta) + log_cell_volume;
  }

  // Normalise (tempered as GMapping's normalize()), N_eff (Grisetti 2007 eq. 20), best particle.
  double max_lw = -std::numeric_limits<double>::infinity();
  size_t best = 0;
  for (size_t i = 0; i < particles_.size(); ++i) {
    if (particles_[i].log_weight > max_lw) {
      max_lw = particles_[i].log_weight;
      best = i;
    }
  }
  std::vector<double> weights(particles_.size());
  double sum = 0.0;
  const double temper = 1.0 / (options_.observation_gain * static_cast<double>(particles_.size()));
  for (size_t i = 0; i < particles_.size(); ++i) {
    particles_[i].log_weight -= max_lw;
    weights[i] = std::exp(temper * particles_[i].log_weight);
    sum += weights[i];
  }
  double sum_sq = 0.0;
  for (double& wi : weights) {
    wi /= sum;
    sum_sq += wi * wi;
  }
  result.n_eff = 1.0 / sum_sq;
  best_ = best;

  if (result.n_eff < options_.resample_threshold * static_cast<double>(particles_.size())) {
    // Low-variance resampling (Probabilistic Robotics, table 4.4); copies share grid tiles and nodes.
    const size_t n = particles_.size();
    std::vector<Particle> next;
    next.reserve(n);
    const double step = 1.0 / static_cast<double>(n);
    const double r = std::uniform_real_distribution<double>(0.0, step)(rng_);
    double c = weights[0];
    size_t i = 0;
    size_t new_best = 0;
    bool best_found = false;
    for (size_t m = 0; m < n; ++m) {
      const double u = r + static_cast<double>(m) * step;
      while (u > c && i + 1 < n) c += weights[++i];
      if (i == best_ && !best_found) {
        new_best = m;
        best_found = true;
      }
      next.push_back(particles_[i]);
      next.back().log_weight = 0.0;
    }
    if (!best_found) {  // only if rounding skipped the heaviest particle: keep it in slot 0
      next[0] = particles_[best_];
      next[0].log_weight = 0.0;
      new_best = 0;
    }
    particles_ = std::move(next);
    best_ = new_best;
    result.resampled = true;
  }

  const size_t index = scans_.size() - 1;
  for (Particle& p : particles_) {
    p.grid.IntegrateScan(
        Compose(p.T_map_base, options_.T_base_laser), scan, static_cast<float>(options_.log_odds_hit),
        static_cast<float>(options_.log_odds_miss), static_cast<float>(options_.log_odds_min),
        static_cast<float>(options_.log_odds_max));
    p.node = std::make_shared<Node>(p.T_map_base, index, p.node);
  }
  odom_last_update_ = odom_now;
  linear_since_update_m_ = angular_since_update_rad_ = 0.0;
  ++updates_;
}

Pose2 Rbpf::PoseAt(const Node& node, size_t scan_index) const {
  if (node.scan_index == scan_index) return node.T_map_base;
  return Compose(node.T_map_base, Between(scans_[node.scan_index].odom, scans_[scan_index].odom));
}

void Rbpf::CheckCorrection(UpdateResult& result) {
  const std::shared_ptr<Node>& head = particles_[best_].node;
  const size_t index = result.scan_index;
  // Same lineage as last reported (the reported head is an ancestor): the past did not move.
  bool same = reported_head_ == nullptr;
  for (const Node* n = head->parent.get(); n != nullptr && !same; n = n->parent.get()) {
    if (n == reported_head_.get()) same = true;
    if (n->scan_index < reported_head_->scan_index) break;
  }
  if (!same) {
    const std::vector<TrajectoryPose> now = BestTrajectory();
    size_t first = index;
    for (size_t i = 0; i < reported_.size(); ++i) {
      const Pose2& a = reported_[i];
      const Pose2& b = now[i].T_map_base;
      if (std::hypot(a.x_m - b.x_m, a.y_m - b.y_m) > options_.correction_tolerance_m ||
          std::abs(NormalizeAngle(a.theta_rad - b.theta_rad)) > options_.correction_tolerance_rad) {
        first = i;
        break;
      }
    }
    if (first < reported_.size()) {
      result.trajectory_changed = true;
      result.first_changed_scan = first;
      for (size_t i = first; i < reported_.size(); ++i) reported_[i] = now[i].T_map_base;
    }
  }
  reported_.push_back(result.T_map_base);
  reported_head_ = head;
}

std::vector<TrajectoryPose> Rbpf::BestTrajectory() const {
  std::vector<TrajectoryPose> out;
  if (particles_.empty()) return out;
  std::vector<const Node*> chain;
  for (const Node* n = particles_[best_].node.get(); n != nullptr; n = n->parent.get()) chain.push_back(n);
  std::reverse(chain.begin(), chain.end());
  out.reserve(scans_.size());
  size_t k = 0;
  for (size_t i = 0; i < scans_.size(); ++i) {
    while (k + 1 < chain.size() && chain[k + 1]->scan_index <= i) ++k;
    out.push_back({scans_[i].id, scans_[i].stamp_ns, PoseAt(*chain[k], i)});
  }
  return out;
}

const TiledGrid& Rbpf::BestGrid() const {
  if (particles_.empty()) return empty_grid_;  // before the first scan
  return particles_[best_].grid;
}

Pose2 Rbpf::BestPose() const {
  if (scans_.empty()) return initial_;
  return PoseAt(*particles_[best_].node, scans_.size() - 1);
}

double Rbpf::MemoryPerParticleBytes() const {
  if (particles_.empty()) return 0.0;
  double bytes = 0.0;
  std::unordered_set<const Node*> nodes;
  for (const Particle& p : particles_) {
    bytes += p.grid.MemoryBytes() + sizeof(Particle);
    for (const Node* n = p.node.get(); n != nullptr && nodes.insert(n).second; n = n->parent.get()) {
    }
  }
  bytes += static_cast<double>(nodes.size()) * (sizeof(Node) + 16);
  bytes += static_cast<double>(scans_.capacity() * sizeof(ScanRecord) + reported_.capacity() * sizeof(Pose2));
  return bytes / static_cast<double>(particles_.size());
}

}  // namespace mapfuse::rbpf
