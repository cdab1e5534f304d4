#include "initial_guess.h"

#include <Eigen/Geometry>
#include <algorithm>
#include <array>
#include <charconv>
#include <cmath>
#include <iterator>
#include <optional>
#include <string>
#include <vector>

#include "cloud_io.h"
#include "json_io.h"
#include "map_service.h"
#include "mapfuse/core/align.h"
#include "mapfuse/core/error.h"
#include "mapfuse/core/map_metrics.h"
#include "mapfuse/core/merge.h"
#include "mapfuse/core/mesh.h"
#include "mapfuse/core/mesh_volume.h"
#include "mapfuse/core/occupancy_map.h"

namespace mapfuse::api {
namespace {

using core::Error;
using core::ErrorCode;
using core::ThrowInvalid;

[[noreturn]] void ThrowShuttingDown() {
  throw Error(ErrorCode::kUnavailable, "shutting_down",
              "the server is shutting down: the merge was cancelled and nothing was changed; retry after it restarts");
}

[[noreturn]] void GuessNotFound(const std::string& text, int64_t map_id) {
  throw Error(ErrorCode::kNotFound, "initial_guess_not_found",
              "map " + std::to_string(map_id) + " has no initial guess '" + text + "'");
}

/// The {ig} segment of /v1/maps/{id}/initial-guess/{ig}[/...].
int64_t GuessIdOf(const Request& r, int64_t map_id) {
  const std::vector<std::string> parts = SplitPath(r.path);
  const std::string text = parts.size() > 4 ? parts[4] : std::string();
  int64_t id = 0;
  const auto [end, ec] = std::from_chars(text.data(), text.data() + text.size(), id);
  if (text.empty() || ec != std::errc() || end != text.data() + text.size() || id <= 0) GuessNotFound(text, map_id);
  return id;
}

double UnitScale(const std::string& units) {
  if (units.empty() || units == "m") return 1.0;
  if (units == "cm") return 0.01;
  if (units == "mm") return 0.001;
  if (units == "in") return 0.0254;
  if (units == "ft") return 0.3048;
  ThrowInvalid("invalid_parameter", "units must be m, cm, mm, in or ft (or give scale=)");
}

Eigen::Isometry3d TransformFromValues(const std::vector<double>& v) {
  Eigen::Matrix4d m = Eigen::Matrix4d::Identity();
  for (size_t i = 0; i < v.size(); ++i) m(static_cast<int>(i / 4), static_cast<int>(i % 4)) = v[i];
  if (v.size() == 16 && !m.row(3).isApprox(Eigen::RowVector4d(0, 0, 0, 1), 1e-9)) {
    ThrowInvalid("invalid_transform", "T_map_model's last row must be 0 0 0 1");
  }
  const Eigen::Matrix3d R = m.topLeftCorner<3, 3>();
  if (!(R.transpose() * R).isApprox(Eigen::Matrix3d::Identity(), 1e-5) || R.determinant() <= 0) {
    ThrowInvalid("invalid_transform", "T_map_model's rotation must be orthonormal with determinant +1 (no scale: use units or scale)");
  }
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.linear() = R;
  T.translation() = m.topRightCorner<3, 1>();
  return T;
}

json TransformJson(const Eigen::Isometry3d& T) {
  json out = json::array();
  const Eigen::Matrix4d m = T.matrix();
  for (int i = 0; i < 4; ++i) {
    for (int j = 0; j < 4; ++j) out.push_back(m(i, j));
  }
  return out;
}

Eigen::Isometry3d TransformFromJson(const json& j, const std::string& where) {
  if (!j.is_array() || (j.size() != 16 && j.size() != 12)) ThrowInvalid("invalid_transform", where + " must be 12 or 16 numbers");
  std::vector<double> v;
  for (const json& x : j) v.push_back(FiniteNumber(x, where));
  return TransformFromValues(v);
}

/// T_map_model from ?T_map_model=16 or 12 numbers (row-major), or ?translation=x,y,z&rpy_deg=r,p,y.
Eigen::Isometry3d PlacementFromQuery(const Request& r) {
  const std::string t = QueryParam(r, "T_map_model");
  if (!t.empty()) {
    if (r.query.count("translation") || r.query.count("rpy_deg")) {
      ThrowInvalid("invalid_parameter", "give T_map_model or translation/rpy_deg, not both");
    }
    const size_t n = static_cast<size_t>(std::count(t.begin(), t.end(), ',')) + 1;
    return TransformFromValues(ParseNumberList(t, n == 12 ? 12 : 16, "T_map_model"));
  }
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  if (r.query.count("translation")) {
    const auto v = ParseNumberList(QueryParam(r, "translation"), 3, "translation");
    T.translation() = Eigen::Vector3d(v[0], v[1], v[2]);
  }
  if (r.query.count("rpy_deg")) {
    const auto a = ParseNumberList(QueryParam(r, "rpy_deg"), 3, "rpy_deg");
    constexpr double kDeg = 3.14159265358979323846 / 180.0;
    T.linear() = (Eigen::AngleAxisd(a[2] * kDeg, Eigen::Vector3d::UnitZ()) *
                  Eigen::AngleAxisd(a[1] * kDeg, Eigen::Vector3d::UnitY()) *
                  Eigen::AngleAxisd(a[0] * kDeg, Eigen::Vector3d::UnitX()))
                     .toRotationMatrix();
  }
  return T;
}

bool PlyHasFaces(const std::string& bytes) {
  const size_t end = bytes.find("end_header");
  const std::string header = bytes.substr(0, end == std::string::npos ? std::min<size_t>(bytes.size(), 4096) : end);
  size_t pos = header.find("element face ");
  if (pos == std::string::npos) return false;
  return std::strtoull(header.c_str() + pos + 13, nullptr, 10) > 0;
}

std::string FormatOf(const Request& r) {
  std::string f = QueryParam(r, "format");
  if (f.empty()) {
    const std::string type = r.ContentType();
    if (type == "model/stl" || type == "application/sla" || type == "model/x.stl-binary") f = "stl";
    if (type == "model/obj") f = "obj";
    if (type == "model/off") f = "off";
    if (type == "application/x-ply" || type == "application/ply" || type == "model/ply") f = "ply";
    if (type == "application/x-pcd" || type == "application/pcd") f = "pcd";
    if (type == "text/x-xyz" || type == "chemical/x-xyz") f = "xyz";
  }
  if (f.empty()) {
    if (r.body.rfind("# .PCD", 0) == 0 || r.body.rfind("VERSION", 0) == 0) return "pcd";
    if (const auto detected = core::DetectMeshFormat(r.body)) {
      switch (*detected) {
        case core::MeshFormat::kStl: return "stl";
        case core::MeshFormat::kObj: return "obj";
        case core::MeshFormat::kOff: return "off";
        case core::MeshFormat::kPly: return "ply";
      }
    }
    ThrowInvalid("unknown_format", "cannot tell the file's format; give format=stl|obj|off|ply|pcd|xyz");
  }
  if (f != "stl" && f != "obj" && f != "off" && f != "ply" && f != "pcd" && f != "xyz") {
    ThrowInvalid("unknown_format", "format must be stl, obj, off, ply, pcd or xyz");
  }
  return f;
}

/// "x y z" per line (commas or whitespace; more columns ignored); '#' comments and blank lines skipped.
core::Points3f ReadXyz(const std::string& bytes, uint64_t limit) {
  core::Points3f points;
  size_t line_no = 0, start = 0;
  while (start < bytes.size()) {
    size_t end = bytes.find('\n', start);
    if (end == std::string::npos) end = bytes.size();
    ++line_no;
    std::string line = bytes.substr(start, end - start);
    start = end + 1;
    std::replace(line.begin(), line.end(), ',', ' ');
    const size_t first = line.find_first_not_of(" \t\r");
    if (first == std::string::npos || line[first] == '#') continue;
    float v[3];
    const char* p = line.c_str();
    char* next = nullptr;
    for (float& x : v) {
      x = std::strtof(p, &next);
      if (next == p || !std::isfinite(x)) {
        ThrowInvalid("invalid_cloud", "xyz line " + std::to_string(line_no) + ": expected three finite numbers");
      }
      p = next;
    }
    if (points.size() >= limit) throw Error(ErrorCode::kPayloadTooLarge, "initial_guess_too_large", "too many points");
    points.emplace_back(v[0], v[1], v[2]);
  }
  if (points.empty()) ThrowInvalid("invalid_cloud", "the xyz file has no points");
  return points;
}

json Vec(const Eigen::Vector3d& v) { return json::array({v.x(), v.y(), v.z()}); }

/// An IG placed in the map frame: its merge inputs and what describes it.
struct Placed {
  core::InitialGuessPoints points;
  json info;
  bool closed = false;
  bool enclosed_too_large = false;
  double fill = 0.0;  ///< enclosed voxels / voxels of the bounding box (closed meshes)
};

/// The voxels a closed mesh encloses, and whether it is closed. Parity along z alone takes two
/// parallel faces (a floor and a ceiling, no walls) for a closed box: the mesh is closed when the
/// parities along x, y and z agree on every voxel and no line crosses it an odd number of times.
struct Enclosed {
  core::Points3f centres;
  bool closed = false;
};

Enclosed EnclosedVolume(const core::TriangleMesh& mesh_map, double resolution, size_t limit) {
  Enclosed out;
  core::EnclosedVoxels z = core::VoxelsInside(mesh_map, resolution, limit);
  if (z.open_columns != 0) return out;
  auto sorted_keys = [&](const core::Points3f& centres, int axis) {
    // Back in map axes (the mesh was rotated so that `axis` became z), as integer voxel indices.
    std::vector<std::array<int64_t, 3>> keys;
    keys.reserve(centres.size());
    for (const auto& c : centres) {
      Eigen::Vector3f m = c;
      if (axis == 0) m = Eigen::Vector3f(c.z(), c.x(), c.y());
      if (axis == 1) m = Eigen::Vector3f(c.y(), c.z(), c.x());
      keys.push_back({std::llround(m.x() / resolution - 0.5), std::llround(m.y() / resolution - 0.5),
                      std::llround(m.z() / resolution - 0.5)});
    }
    std::sort(keys.begin(), keys.end());
    return keys;
  };
  const auto reference = sorted_keys(z.centres, 2);
  for (int axis = 0; axis < 2; ++axis) {
    core::TriangleMesh turned = mesh_map;  // axis -> z by a cyclic permutation (keeps orientation)
    for (auto& v : turned.vertices) {
      v = axis == 0 ? Eigen::Vector3d(v.y(), v.z(), v.x()) : Eigen::Vector3d(v.z(), v.x(), v.y());
    }
    const core::EnclosedVoxels other = core::VoxelsInside(turned, resolution, limit);
    if (other.open_columns != 0) return out;
    // Faces exactly through voxel centres may tip a voxel either way per axis: allow 2 %.
    const auto keys = sorted_keys(other.centres, axis);
    std::vector<std::array<int64_t, 3>> differ;
    std::set_symmetric_difference(keys.begin(), keys.end(), reference.begin(), reference.end(),
                                  std::back_inserter(differ));
    if (static_cast<double>(differ.size()) > 0.02 * static_cast<double>(reference.size())) return out;
  }
  out.closed = true;
  out.centres = std::move(z.centres);
  return out;
}

/// What Place does with the volume a mesh encloses (three passes of VoxelsInside: only when used).
enum class Volume {
  kSkip,     ///< nothing: closed, fill and the enclosed_* info are not known
  kMeasure,  ///< closedness, count and fill in the info
  kKeep,     ///< and the voxel centres, for a prior
};

/// Parses the stored or uploaded file, places it with T and scale, samples it at resolution / 2 and
/// (closed meshes, per `volume`) finds the enclosed voxels. Refuses what the map cannot hold.
Placed Place(const std::string& format, const std::string& bytes, const Eigen::Isometry3d& T, double scale,
             double resolution, const Limits& limits, Volume volume) {
  Placed out;
  const double bound = resolution * 32767.0;  // the map's representable volume is +-32768 voxels
  auto check_bounds = [&](const Eigen::Vector3d& lo, const Eigen::Vector3d& hi) {
    if ((lo.array() < -bound).any() || (hi.array() > bound).any()) {
      ThrowInvalid("out_of_bounds", "the placed model reaches beyond the map's representable volume (+-" +
                                        std::to_string(bound) + " m at this resolution); check units and T_map_model");
    }
    out.info["bounds_m"] = {{"min", Vec(lo)}, {"max", Vec(hi)}};
  };
  const bool mesh = format == "stl" || format == "obj" || format == "off" || (format == "ply" && PlyHasFaces(bytes));
  out.info["file_bytes"] = bytes.size();
  if (mesh) {
    const core::MeshFormat mf = format == "stl"   ? core::MeshFormat::kStl
                                : format == "obj" ? core::MeshFormat::kObj
                                : format == "off" ? core::MeshFormat::kOff
                                                  : core::MeshFormat::kPly;
    core::ParsedMesh parsed = core::ReadMeshWithStats(bytes, mf);
    const core::TriangleMesh mesh_map = core::Transformed(parsed.mesh, T, scale);
    for (const auto& v : mesh_map.vertices) {
      if (!v.allFinite()) ThrowInvalid("invalid_mesh", "a vertex is not finite once scaled and placed");
    }
    Eigen::Vector3d lo = Eigen::Vector3d::Constant(1e300), hi = Eigen::Vector3d::Constant(-1e300);
    for (const auto& v : mesh_map.vertices) {
      lo = lo.cwiseMin(v);
      hi = hi.cwiseMax(v);
    }
    check_bounds(lo, hi);
    const double spacing = resolution / 2;
    const size_t count = core::SampleCount(mesh_map, spacing);
    if (count > limits.max_points_per_request) {
      throw Error(ErrorCode::kPayloadTooLarge, "initial_guess_too_large",
                  "the model needs " + std::to_string(count) + " surface samples at this map's resolution (limit " +
                      std::to_string(limits.max_points_per_request) + "); check units and scale");
    }
    out.points.surface_map = core::SampleSurface(mesh_map, spacing);
    // The enclosed volume: what a prior may add to the map, so bounded by the same limit, but a
    // model too large for it is still a model (the merges that do not use the volume work).
    if (volume != Volume::kSkip) {
      try {
        Enclosed inside = EnclosedVolume(mesh_map, resolution, limits.max_points_per_request);
        out.closed = inside.closed;
        out.info["enclosed_voxels"] = inside.closed ? inside.centres.size() : 0;
        const Eigen::Vector3d extent = ((hi - lo) / resolution).array().ceil().max(1.0);
        out.fill = inside.closed ? static_cast<double>(inside.centres.size()) / extent.prod() : 0.0;
        out.info["enclosed_fill"] = out.fill;
        if (volume == Volume::kKeep && inside.closed) out.points.enclosed_map = std::move(inside.centres);
      } catch (const Error& e) {
        if (e.reason() != "initial_guess_too_large") throw;
        out.enclosed_too_large = true;
        out.info["enclosed_voxels"] = nullptr;
        out.info["enclosed_too_large"] = true;
        out.closed = false;
      }
    }
    out.info["kind"] = "mesh";
    out.info["triangles"] = mesh_map.triangles.size();
    out.info["polygons"] = parsed.stats.polygons;
    out.info["degenerate_triangles"] = parsed.stats.degenerate_triangles;
    out.info["area_m2"] = core::SurfaceArea(mesh_map);
    out.info["sample_spacing_m"] = spacing;
    out.info["closed"] = out.closed;
  } else {
    core::Points3f points;
    size_t skipped = 0;
    if (format == "xyz") {
      points = ReadXyz(bytes, limits.max_points_per_request);
    } else {
      LoadedCloud cloud = ReadCloud(bytes, format == "pcd" ? CloudFormat::kPcd : CloudFormat::kPly);
      points = std::move(cloud.points);
      skipped = cloud.skipped_nan;
    }
    if (points.empty()) ThrowInvalid("invalid_cloud", "the cloud has no finite points");
    if (points.size() > limits.max_points_per_request) {
      throw Error(ErrorCode::kPayloadTooLarge, "initial_guess_too_large", "the cloud has too many points");
    }
    const Eigen::Isometry3f Tf = T.cast<float>();
    Eigen::Vector3d lo = Eigen::Vector3d::Constant(1e300), hi = Eigen::Vector3d::Constant(-1e300);
    for (auto& p : points) {
      p = Tf * (static_cast<float>(scale) * p);
      if (!p.allFinite()) ThrowInvalid("invalid_cloud", "a point is not finite once scaled and placed");
      lo = lo.cwiseMin(p.cast<double>());
      hi = hi.cwiseMax(p.cast<double>());
    }
    check_bounds(lo, hi);
    out.points.surface_map = std::move(points);
    out.info["kind"] = "cloud";
    out.info["skipped_points"] = skipped;
    out.info["closed"] = false;
  }
  out.info["points"] = out.points.surface_map.size();
  return out;
}

json GuessJson(const storage::InitialGuessRecord& g) {
  json j = json::parse(g.info_json);
  j["id"] = g.id;
  j["map_id"] = g.map_id;
  j["name"] = g.name;
  j["kind"] = g.kind;
  j["format"] = g.format;
  j["scale_to_m"] = g.scale_to_m;
  j["T_map_model"] = json::parse(g.transform_json);
  j["created"] = IsoTime(g.created_ms);
  j["stored_bytes"] = g.data_bytes;
  return j;
}

core::OccupancyMap::Options OptionsOf(const storage::MapRecord& m) {
  core::OccupancyMap::Options o;
  o.resolution_m = m.resolution_m;
  o.sensor_model = m.sensor_model;
  return o;
}

std::vector<core::Box3d> ParseBoxes(const std::string& text, const std::string& where) {
  std::vector<core::Box3d> boxes;
  size_t start = 0;
  while (start < text.size()) {
    size_t end = text.find(';', start);
    if (end == std::string::npos) end = text.size();
    const auto v = ParseNumberList(text.substr(start, end - start), 6, where);
    core::Box3d b{{v[0], v[1], v[2]}, {v[3], v[4], v[5]}};
    if ((b.max.array() < b.min.array()).any()) ThrowInvalid("invalid_parameter", where + ": box min must be <= max");
    boxes.push_back(b);
    if (boxes.size() > 64) ThrowInvalid("invalid_parameter", where + ": at most 64 boxes");
    start = end + 1;
  }
  return boxes;
}

double Probability(const json& body, const char* key, double fallback) {
  const json* v = Member(body, key);
  return v == nullptr ? fallback : FiniteNumber(*v, key);
}

}  // namespace

Response InitialGuessRoutes::Upload(const Request& r, int64_t map_id) {
  const storage::MapRecord map = service_.Get(map_id);
  for (const auto& [key, value] : r.query) {
    static const char* const kKnown[] = {"format", "name", "units", "scale", "T_map_model", "translation", "rpy_deg"};
    if (std::find_if(std::begin(kKnown), std::end(kKnown), [&name = key](const char* k) { return name == k; }) == std::end(kKnown)) {
      ThrowInvalid("invalid_parameter", "unknown parameter '" + key + "'");
    }
  }
  if (r.body.empty()) ThrowInvalid("invalid_mesh", "the body is empty: send the model file");
  const std::string format = FormatOf(r);
  double scale = UnitScale(QueryParam(r, "units"));
  if (r.query.count("scale")) {
    if (r.query.count("units")) ThrowInvalid("invalid_parameter", "give units or scale, not both");
    scale = ParseFiniteDouble(QueryParam(r, "scale"), "scale");
    if (!(scale > 0)) ThrowInvalid("invalid_parameter", "scale must be > 0");
  }
  const Eigen::Isometry3d T = PlacementFromQuery(r);
  std::string name = QueryParam(r, "name");
  if (name.empty()) name = "initial guess";
  if (name.size() > 200) ThrowInvalid("invalid_name", "name must have 1 to 200 bytes");
  const Placed placed = Place(format, r.body, T, scale, map.resolution_m, limits_, Volume::kMeasure);

  storage::InitialGuessRecord record;
  record.map_id = map_id;
  record.name = name;
  record.kind = placed.info["kind"].get<std::string>();
  record.format = format;
  record.scale_to_m = scale;
  record.transform_json = TransformJson(T).dump();
  record.info_json = placed.info.dump();
  const storage::InitialGuessRecord stored = service_.store().AddInitialGuess(record, r.body);
  Response response = JsonResponse(201, GuessJson(stored));
  response.headers.emplace_back("Location",
                                "/v1/maps/" + std::to_string(map_id) + "/initial-guess/" + std::to_string(stored.id));
  return response;
}

Response InitialGuessRoutes::List(const Request&, int64_t map_id) {
  json list = json::array();
  for (const auto& g : service_.store().ListInitialGuesses(map_id)) list.push_back(GuessJson(g));
  return JsonResponse(200, {{"initial_guesses", list}});
}

Response InitialGuessRoutes::Get(const Request& r, int64_t map_id) {
  return JsonResponse(200, GuessJson(service_.store().GetInitialGuess(map_id, GuessIdOf(r, map_id))));
}

Response InitialGuessRoutes::Delete(const Request& r, int64_t map_id) {
  service_.store().DeleteInitialGuess(map_id, GuessIdOf(r, map_id));
  Response response;
  response.status = 204;
  return response;
}

Response InitialGuessRoutes::Align(const Request& r, int64_t map_id) {
  const int64_t ig_id = GuessIdOf(r, map_id);
  const json body = r.body.empty() ? json::object() : ParseJsonObject(r);
  RejectUnknownKeys(body, {"method", "max_correspondence_m", "max_iterations", "downsample_m", "apply"}, "align");
  const storage::MapRecord map = service_.Get(map_id);
  core::AlignOptions options;
  // GICP by default: point-to-point ICP stalls within about a quarter of the sample spacing.
  options.method = core::AlignMethod::kGicp;
  options.downsample_m = map.resolution_m;
  if (const json* m = Member(body, "method")) {
    if (!m->is_string() || (*m != "icp" && *m != "gicp")) ThrowInvalid("invalid_field", "method must be icp or gicp");
    options.method = *m == "icp" ? core::AlignMethod::kIcp : core::AlignMethod::kGicp;
  }
  if (const json* v = Member(body, "max_correspondence_m")) options.max_correspondence_m = FiniteNumber(*v, "max_correspondence_m");
  if (const json* v = Member(body, "max_iterations")) {
    if (!v->is_number_integer()) ThrowInvalid("invalid_field", "max_iterations must be an integer");
    options.max_iterations = static_cast<int>(std::clamp<int64_t>(v->get<int64_t>(), -1, 1 << 20));  // AlignCloud checks the range
  }
  if (const json* v = Member(body, "downsample_m")) options.downsample_m = FiniteNumber(*v, "downsample_m");
  bool apply = false;
  if (const json* v = Member(body, "apply")) {
    if (!v->is_boolean()) ThrowInvalid("invalid_field", "apply must be true or false");
    apply = v->get<bool>();
  }
  const storage::InitialGuessRecord g = service_.store().GetInitialGuess(map_id, ig_id);
  const Eigen::Isometry3d T = TransformFromJson(json::parse(g.transform_json), "T_map_model");
  const std::string file = service_.store().LoadInitialGuessFile(map_id, ig_id);
  const Placed placed =
      Place(g.format, file, T, g.scale_to_m, map.resolution_m, limits_, Volume::kSkip);

  // The measured cloud: the centres of every recorded end-point voxel, each once.
  std::vector<uint64_t> codes;
  service_.store().ForEachMeasurement(map_id, map.version, [&](const core::RecordedScan& s) {
    codes.insert(codes.end(), s.endpoints.begin(), s.endpoints.end());
    if (codes.size() > (size_t{1} << 25)) {
      std::sort(codes.begin(), codes.end());
      codes.erase(std::unique(codes.begin(), codes.end()), codes.end());
    }
  });
  std::sort(codes.begin(), codes.end());
  codes.erase(std::unique(codes.begin(), codes.end()), codes.end());
  if (codes.empty()) {
    throw Error(ErrorCode::kConflict, "no_measurements", "the map has no recorded measurements to align to");
  }
  const core::OccupancyMap scratch(OptionsOf(map));
  core::Points3f measured;
  measured.reserve(codes.size());
  for (uint64_t c : codes) measured.push_back(scratch.VoxelCentre(c));

  const core::AlignResult result = core::AlignCloud(placed.points.surface_map, measured, options);
  const Eigen::Isometry3d aligned = result.correction * T;
  json out = {{"method", options.method == core::AlignMethod::kIcp ? "icp" : "gicp"},
              {"converged", result.converged},
              {"fitness_m2", result.fitness_m2},
              {"inlier_ratio", result.inlier_ratio},
              {"source_points", result.source_points},
              {"target_points", result.target_points},
              {"correction", TransformJson(result.correction)},
              {"T_map_model_before", TransformJson(T)},
              {"T_map_model", TransformJson(aligned)},
              {"applied", false}};
  if (apply) {
    if (!result.converged) {
      throw Error(ErrorCode::kConflict, "alignment_failed", "the alignment did not converge; nothing was applied");
    }
    const Placed moved = Place(g.format, file, aligned, g.scale_to_m, map.resolution_m, limits_, Volume::kMeasure);
    json info = moved.info;
    info["alignment"] = {{"method", out["method"]}, {"fitness_m2", result.fitness_m2},
                         {"inlier_ratio", result.inlier_ratio}, {"correction", out["correction"]}};
    service_.store().UpdateInitialGuessPlacement(map_id, ig_id, TransformJson(aligned).dump(), info.dump());
    out["applied"] = true;
  }
  return JsonResponse(200, out);
}

Response InitialGuessRoutes::Merge(const Request& r, int64_t map_id) {
  const json body = ParseJsonObject(r);
  RejectUnknownKeys(body,
                    {"strategy", "initial_guess", "sequence", "ig_probability", "ig_origin", "prior_probability",
                     "enclosed", "enclosed_probability", "free_probability", "discard_unlogged"},
                    "merge");
  const storage::MapRecord map = service_.Get(map_id);
  core::MergeOptions options;
  const json* strategy = Member(body, "strategy");
  if (strategy == nullptr || !strategy->is_string()) {
    ThrowInvalid("invalid_field", "strategy is required: iterative, online or prior");
  }
  const auto parsed_strategy = core::ParseMergeStrategy(strategy->get<std::string>());
  if (!parsed_strategy) ThrowInvalid("invalid_strategy", "strategy must be iterative, online or prior");
  options.strategy = *parsed_strategy;
  const json* ig_field = Member(body, "initial_guess");
  if (ig_field == nullptr || !ig_field->is_number_integer()) {
    ThrowInvalid("invalid_field", "initial_guess must be the id of one of this map's initial guesses");
  }
  const int64_t ig_id = ig_field->get<int64_t>();
  const json* sequence = Member(body, "sequence");
  if (options.strategy == core::MergeStrategy::kIterative) {
    if (sequence == nullptr || !sequence->is_array() || sequence->empty() || sequence->size() > 32) {
      ThrowInvalid("invalid_sequence", "an iterative merge needs a sequence of 1 to 32 steps, e.g. [\"ig\", \"sl\"]");
    }
    for (size_t i = 0; i < sequence->size(); ++i) {
      const json& token = (*sequence)[i];
      const auto step = token.is_string() ? core::ParseMergeStep(token.get<std::string>()) : std::nullopt;
      if (!step) {
        ThrowInvalid("invalid_sequence",
                     "sequence[" + std::to_string(i) + "] is " + token.dump() + "; steps are \"ig\" and \"sl\"");
      }
      options.sequence.push_back(*step);
    }
  } else if (sequence != nullptr) {
    ThrowInvalid("invalid_sequence", "sequence applies to the iterative strategy only");
  }
  options.ig_probability = Probability(body, "ig_probability", options.ig_probability);
  options.prior_probability = Probability(body, "prior_probability", options.prior_probability);

  const storage::InitialGuessRecord g = service_.store().GetInitialGuess(map_id, ig_id);
  std::optional<core::EnclosedPrior> enclosed;
  if (const json* e = Member(body, "enclosed")) {
    enclosed = e->is_string() ? core::ParseEnclosedPrior(e->get<std::string>()) : std::nullopt;
    if (!enclosed) ThrowInvalid("invalid_field", "enclosed must be none, occupied or free");
  }
  const Eigen::Isometry3d T = TransformFromJson(json::parse(g.transform_json), "T_map_model");
  // Only a prior uses the volume; iterative and online merges skip computing it.
  const bool uses_volume = options.strategy == core::MergeStrategy::kPrior && enclosed != core::EnclosedPrior::kNone;
  const Volume volume = uses_volume ? Volume::kKeep : Volume::kSkip;
  const Placed placed = Place(g.format, service_.store().LoadInitialGuessFile(map_id, ig_id), T, g.scale_to_m,
                              map.resolution_m, limits_, volume);
  if (options.strategy == core::MergeStrategy::kPrior) {
    const bool explicit_volume = enclosed && *enclosed != core::EnclosedPrior::kNone;
    if (explicit_volume && placed.enclosed_too_large) {
      throw Error(ErrorCode::kPayloadTooLarge, "initial_guess_too_large",
                  "the model encloses more voxels than the point limit at this resolution; use enclosed: none");
    }
    if (explicit_volume && !placed.closed) {
      ThrowInvalid("mesh_not_closed", g.kind == "cloud" ? "a cloud encloses no volume; use enclosed: none"
                                                        : "the mesh is not closed, so it encloses no volume; use enclosed: none");
    }
    // Default: a closed mesh that fills most of its bounding box is a box around the room's air
    // (free); one that fills little of it is a solid model of walls with their thickness (occupied).
    options.enclosed = enclosed.value_or(!placed.closed       ? core::EnclosedPrior::kNone
                                         : placed.fill >= 0.5 ? core::EnclosedPrior::kFree
                                                              : core::EnclosedPrior::kOccupied);
    const double fallback = options.enclosed == core::EnclosedPrior::kFree ? 0.3 : options.prior_probability;
    options.enclosed_probability = Probability(body, "enclosed_probability", fallback);
  } else if (enclosed || Member(body, "enclosed_probability") || Member(body, "prior_probability")) {
    ThrowInvalid("invalid_field", "enclosed, enclosed_probability and prior_probability apply to the prior strategy only");
  }
  const json& bounds = placed.info["bounds_m"];
  const Eigen::Vector3d lo = Vec3(bounds["min"], "min"), hi = Vec3(bounds["max"], "max");
  if (const json* o = Member(body, "ig_origin")) {
    if (!o->is_null()) {
      const Eigen::Vector3d origin = Vec3(*o, "ig_origin");
      // Rays from far away cost their length in voxels and see the model edge-on: keep it near.
      if ((origin.array() < lo.array() - 1.0).any() || (origin.array() > hi.array() + 1.0).any()) {
        ThrowInvalid("invalid_field", "ig_origin must lie within 1 m of the model's bounds");
      }
      options.ig_origin_map = origin.cast<float>();
    }
  } else {
    // The paper inserts the IG cloud from a sensor origin; the model's centre sees all of a room.
    options.ig_origin_map = ((lo + hi) / 2).cast<float>();
  }
  bool discard_unlogged = false;
  if (const json* d = Member(body, "discard_unlogged")) {
    if (!d->is_boolean()) ThrowInvalid("invalid_field", "discard_unlogged must be true or false");
    discard_unlogged = d->get<bool>();
  }
  if (options.strategy == core::MergeStrategy::kPrior) {
    options.free_probability = Probability(body, "free_probability", options.free_probability);
    if (Member(body, "ig_probability")) ThrowInvalid("invalid_field", "ig_probability applies to the iterative and online strategies");
  } else if (Member(body, "free_probability")) {
    ThrowInvalid("invalid_field", "free_probability applies to the prior strategy only");
  }
  core::Validate(options, map.sensor_model);

  json source = {{"kind", "merge"},
                 {"strategy", core::ToString(options.strategy)},
                 {"initial_guess", ig_id},
                 {"initial_guess_name", g.name}};
  if (options.strategy == core::MergeStrategy::kIterative) {
    json steps = json::array();
    for (auto s : options.sequence) steps.push_back(core::ToString(s));
    source["sequence"] = steps;
  }
  source["ig_origin"] = options.ig_origin_map ? json(Vec(options.ig_origin_map->cast<double>())) : json(nullptr);
  if (options.strategy == core::MergeStrategy::kPrior) {
    source["prior_probability"] = options.prior_probability;
    source["enclosed"] = core::ToString(options.enclosed);
    if (options.enclosed != core::EnclosedPrior::kNone) source["enclosed_probability"] = options.enclosed_probability;
    if (options.ig_origin_map) source["free_probability"] = options.free_probability;
  } else {
    source["ig_probability"] = options.ig_probability;
  }

  // Refuse before the commit what would be refused inside it (a refusal there costs a map copy).
  const bool uses_slam = options.strategy != core::MergeStrategy::kIterative ||
                         std::find(options.sequence.begin(), options.sequence.end(), core::MergeStep::kSlam) !=
                             options.sequence.end();
  auto check_log = [&] {
    if (options.strategy == core::MergeStrategy::kIterative && uses_slam &&
        service_.store().CountMeasurements(map_id).scans == 0) {
      throw Error(ErrorCode::kConflict, "no_measurements",
                  "the map has no recorded measurements for the \"sl\" steps (scans and streamed frames are recorded; "
                  "imported octomaps are not)");
    }
    const uint64_t unlogged = service_.store().CountUnloggedVersions(map_id);
    if (unlogged > 0 && !discard_unlogged) {
      throw Error(ErrorCode::kConflict, "unlogged_changes",
                  std::to_string(unlogged) + " version(s) since the last merge are not in the measurement log "
                  "(imported octomaps, or maps fused before mapfuse recorded measurements): a merge rebuilds "
                  "from the log and would drop them; pass discard_unlogged: true to merge anyway");
    }
    return unlogged;
  };
  const uint64_t unlogged = check_log();
  if (unlogged > 0) source["discarded_unlogged_versions"] = unlogged;

  // The log as it is now, with what identifies this state of it: a scan that lands later makes a
  // new version or (if it changed nothing) a new log row.
  struct LogState {
    uint64_t version = 0;
    uint64_t scans = 0;
    uint64_t pose_epoch = 0;
    std::vector<core::RecordedScan> measurements;
  };
  auto read_log = [&] {
    LogState log;
    log.pose_epoch = service_.PoseEpoch(map_id);  // first: a correction after it forces a rebuild
    log.version = service_.LatestVersion(map_id);
    log.scans = service_.store().CountMeasurements(map_id).scans;
    service_.store().ForEachMeasurement(map_id, log.version, [&](const core::RecordedScan& s) {
      if (shutting_down_.load()) ThrowShuttingDown();
      log.measurements.push_back(s);
    });
    return log;
  };
  const core::OccupancyMap::Options map_options = OptionsOf(map);
  uint64_t visits = 0;
  auto check_budget = [&](const LogState& log) {
    visits = core::EstimateMergeVoxelVisits(map_options, placed.points, log.measurements, options);
    if (visits > limits_.max_merge_voxel_visits) {
      throw Error(ErrorCode::kUnprocessable, "merge_too_expensive",
                  "the merge would cost about " + std::to_string(visits) + " voxel visits (" +
                      std::to_string(log.measurements.size()) + " recorded scans, " +
                      std::to_string(options.strategy == core::MergeStrategy::kIterative ? options.sequence.size() : 1) +
                      " step(s)), over the limit of " + std::to_string(limits_.max_merge_voxel_visits) +
                      " (--max-merge-voxel-visits); use fewer steps, or merge a smaller map");
    }
  };
  // A cancelled build changed nothing: the map and its versions are as they were.
  auto build = [&](const LogState& log, core::MergeReport& report) {
    try {
      return core::BuildMerged(map_options, placed.points, log.measurements, options, &report, &shutting_down_);
    } catch (const Error& e) {
      if (e.reason() == "cancelled") ThrowShuttingDown();
      throw;
    }
  };

  if (shutting_down_.load()) ThrowShuttingDown();
  // Built outside the map's commit, so scans and streams keep landing on the map while it runs.
  LogState log = read_log();
  check_budget(log);
  core::MergeReport report;
  std::optional<core::OccupancyMap> merged = build(log, report);

  // Online and prior merges end by replaying the whole log in order, so frames fused while the merge
  // was built only need replaying onto it: the exact result of a rebuild, at the cost of the new
  // frames. Only when nothing but scans and stream commits landed since (a re-fusion moves old
  // records, an import or another merge changes what the log means) and every new log row is in
  // those versions; otherwise false, and the caller rebuilds.
  uint64_t caught_up = 0;
  auto catch_up = [&]() -> bool {
    if (options.strategy == core::MergeStrategy::kIterative) return false;
    if (service_.PoseEpoch(map_id) != log.pose_epoch) return false;  // old records moved
    const uint64_t now = service_.LatestVersion(map_id);
    if (now < log.version) return false;
    for (const storage::VersionRecord& v : service_.store().ListVersions(map_id, log.version + 1, now)) {
      const json src = json::parse(v.source, nullptr, false);
      const json* kind = src.is_object() ? Member(src, "kind") : nullptr;
      if (kind == nullptr || !kind->is_string() || (*kind != "scan" && *kind != "stream")) return false;
    }
    std::vector<core::RecordedScan> added;
    if (now > log.version) {
      service_.store().ForEachRecord(map_id, log.version + 1, now, [&](const core::RecordedScan& s, uint64_t) {
        added.push_back(s);
      });
    }
    const uint64_t scans_now = service_.store().CountMeasurements(map_id).scans;
    if (log.scans + added.size() != scans_now) return false;
    try {
      core::ReplayInOrder(*merged, added, [&] {
        if (shutting_down_.load()) ThrowShuttingDown();
      });
    } catch (const Error& e) {
      if (e.reason() == "out_of_bounds") return false;  // rebuild: it refuses the same way
      throw;
    }
    log.version = now;
    log.scans = scans_now;
    report.measurements += added.size();
    caught_up += added.size();
    return true;
  };

  uint64_t based_on = 0;
  std::string source_text = source.dump();
  const auto result = service_.Modify(map_id, source_text, [&](core::OccupancyMap& current) {
    (void)check_log();  // again, inside the commit: nothing can have landed in between
    if ((service_.LatestVersion(map_id) != log.version || service_.store().CountMeasurements(map_id).scans != log.scans) &&
        !catch_up()) {
      // The map changed while the merge was built in a way a replay of new frames cannot follow:
      // rebuild from the log as it is now, inside the commit, so no scan lands between reading the
      // log and committing the result.
      merged.reset();
      caught_up = 0;
      log = read_log();
      check_budget(log);
      merged = build(log, report);
    }
    based_on = log.version;
    core::ChangeSet changes = current.DiffTo(*merged);
    current.Apply(changes);
    json completed = source;
    completed["measurements"] = report.measurements;
    completed["based_on_version"] = based_on;
    if (caught_up > 0) completed["caught_up_measurements"] = caught_up;
    source_text = completed.dump();  // Modify reads the source after mutate returns
    return changes;
  });
  source["measurements"] = report.measurements;
  source["based_on_version"] = based_on;
  if (caught_up > 0) source["caught_up_measurements"] = caught_up;
  return JsonResponse(200, {{"version", result.version},
                            {"changed_leaves", result.changed_leaves},
                            {"created_version", result.created_version},
                            {"measurements", report.measurements},
                            {"ig_surface_voxels", report.ig_surface_voxels},
                            {"ig_enclosed_voxels", report.ig_enclosed_voxels},
                            {"ig_free_voxels", report.ig_free_voxels},
                            {"estimated_voxel_visits", visits},
                            {"source", source}});
}

Response InitialGuessRoutes::Compare(const Request& r, int64_t map_id) {
  for (const auto& [key, value] : r.query) {
    if (key != "reference" && key != "version" && key != "reference_version" && key != "openings" && key != "interior") {
      ThrowInvalid("invalid_parameter", "unknown parameter '" + key + "'");
    }
  }
  if (!r.query.count("reference")) ThrowInvalid("invalid_parameter", "reference={map id} is required");
  const std::string ref_text = QueryParam(r, "reference");
  int64_t reference = 0;
  const auto [end, ec] = std::from_chars(ref_text.data(), ref_text.data() + ref_text.size(), reference);
  if (ec != std::errc() || end != ref_text.data() + ref_text.size() || reference <= 0) {
    throw Error(ErrorCode::kNotFound, "map_not_found", "reference map '" + ref_text + "' not found");
  }
  const std::vector<core::Box3d> openings = ParseBoxes(QueryParam(r, "openings"), "openings");
  const std::vector<core::Box3d> interior = ParseBoxes(QueryParam(r, "interior"), "interior");
  if (interior.size() > 1) ThrowInvalid("invalid_parameter", "interior is one box");
  std::optional<uint64_t> ref_version;
  if (r.query.count("reference_version")) ref_version = ParseUnsigned(QueryParam(r, "reference_version"), "reference_version");
  core::MapQuality q;
  uint64_t version = 0, reference_version = 0;
  version = service_.Read(map_id, RequestedVersion(r), [&](const core::OccupancyMap& map, uint64_t v) {
    reference_version = service_.Read(reference, ref_version, [&](const core::OccupancyMap& ref, uint64_t rv) {
      q = core::CompareMaps(map, ref, openings, interior.empty() ? core::Box3d{} : interior.front(),
                            limits_.max_compare_voxels);
      return rv;
    });
    return v;
  });
  json out = {{"map", map_id},
              {"version", version},
              {"reference", reference},
              {"reference_version", reference_version},
              {"completeness", q.completeness},
              {"precision", q.precision},
              {"openings_preserved", openings.empty() ? json(nullptr) : json(q.openings_preserved)},
              {"unknown_inside", interior.empty() ? json(nullptr) : json(q.unknown_inside)},
              {"counts",
               {{"reference_occupied", q.reference_occupied},
                {"reference_occupied_found", q.reference_occupied_found},
                {"map_occupied", q.map_occupied},
                {"map_occupied_confirmed", q.map_occupied_confirmed},
                {"opening_free", q.opening_free},
                {"opening_free_kept", q.opening_free_kept},
                {"interior", interior.empty() ? 0 : q.interior},
                {"interior_unknown", interior.empty() ? 0 : q.interior_unknown}}}};
  return JsonResponse(200, out);
}

}  // namespace mapfuse::api
