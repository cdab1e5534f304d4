// The RBPF on the CARMEN corrected logs (issue 12, docs/rbpf.md): the logs' poses are the reference,
// the filter sees wheel odometry made from them with seeded noise (rbpf::MakeNoisyOdometry). Prints,
// per log and seed, the relation error (Kuemmerle et al. 2009) of the noisy odometry and of the
// filter's best trajectory, updates/s, total time and memory per particle; then medians over seeds.
//
//   rbpf_bench [--logs intel,aces,freiburg-079,csail] [--seeds 3] [--particles 30] [--scans N]  (flags: see
//   main)
//              [--trans 0.05] [--rot-deg-per-m 2] [--rot-per-rad 0.02] [--bias 0.02]
//              [--linear-update 0.5] [--angular-update 0.25]
//              [--first-seed 1]  seeds first..first+seeds-1 (to add seeds to an earlier run)
//              [--dump DIR]      DIR/LOG-SEED.txt: per scan the reference, odometry and estimate poses and
//                                the update's n_eff, resampling, matched particles (for error analysis)
//   For a peer (bench/rbpf_mrpt_peer.sh), one log and one seed (--logs L --seed S), no filter run:
//              --write-noisy-log PATH   PATH: the log's FLASER scans with both pose fields replaced by
//                                       the noisy odometry this bench feeds the filter for that seed (stamp
//                                       = index * 0.1 s); PATH.reference.tum: the reference, TUM
//              --score-estimate TUM     scores a TUM trajectory (stamp = index * 0.1 s, planar: x, y, yaw
//                                       from the quaternion) with the relations used for ours
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <ctime>
#include <filesystem>
#include <fstream>
#include <functional>
#include <map>
#include <numbers>
#include <sstream>
#include <string>
#include <vector>

#include "mapfuse/rbpf/evaluation.h"
#include "mapfuse/rbpf/rbpf.h"
#include "testing/carmen_log.h"

namespace {

using namespace mapfuse;

constexpr double kPairPathM = 25.0;  // random relation pairs span up to this much path

struct Run {
  double odom_trans = 0, odom_rot = 0, ours_trans = 0, ours_trans_std = 0, ours_rot = 0;
  double odom_trans_1 = 0, ours_trans_1 = 0;
  double seconds = 0, cpu_seconds = 0, updates_per_s = 0, updates_per_cpu_s = 0, memory_mib = 0,
         mean_neff = 0;
  size_t updates = 0, resamples = 0, scans = 0, corrections = 0;
};

double Median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v.empty() ? 0.0 : v[v.size() / 2];
}

// --write-noisy-log: the scans as CARMEN FLASER lines whose pose and odometry fields both hold `odom` (so a
// peer cannot see the reference), stamped index * 0.1 s like CarmenReference; and the reference as TUM.
bool WriteNoisyCarmenLog(const std::string& path, const std::vector<testing::CarmenScan>& scans,
                         const std::vector<rbpf::TrajectoryPose>& odom,
                         const std::vector<rbpf::TrajectoryPose>& reference) {
  std::FILE* log = std::fopen(path.c_str(), "w");
  std::FILE* ref = std::fopen((path + ".reference.tum").c_str(), "w");
  if (log == nullptr || ref == nullptr) {
    if (log != nullptr) std::fclose(log);
    if (ref != nullptr) std::fclose(ref);
    return false;
  }
  std::fprintf(
      log, "# rbpf_bench --write-noisy-log: pose fields = the noisy odometry (rbpf::MakeNoisyOdometry)\n");
  for (size_t i = 0; i < scans.size(); ++i) {
    std::fprintf(log, "FLASER %zu", scans[i].ranges_m.size());
    for (const float r : scans[i].ranges_m) std::fprintf(log, " %.9g", r);
    const rbpf::Pose2& o = odom[i].T_map_base;
    const double t = static_cast<double>(odom[i].stamp_ns) * 1e-9;
    std::fprintf(log, " %.9f %.9f %.9f %.9f %.9f %.9f %.6f rbpf_bench %.6f\n", o.x_m, o.y_m, o.theta_rad,
                 o.x_m, o.y_m, o.theta_rad, t, t);
    const rbpf::Pose2& p = reference[i].T_map_base;
    std::fprintf(ref, "%.6f %.9f %.9f 0 0 0 %.9f %.9f\n", static_cast<double>(reference[i].stamp_ns) * 1e-9,
                 p.x_m, p.y_m, std::sin(p.theta_rad / 2), std::cos(p.theta_rad / 2));
  }
  const bool ok = std::ferror(log) == 0 && std::ferror(ref) == 0;
  return (std::fclose(log) == 0) & (std::fclose(ref) == 0) & ok;
}

