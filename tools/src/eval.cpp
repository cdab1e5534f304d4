#include "mapfuse/tools/eval.h"

#include <cmath>

#include <nlohmann/json.hpp>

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

GridEntropy ComputeGridEntropy(const std::vector<int>& data) {
  GridEntropy out;
  for (const int v : data) {
    if (v < -1 || v > 100) throw InputError("grid value " + std::to_string(v) + " is outside -1..100");
    if (v == -1) continue;
    ++out.known_cells;
    if (v > 50) ++out.occupied_cells;
    if (v != 0 && v != 100) out.trinary = false;
    const double p = v / 100.0;
    double h = 0;
    if (p > 0 && p < 1) h = -p * std::log2(p) - (1 - p) * std::log2(1 - p);
    out.sum_bits += h;
  }
  if (out.known_cells > 0) out.mean_bits = out.sum_bits / static_cast<double>(out.known_cells);
  return out;
}

std::vector<int> ReadGridJson(const std::string& text, const std::string& where) {
  const nlohmann::json grid = nlohmann::json::parse(text, nullptr, false);
  if (grid.is_discarded() || !grid.is_object()) throw InputError(where + ": not a JSON object");
  const auto width = grid.find("width");
  const auto height = grid.find("height");
  const auto data = grid.find("data");
  if (width == grid.end() || height == grid.end() || data == grid.end() || !width->is_number_unsigned() ||
      !height->is_number_unsigned() || !data->is_array()) {
    throw InputError(where + ": not a grid (needs width, height and a data array)");
  }
  const uint64_t w = width->get<uint64_t>();
  const uint64_t h = height->get<uint64_t>();
  if (h != 0 && w > data->size() / h) throw InputError(where + ": data holds fewer than width x height cells");
  if (w * h != data->size()) {
    throw InputError(where + ": data holds " + std::to_string(data->size()) + " cells, not width x height = " +
                     std::to_string(w * h));
  }
  std::vector<int> out;
  out.reserve(data->size());
  for (const nlohmann::json& v : *data) {
    if (!v.is_number_integer()) throw InputError(where + ": a grid value is not an integer");
    const int64_t x = v.get<int64_t>();
    if (x < -1 || x > 100) throw InputError(where + ": grid value " + std::to_string(x) + " is outside -1..100");
    out.push_back(static_cast<int>(x));
  }
  return out;
}

}  // namespace mapfuse::tools
