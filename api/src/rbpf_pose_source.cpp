#include "rbpf_pose_source.h"

#include <nlohmann/json.hpp>

#include <cmath>
#include <cstdio>
#include <string>

#include "json_io.h"
#include "mapfuse/core/error.h"
#include "mapfuse/rbpf/grid.h"
#include "mapfuse/rbpf/rbpf.h"

namespace mapfuse::api {
namespace {

using nlohmann::json;

constexpr int kMaxSessionParticles = 100;
constexpr double kMinSessionResolutionM = 0.02;
constexpr double kMaxSessionUsableRangeM = 40.0;

[[noreturn]] void Bad(const std::string& message) { core::ThrowInvalid("invalid_hello", message); }

// The planar part of a pose: x, y and the heading (yaw) of its x axis.
rbpf::Pose2 Planar(const core::Pose3& T) {
  const Eigen::Vector3d axis = T.linear().col(0);
  return {T.translation().x(), T.translation().y(), std::atan2(axis.y(), axis.x())};
}

void Set(const json& object, const char* key, const std::string& where, double& value) {
  const json* v = Member(object, key);
  if (v == nullptr) return;
  if (!v->is_number() || !std::isfinite(v->get<double>())) Bad(where + "." + key + " must be a finite number");
  value = v->get<double>();
}

void SetInt(const json& object, const char* key, const std::string& where, int& value) {
  const json* v = Member(object, key);
  if (v == nullptr) return;
  if (!v->is_number_integer() || v->get<int64_t>() < -1'000'000 || v->get<int64_t>() > 1'000'000) {
    Bad(where + "." + key + " must be an integer");
  }
  value = static_cast<int>(v->get<int64_t>());
}

}  // namespace

rbpf::RbpfOptions ParseRbpfOptions(const json& object) {
  const std::string where = "pose_source";
  RejectUnknownKeys(object,
                    {"kind", "particles", "resolution_m", "motion", "matcher", "linear_update_m", "angular_update_rad",
                     "match_gate_sigma", "sample_proposal", "resample_threshold", "observation_gain",
                     "max_usable_range_m", "max_range_m", "no_return", "log_odds_hit", "log_odds_miss", "log_odds_min", "log_odds_max", "max_odometry_step_m",
                     "correction_tolerance_m", "correction_tolerance_rad", "seed"},
                    where);
  rbpf::RbpfOptions o;
  SetInt(object, "particles", where, o.particles);
  Set(object, "resolution_m", where, o.resolution_m);
  Set(object, "linear_update_m", where, o.linear_update_m);
  Set(object, "angular_update_rad", where, o.angular_update_rad);
  Set(object, "match_gate_sigma", where, o.match_gate_sigma);
  if (const json* sp = Member(object, "sample_proposal")) {
    if (!sp->is_boolean()) Bad(where + ".sample_proposal must be true or false");
    o.sample_proposal = sp->get<bool>();
  }
  Set(object, "resample_threshold", where, o.resample_threshold);
  Set(object, "observation_gain", where, o.observation_gain);
  Set(object, "max_usable_range_m", where, o.max_usable_range_m);
  Set(object, "max_range_m", where, o.max_range_m);
  Set(object, "log_odds_hit", where, o.log_odds_hit);
  Set(object, "log_odds_miss", where, o.log_odds_miss);
  Set(object, "log_odds_min", where, o.log_odds_min);
  Set(object, "log_odds_max", where, o.log_odds_max);
  Set(object, "max_odometry_step_m", where, o.max_odometry_step_m);
  Set(object, "correction_tolerance_m", where, o.correction_tolerance_m);
  Set(object, "correction_tolerance_rad", where, o.correction_tolerance_rad);
  if (const json* seed = Member(object, "seed")) {
    if (!seed->is_number_unsigned()) Bad(where + ".seed must be an unsigned integer");
    o.seed = seed->get<uint64_t>();
  }
  if (const json* nr = Member(object, "no_return")) {
    if (*nr == "skip") {
      o.no_return = rbpf::NoReturnPolicy::kSkip;
    } else if (*nr == "clear_to_usable_range") {
      o.no_return = rbpf::NoReturnPolicy::kClearToUsableRange;
    } else {
      Bad(where + ".no_return must be \"skip\" or \"clear_to_usable_range\"");
    }
  }
  if (const json* m = Member(object, "motion")) {
    const std::string w = where + ".motion";
    if (!m->is_object()) Bad(w + " must be an object");
    RejectUnknownKeys(*m, {"alpha1", "alpha2", "alpha3", "alpha4", "min_sigma_trans_m", "min_sigma_rot_rad"}, w);
    Set(*m, "alpha1", w, o.motion.alpha1);
    Set(*m, "alpha2", w, o.motion.alpha2);
    Set(*m, "alpha3", w, o.motion.alpha3);
    Set(*m, "alpha4", w, o.motion.alpha4);
    Set(*m, "min_sigma_trans_m", w, o.motion.min_sigma_trans_m);
    Set(*m, "min_sigma_rot_rad", w, o.motion.min_sigma_rot_rad);
  }
  if (const json* m = Member(object, "matcher")) {
    const std::string w = where + ".matcher";
    if (!m->is_object()) Bad(w + " must be an object");
    RejectUnknownKeys(*m,
                      {"linear_step_m", "angular_step_rad", "refinements", "max_iterations", "rotation_presearch_steps",
                       "icp_iterations", "kernel_size", "sigma_m", "likelihood_sigma_m", "unmatched_log_likelihood",
                       "skip_beams", "likelihood_skip_beams", "min_score", "likelihood_gain", "proposal_delta_m", "proposal_delta_rad"},
                      w);
    auto& s = o.matcher;
    Set(*m, "linear_step_m", w, s.linear_step_m);
    Set(*m, "angular_step_rad", w, s.angular_step_rad);
    SetInt(*m, "refinements", w, s.refinements);
    SetInt(*m, "max_iterations", w, s.max_iterations);
    SetInt(*m, "rotation_presearch_steps", w, s.rotation_presearch_steps);
    SetInt(*m, "icp_iterations", w, s.icp_iterations);
    SetInt(*m, "kernel_size", w, s.kernel_size);
    Set(*m, "sigma_m", w, s.sigma_m);
    Set(*m, "likelihood_sigma_m", w, s.likelihood_sigma_m);
    Set(*m, "unmatched_log_likelihood", w, s.unmatched_log_likelihood);
    SetInt(*m, "skip_beams", w, s.skip_beams);
    SetInt(*m, "likelihood_skip_beams", w, s.likelihood_skip_beams);
    Set(*m, "min_score", w, s.min_score);
    Set(*m, "likelihood_gain", w, s.likelihood_gain);
    Set(*m, "proposal_delta_m", w, s.proposal_delta_m);
    Set(*m, "proposal_delta_rad", w, s.proposal_delta_rad);
  }
  try {
    rbpf::Validate(o);
  } catch (const core::Error& e) {
    Bad(std::string("pose_source: ") + e.what());
  }
  // The server's bounds on one session's filter, tighter than the filter's own: an update may copy,
  // for every particle, each grid tile (64 x 64 cells) a scan touches, so memory grows with
  // particles x (usable range / resolution)^2 (docs/rbpf.md).
  if (o.particles > kMaxSessionParticles) {
    Bad(where + ".particles must be at most " + std::to_string(kMaxSessionParticles) + " in a session");
  }
  if (o.resolution_m < kMinSessionResolutionM) Bad(where + ".resolution_m must be at least 0.02 in a session");
  if (o.max_usable_range_m > kMaxSessionUsableRangeM) {
    Bad(where + ".max_usable_range_m must be at most 40 in a session");
  }
  return o;
}

double RbpfWorstUpdateBytes(const rbpf::RbpfOptions& o) {
  const double tile_m = rbpf::TiledGrid::kTileSize * o.resolution_m;
  const double tiles_across = std::ceil(2 * o.max_usable_range_m / tile_m) + 1;
  return static_cast<double>(o.particles) * tiles_across * tiles_across *
         static_cast<double>(sizeof(rbpf::TiledGrid::Tile) + 16);
}

RbpfPoseSource::RbpfPoseSource(const RbpfSourceConfig& config, const core::Pose3& T_base_laser)
    : config_(config), initial_(Planar(config.T_map_base_initial)) {
  config_.filter.T_base_laser = Planar(T_base_laser);
  rbpf::Validate(config_.filter);
}

RbpfPoseSource::~RbpfPoseSource() = default;

core::Pose3 RbpfPoseSource::ToPose3(const rbpf::Pose2& p) const {
  // The filter's plane is the map's x-y plane; height, roll and pitch stay the initial pose's.
  const core::Pose3& initial = config_.T_map_base_initial;
  core::Pose3 T = core::Pose3::Identity();
  T.linear() = Eigen::AngleAxisd(p.theta_rad - initial_.theta_rad, Eigen::Vector3d::UnitZ()) * initial.linear();
  T.translation() = Eigen::Vector3d(p.x_m, p.y_m, initial.translation().z());
  return T;
}

core::Pose3 RbpfPoseSource::OnScan(uint64_t seq, int64_t stamp_ns, const core::Pose3& T_odom_base,
                                   const core::LaserScan& scan, RbpfScanOutcome& outcome) {
  const rbpf::Pose2 odom = Planar(T_odom_base);
  std::unique_ptr<rbpf::Rbpf> fresh;  // the first scan's filter, kept only if it takes the scan
  rbpf::Rbpf* filter = filter_.get();
  if (filter == nullptr) {
    // The filter starts where the initial pose, moved by the odometry since the first one seen, says.
    const rbpf::Pose2 start = anchor_ ? rbpf::Compose(initial_, rbpf::Between(*anchor_, odom)) : initial_;
    fresh = std::make_unique<rbpf::Rbpf>(config_.filter, start);
    filter = fresh.get();
  }
  if (over_budget_) {
    char text[200];
    std::snprintf(text, sizeof text,
                  "the session's RBPF holds %.0f MiB, over its %.0f MiB budget: scans are refused (the grid and "
                  "the map so far stay); start a new session",
                  memory_bytes_ / (1024 * 1024), config_.max_bytes / (1024 * 1024));
    throw core::Error(core::ErrorCode::kUnprocessable, "rbpf_memory_limit", text);
  }
  // Throws, with nothing kept, for a scan the filter refuses.
  const rbpf::UpdateResult r = filter->Process({stamp_ns, odom}, {static_cast<int64_t>(seq), stamp_ns, scan});
  if (r.updated) {
    // After every update (it walks each particle's tile table, a few per cent of an update): the next
    // one may add up to RbpfWorstUpdateBytes, which the hello bounded to half the budget.
    memory_bytes_ = filter->MemoryPerParticleBytes() * static_cast<double>(filter->options().particles);
    over_budget_ = memory_bytes_ + RbpfWorstUpdateBytes(filter->options()) > config_.max_bytes;
  }
  if (fresh) filter_ = std::move(fresh);
  if (!anchor_) anchor_ = odom;
  outcome = {r.n_eff, r.updated, r.resampled, r.trajectory_changed};
  last_odom_ = odom;
  frames_.push_back({seq, stamp_ns, static_cast<int64_t>(r.scan_index), {}, true, false, r.T_map_base});
  return ToPose3(r.T_map_base);
}

core::Pose3 RbpfPoseSource::OnFrame(uint64_t seq, int64_t stamp_ns, const core::Pose3& T_odom_base) {
  const rbpf::Pose2 odom = Planar(T_odom_base);
  if (!anchor_) anchor_ = odom;
  FrameRecord f;
  f.seq = seq;
  f.stamp_ns = stamp_ns;
  if (filter_) {
    f.scan_index = static_cast<int64_t>(filter_->ScanCount()) - 1;
    f.increment = rbpf::Between(last_odom_, odom);
    f.pose = rbpf::Compose(filter_->BestPose(), f.increment);
  } else {
    f.increment = rbpf::Between(*anchor_, odom);
    f.pose = rbpf::Compose(initial_, f.increment);
  }
  frames_.push_back(f);
  return ToPose3(f.pose);
}

void RbpfPoseSource::MarkCommitted(uint64_t seq) {
  // Frames arrive in seq order and commits follow it: search from the back.
  for (auto it = frames_.rbegin(); it != frames_.rend(); ++it) {
    if (it->seq == seq) {
      it->committed = true;
      return;
    }
    if (it->seq < seq) return;
  }
}

std::vector<storage::NodePose> RbpfPoseSource::CorrectedPoses(const std::string& session) {
  std::vector<storage::NodePose> out;
  if (!filter_) return out;
  const std::vector<rbpf::TrajectoryPose> best = filter_->BestTrajectory();
  const double tolerance_m = config_.filter.correction_tolerance_m;
  const double tolerance_rad = config_.filter.correction_tolerance_rad;
  for (FrameRecord& f : frames_) {
    if (!f.committed) continue;
    const bool on_scan = f.scan_index >= 0 && static_cast<size_t>(f.scan_index) < best.size();
    if (f.is_scan && !on_scan) continue;
    const rbpf::Pose2 p = !on_scan   ? rbpf::Compose(initial_, f.increment)
                          : f.is_scan ? best[static_cast<size_t>(f.scan_index)].T_map_base
                                      : rbpf::Compose(best[static_cast<size_t>(f.scan_index)].T_map_base, f.increment);
    const bool moved = std::hypot(p.x_m - f.pose.x_m, p.y_m - f.pose.y_m) > tolerance_m ||
                       std::abs(rbpf::NormalizeAngle(p.theta_rad - f.pose.theta_rad)) > tolerance_rad;
    if (!moved) continue;
    f.pose = p;
    out.push_back({session, f.seq, f.stamp_ns, ToPose3(p)});
  }
  return out;
}

core::Grid2d RbpfPoseSource::Grid() const {
  core::Grid2d grid;
  if (!filter_) return grid;
  const rbpf::GridImage image = filter_->BestGrid().Export();
  grid.width = static_cast<uint32_t>(image.width);
  grid.height = static_cast<uint32_t>(image.height);
  grid.resolution_m = image.resolution_m;
  grid.origin_m = Eigen::Vector2d(image.origin_x_m, image.origin_y_m);
  grid.cells = image.cells;
  return grid;
}

size_t RbpfPoseSource::scans() const { return filter_ ? filter_->ScanCount() : 0; }
size_t RbpfPoseSource::updates() const { return filter_ ? filter_->UpdateCount() : 0; }
double RbpfPoseSource::MemoryPerParticleBytes() const { return filter_ ? filter_->MemoryPerParticleBytes() : 0.0; }

}  // namespace mapfuse::api