// --score-estimate: a TUM trajectory (stamp tx ty tz qx qy qz qw) as planar poses with id = stamp / 0.1 s
// (the stamps CarmenReference and WriteNoisyCarmenLog use); false on a malformed line or an off-grid stamp.
bool ReadTumEstimate(const std::string& path, std::vector<rbpf::TrajectoryPose>& out) {
  std::ifstream in(path);
  if (!in) return false;
  size_t line_no = 0;
  for (std::string line; std::getline(in, line);) {
    ++line_no;
    if (line.empty() || line[0] == '#') continue;
    std::istringstream fields(line);
    double t, x, y, z, qx, qy, qz, qw;
    if (!(fields >> t >> x >> y >> z >> qx >> qy >> qz >> qw)) {
      std::fprintf(stderr, "%s:%zu: not a TUM pose\n", path.c_str(), line_no);
      return false;
    }
    const int64_t id = std::llround(t / 0.1);
    if (std::abs(t - static_cast<double>(id) * 0.1) > 1e-3) {
      std::fprintf(stderr, "%s:%zu: stamp %.6f is not index * 0.1 s\n", path.c_str(), line_no, t);
      return false;
    }
    out.push_back({id, id * 100'000'000, {x, y, rbpf::NormalizeAngle(2.0 * std::atan2(qz, qw))}});
  }
  return true;
}

std::vector<std::string> Split(const std::string& s) {
  std::vector<std::string> out;
  std::stringstream in(s);
  for (std::string item; std::getline(in, item, ',');) out.push_back(item);
  return out;
}

}  // namespace

