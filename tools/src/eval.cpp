#include "mapfuse/tools/eval.h"

#include <cmath>

#include "line_reader.h"
#include "mapfuse/rbpf/evaluation.h"
#include "mapfuse/tools/text.h"

namespace mapfuse::tools {
namespace {

bool EndsWith(const std::string& s, const std::string& suffix) {
  return s.size() >= suffix.size() && s.compare(s.size() - suffix.size(), suffix.size(), suffix) == 0;
}

std::vector<rbpf::TrajectoryPose> ToRbpf(const std::vector<StampedPlanar>& poses) {
  std::vector<rbpf::TrajectoryPose> out;
  out.reserve(poses.size());
  for (size_t i = 0; i < poses.size(); ++i) {
    out.push_back({static_cast<int64_t>(i), poses[i].stamp_ns, {poses[i].x_m, poses[i].y_m, poses[i].theta_rad}});
  }
  return out;
}

}  // namespace

std::vector<StampedPlanar> ReadTumPlanar(const std::string& path) {
  LineReader reader(path);
  std::vector<StampedPlanar> out;
  std::string line;
  size_t number = 0;
  while (reader.Next(line)) {
    ++number;
    const auto fields = SplitFields(line);
    if (fields.empty() || fields[0].front() == '#') continue;
    const std::string where = path + ":" + std::to_string(number);
    if (fields.size() != 8) throw InputError(where + ": a TUM line has 8 fields (timestamp tx ty tz qx qy qz qw)");
    const std::optional<int64_t> stamp = ParseSecondsToNs(fields[0]);
    double v[7];
    for (int i = 0; i < 7; ++i) {
      const std::optional<double> d = ParseDouble(fields[i + 1]);
      if (!d) throw InputError(where + ": field " + std::to_string(i + 2) + " is not a finite number");
      v[i] = *d;
    }
    if (!stamp) throw InputError(where + ": the timestamp is not a number");
    // Heading of the rotated x axis: R(q) e_x = (1 - 2(qy^2 + qz^2), 2(qx qy + qw qz), ...).
    const double qx = v[3], qy = v[4], qz = v[5], qw = v[6];
    const double theta = std::atan2(2 * (qx * qy + qw * qz), 1 - 2 * (qy * qy + qz * qz));
    out.push_back({*stamp, v[0], v[1], theta});
  }
  return out;
}

std::vector<StampedPlanar> ReadTrajectory(const std::string& path, const CarmenReplayOptions& options) {
  if (EndsWith(path, ".log") || EndsWith(path, ".log.gz")) {
    std::vector<StampedPlanar> out;
    for (const CarmenScanPose& p : CarmenScanPoses(ReadCarmenLog(path), options)) {
      out.push_back({p.stamp_ns, p.x_m, p.y_m, p.theta_rad});
    }
    return out;
  }
  return ReadTumPlanar(path);
}

RelationReport RelationError(const std::vector<StampedPlanar>& reference, const std::vector<StampedPlanar>& estimate,
                             const RelationOptions& options) {
  rbpf::RelationOptions r;
  r.consecutive = true;
  r.random_pairs = options.random_pairs;
  r.max_separation = options.max_separation;
  r.seed = options.seed;
  const auto relations = rbpf::MakeRelations(reference.size(), r);
  const auto error = rbpf::ComputeRelationError(ToRbpf(reference), ToRbpf(estimate), relations,
                                                rbpf::Association::kByNearestStamp,
                                                static_cast<int64_t>(std::llround(options.max_stamp_gap_s * 1e9)));
  RelationReport out;
  out.translation_mean_m = error.translation_m.mean;
  out.translation_std_m = error.translation_m.std;
  out.rotation_mean_rad = error.rotation_rad.mean;
  out.rotation_std_rad = error.rotation_rad.std;
  out.relations = error.relations;
  out.unmatched = error.unmatched;
  return out;
}

}  // namespace mapfuse::tools