int main(int argc, char** argv) {
  std::string logs = "intel,aces,freiburg-079,csail";
  std::string dump_dir;  // --dump DIR: per log and seed, DIR/LOG-SEED.txt with every scan's poses
  int seeds = 3;
  int first_seed = 1;
  size_t max_scans = 0;
  rbpf::RbpfOptions options;
  rbpf::OdometryNoise noise;
  double rot_deg_per_m = 2.0;
  int only_seed = 0;                       // --seed S: seed S alone
  std::string write_noisy_log, score_tum;  // peer modes (see the header)
  const auto d = [](double& field) { return [&field](const char* v) { field = std::atof(v); }; };
  const auto n = [](int& field) { return [&field](const char* v) { field = std::atoi(v); }; };
  const std::map<std::string, std::function<void(const char*)>> flags = {
      {"--logs", [&](const char* v) { logs = v; }},
      {"--dump", [&](const char* v) { dump_dir = v; }},
      {"--seeds", n(seeds)},
      {"--first-seed", n(first_seed)},
      {"--scans", [&](const char* v) { max_scans = std::strtoul(v, nullptr, 10); }},
      {"--particles", n(options.particles)},
      {"--trans", d(noise.translation_sigma_fraction)},
      {"--rot-deg-per-m", d(rot_deg_per_m)},
      {"--rot-per-rad", d(noise.rotation_sigma_rad_per_rad)},
      {"--bias", d(noise.scale_bias)},
      {"--noise-length", d(noise.noise_length_m)},
      {"--linear-update", d(options.linear_update_m)},
      {"--angular-update", d(options.angular_update_rad)},
      {"--alpha1", d(options.motion.alpha1)},
      {"--alpha2", d(options.motion.alpha2)},
      {"--alpha3", d(options.motion.alpha3)},
      {"--alpha4", d(options.motion.alpha4)},
      {"--min-sigma-trans", d(options.motion.min_sigma_trans_m)},
      {"--min-sigma-rot", d(options.motion.min_sigma_rot_rad)},
      {"--ogain", d(options.observation_gain)},
      {"--gate", d(options.match_gate_sigma)},
      {"--gain", d(options.matcher.likelihood_gain)},
      {"--min-score", d(options.matcher.min_score)},
      {"--skip", n(options.matcher.skip_beams)},
      {"--lskip", n(options.matcher.likelihood_skip_beams)},
      {"--kernel", n(options.matcher.kernel_size)},
      {"--icp", n(options.matcher.icp_iterations)},
      {"--refinements", n(options.matcher.refinements)},
      {"--presearch", n(options.matcher.rotation_presearch_steps)},
      {"--sigma", d(options.matcher.sigma_m)},
      {"--lsigma", d(options.matcher.likelihood_sigma_m)},
      {"--dxy", d(options.matcher.proposal_delta_m)},
      {"--dth", d(options.matcher.proposal_delta_rad)},
      {"--seed", n(only_seed)},
      {"--write-noisy-log", [&](const char* v) { write_noisy_log = v; }},
      {"--score-estimate", [&](const char* v) { score_tum = v; }},
  };
  for (int i = 1; i + 1 < argc; i += 2) {
    const auto it = flags.find(argv[i]);
    if (it == flags.end()) {
      std::fprintf(stderr, "unknown option %s\n", argv[i]);
      return 2;
    }
    it->second(argv[i + 1]);
  }
  noise.rotation_sigma_rad_per_m = rot_deg_per_m * std::numbers::pi / 180.0;
  const char* env = std::getenv("MAPFUSE_DATA_DIR");
  const std::filesystem::path data =
      std::filesystem::path(env != nullptr ? env : MAPFUSE_DEFAULT_DATA_DIR) / "carmen-corrected";

  std::printf(
      "noise (rbpf::OdometryNoise, variances per %.2f m travelled): translation %.3f, rotation %.2f deg + "
      "%.3f rad/rad, scale bias %.3f; %d particles, %.3f m cells, updates every %.2f m / %.2f rad\n",
      noise.noise_length_m, noise.translation_sigma_fraction, rot_deg_per_m, noise.rotation_sigma_rad_per_rad,
      noise.scale_bias, options.particles, options.resolution_m, options.linear_update_m,
      options.angular_update_rad);
  std::printf(
      "relations: every consecutive pair + 1000 random pairs 1..s scans apart, s = %.0f m of path / the "
      "log's "
      "mean scan spacing (seed 1); odomC/oursC = consecutive pairs only; x_t = translational, x_r = "
      "rotational "
      "(rad) mean\n",
      kPairPathM);
  std::printf("times: wall clock; upd/cpu_s = updates per second of this process's CPU time (one thread)\n");
  std::printf("%-14s %4s %5s %6s %8s %9s %9s %10s %9s %10s %9s %9s %7s %6s %7s\n", "log", "seed", "scans",
              "upd", "time_s", "upd/cpu_s", "odom_t_m", "ours_t_m", "odom_r", "ours_r_rad", "odomC_m",
              "oursC_m", "mem_MiB", "neff", "resamp");
  for (const std::string& name : Split(logs)) {
    const std::filesystem::path path = data / (name + "-corrected.log.gz");
    if (!std::filesystem::exists(path)) {
      std::printf("%-14s missing: %s (set MAPFUSE_DATA_DIR)\n", name.c_str(), path.c_str());
      continue;
    }
    const std::vector<testing::CarmenScan> scans = testing::ReadCarmenScans(path, max_scans);
    const std::vector<rbpf::TrajectoryPose> reference = testing::CarmenReference(scans);
    // Random pairs up to kPairPathM of path apart, whatever the log's scan spacing.
    double path_m = 0.0;
    for (size_t i = 1; i < reference.size(); ++i) {
      path_m += std::hypot(reference[i].T_map_base.x_m - reference[i - 1].T_map_base.x_m,
                           reference[i].T_map_base.y_m - reference[i - 1].T_map_base.y_m);
    }
    const size_t max_sep = std::max<size_t>(
        1,
        static_cast<size_t>(std::lround(kPairPathM / (path_m / static_cast<double>(reference.size() - 1)))));
    std::vector<rbpf::Relation> all = rbpf::MakeRelations(reference.size(), {true, 1000, max_sep, 1});
    std::vector<rbpf::Relation> consecutive = rbpf::MakeRelations(reference.size(), {true, 0, 1, 1});
    std::vector<core::LaserScan> lasers;
    for (const auto& s : scans) lasers.push_back(testing::CarmenLaserScan(s));
    std::printf("%-14s path %.0f m, mean scan spacing %.2f m, random pairs up to %zu scans apart\n",
                name.c_str(), path_m, path_m / static_cast<double>(reference.size() - 1), max_sep);
    std::vector<Run> runs;
    const int seed_lo = only_seed > 0 ? only_seed : first_seed;
    const int seed_hi = only_seed > 0 ? only_seed : first_seed + seeds - 1;
    for (int seed = seed_lo; seed <= seed_hi; ++seed) {
      rbpf::OdometryNoise n = noise;
      n.seed = static_cast<uint64_t>(seed);
      const std::vector<rbpf::TrajectoryPose> odom = rbpf::MakeNoisyOdometry(reference, n);
      if (!write_noisy_log.empty() || !score_tum.empty()) {  // peer modes: no filter run
        if (Split(logs).size() != 1 || only_seed == 0) {
          std::fprintf(stderr, "--write-noisy-log / --score-estimate need one log and --seed S\n");
          return 2;
        }
        if (!write_noisy_log.empty()) {
          if (!WriteNoisyCarmenLog(write_noisy_log, scans, odom, reference)) {
            std::fprintf(stderr, "cannot write %s\n", write_noisy_log.c_str());
            return 1;
          }
          std::printf("wrote %s (%zu FLASER, noisy odometry seed %d) and %s.reference.tum\n",
                      write_noisy_log.c_str(), scans.size(), seed, write_noisy_log.c_str());
        }
        if (!score_tum.empty()) {
          std::vector<rbpf::TrajectoryPose> est;
          if (!ReadTumEstimate(score_tum, est)) {
            std::fprintf(stderr, "cannot read %s\n", score_tum.c_str());
            return 1;
          }
          const auto score = [&](const std::vector<rbpf::TrajectoryPose>& t,
                                 const std::vector<rbpf::Relation>& r) {
            return rbpf::ComputeRelationError(reference, t, r, rbpf::Association::kById);
          };
          const rbpf::RelationError eo = score(odom, all), ee = score(est, all);
          std::printf(
              "score %s seed %d poses %zu relations %zu unmatched %zu odom_t_m %.4f odom_t_std %.4f "
              "odom_r_rad %.4f est_t_m %.4f est_t_std %.4f est_r_rad %.4f odomC_m %.4f estC_m %.4f\n",
              name.c_str(), seed, est.size(), ee.relations, ee.unmatched, eo.translation_m.mean,
              eo.translation_m.std, eo.rotation_rad.mean, ee.translation_m.mean, ee.translation_m.std,
              ee.rotation_rad.mean, score(odom, consecutive).translation_m.mean,
              score(est, consecutive).translation_m.mean);
        }
        continue;
      }
      rbpf::RbpfOptions o = options;
      o.seed = static_cast<uint64_t>(seed);
      rbpf::Rbpf filter(o, reference.front().T_map_base);
      Run run;
      double neff_sum = 0;
      std::vector<rbpf::UpdateResult> results(scans.size());
      const auto t0 = std::chrono::steady_clock::now();
      const std::clock_t c0 = std::clock();
      for (size_t i = 0; i < scans.size(); ++i) {
        const rbpf::UpdateResult r =
            filter.Process({odom[i].stamp_ns, odom[i].T_map_base}, {odom[i].id, odom[i].stamp_ns, lasers[i]});
        results[i] = r;
        if (r.updated) {
          ++run.updates;
          neff_sum += r.n_eff;
        }
        run.resamples += r.resampled ? 1 : 0;
        run.corrections += r.trajectory_changed ? 1 : 0;
      }
      run.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
      run.cpu_seconds = static_cast<double>(std::clock() - c0) / CLOCKS_PER_SEC;
      run.updates_per_cpu_s = static_cast<double>(run.updates) / run.cpu_seconds;
      run.scans = scans.size();
      run.updates_per_s = static_cast<double>(run.updates) / run.seconds;
      run.memory_mib = filter.MemoryPerParticleBytes() / (1024.0 * 1024.0);
      run.mean_neff = neff_sum / static_cast<double>(std::max<size_t>(run.updates, 1));
      const std::vector<rbpf::TrajectoryPose> est = filter.BestTrajectory();
      if (!dump_dir.empty()) {
        // One line per scan: index, reference, odometry, estimate (x y theta each), updated, n_eff,
        // resampled, matched particles, trajectory changed.
        const std::string file = dump_dir + "/" + name + "-" + std::to_string(seed) + ".txt";
        if (std::FILE* f = std::fopen(file.c_str(), "w")) {
          for (size_t i = 0; i < est.size(); ++i) {
            const rbpf::Pose2& a = reference[i].T_map_base;
            const rbpf::Pose2& b = odom[i].T_map_base;
            const rbpf::Pose2& c = est[i].T_map_base;
            const rbpf::UpdateResult& r = results[i];
            std::fprintf(f, "%zu %.5f %.5f %.6f %.5f %.5f %.6f %.5f %.5f %.6f %d %.2f %d %d %d\n", i, a.x_m, a.y_m,
                         a.theta_rad, b.x_m, b.y_m, b.theta_rad, c.x_m, c.y_m, c.theta_rad, r.updated ? 1 : 0,
                         r.updated ? r.n_eff : 0.0, r.resampled ? 1 : 0, r.matched_particles,
                         r.trajectory_changed ? 1 : 0);
          }
          std::fclose(f);
        }
      }
      const rbpf::RelationError eo =
          rbpf::ComputeRelationError(reference, odom, all, rbpf::Association::kById);
      const rbpf::RelationError ee =
          rbpf::ComputeRelationError(reference, est, all, rbpf::Association::kById);
      const rbpf::RelationError co =
          rbpf::ComputeRelationError(reference, odom, consecutive, rbpf::Association::kById);
      const rbpf::RelationError ce =
          rbpf::ComputeRelationError(reference, est, consecutive, rbpf::Association::kById);
      run.odom_trans = eo.translation_m.mean;
      run.odom_rot = eo.rotation_rad.mean;
      run.ours_trans = ee.translation_m.mean;
      run.ours_trans_std = ee.translation_m.std;
      run.ours_rot = ee.rotation_rad.mean;
      run.odom_trans_1 = co.translation_m.mean;
      run.ours_trans_1 = ce.translation_m.mean;
      std::printf(
          "%-14s %4d %5zu %6zu %8.2f %9.1f %9.3f %6.3f+-%-5.3f %7.3f %10.4f %9.3f %9.3f %7.2f %6.1f %7zu\n",
          name.c_str(), seed, run.scans, run.updates, run.seconds, run.updates_per_cpu_s, run.odom_trans,
          run.ours_trans, run.ours_trans_std, run.odom_rot, run.ours_rot, run.odom_trans_1, run.ours_trans_1,
          run.memory_mib, run.mean_neff, run.resamples);
      std::fflush(stdout);
      runs.push_back(run);
    }
    if (runs.empty()) continue;  // peer modes
    const auto med = [&](double Run::*field) {
      std::vector<double> v;
      for (const Run& r : runs) v.push_back(r.*field);
      return Median(v);
    };
    std::printf(
        "%-14s %4s %5zu %6s %8.2f %9.1f %9.3f %6.3f%6s %7.3f %10.4f %9.3f %9.3f %7.2f %6.1f  ratio odom/ours "
        "%.1fx\n",
        name.c_str(), "med", runs.empty() ? 0 : runs[0].scans, "", med(&Run::seconds),
        med(&Run::updates_per_cpu_s), med(&Run::odom_trans), med(&Run::ours_trans), "", med(&Run::odom_rot),
        med(&Run::ours_rot), med(&Run::odom_trans_1), med(&Run::ours_trans_1), med(&Run::memory_mib),
        med(&Run::mean_neff), med(&Run::odom_trans) / med(&Run::ours_trans));
  }
  return 0;
}
