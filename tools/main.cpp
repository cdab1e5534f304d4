// mapfuse: command-line client of mapfused — maps, queries and exports over the REST API
// (docs/api/openapi.yaml), and log replays over the streaming protocol (docs/protocol.md).
#include <unistd.h>

#include <array>
#include <charconv>
#include <cmath>
#include <cstdlib>
#include <cstdio>
#include <filesystem>
#include <cctype>
#include <fstream>
#include <iostream>
#include <limits>
#include <map>
#include <memory>
#include <Eigen/Geometry>
#include <nlohmann/json.hpp>
#include <optional>
#include <set>
#include <string>
#include <vector>

#include "client.h"
#include "mapfuse/tools/breezy.h"
#include "mapfuse/tools/eval.h"
#include "mapfuse/tools/carmen.h"
#include "mapfuse/tools/hello.h"
#include "mapfuse/tools/replay.h"
#include "mapfuse/tools/text.h"
#include "mapfuse/tools/tum.h"
#include "mapfuse/core/error.h"
#include "mapfuse/vslam/evaluation.h"
#include "render.h"

namespace mapfuse::tools {
namespace {

using nlohmann::json;

constexpr int kExitOk = 0;
constexpr int kExitFailure = 1;
constexpr int kExitUsage = 2;
constexpr const char* kDefaultServer = "http://127.0.0.1:8080";
constexpr int kSmallQueue = 64;    // depth images: hundreds of KB each
constexpr int kLargeQueue = 1024;  // laser scans and odometry: at most a few KB each

constexpr const char* kUsage =
    R"(usage: mapfuse [--server URL] [--token TOKEN] COMMAND ...   (default server http://127.0.0.1:8080)
  --token (or the MAPFUSE_TOKEN environment variable): an API token from `mapfused token create`,
  sent as Authorization: Bearer on every request and stream.

  maps list
  maps create NAME --resolution R
  query points --map ID [--version V] x,y,z [x,y,z ...]
  query segment --map ID [--version V] x0,y0,z0 x1,y1,z1
  export bt|ot|pcd|grid-pgm|grid-png|grid-yaml --map ID -o FILE [--version V] [--z-min Z] [--z-max Z]
  initial-guess upload FILE --map ID [--format stl|obj|off|ply|pcd|xyz] [--name N] [--units m|cm|mm|in|ft]
         [--scale S] [--T-map-model 16,numbers,row-major | --translation x,y,z --rpy-deg r,p,y]
  initial-guess list --map ID
  initial-guess align --map ID --ig IG [--method gicp|icp] [--max-correspondence M] [--apply]
  merge --map ID --ig IG --strategy iterative|online|prior [--sequence ig,sl,...] [--ig-probability P]
         [--prior-probability P] [--enclosed none|occupied|free] [--enclosed-probability P]
         [--free-probability P]
  compare --map ID --reference ID [--version V] [--reference-version V]
         [--openings x0,y0,z0,x1,y1,z1;...] [--interior x0,y0,z0,x1,y1,z1] [--json]
  render --map ID -o FILE.png [--version V] [--z-min Z] [--z-max Z] [--width 1200] [--height 900]
         [--view iso|top|front] [--azimuth DEG] [--elevation DEG] [--perspective] [--no-legend]

  replay tum DIR --map ID [--fx F --fy F --cx C --cy C] [--depth-scale 5000] [--stride K]
         [--max-frames N] [--color] [--min-range M] [--max-range M] [--max-pose-gap S]
         [--pose-source client|rgbd_slam (no poses sent: the server tracks the camera; colour sent)]
         [--slam-options JSON (more pose_source fields, docs/rgbd-slam.md)]
  replay carmen LOG --map ID [--pose-source client|odometry|rbpf] [--max-range 30] [--laser-height 0.3]
         [--misses free|no-return]
         [--odometry-noise T,R,B (rbpf: fraction of distance, deg per m, scale bias; 0.05,2,0.02)]
         [--seed S (rbpf: noise and filter)] [--particles 30] [--rbpf-options JSON]
         [--timestamps auto|log|synthetic] [--max-frames N]
  replay breezy FILE --map ID [--max-frames N] [--laser-height 0] [--zeros miss|no-return]
         [--detection-margin 70] [--beam-order ccw|cw] [--pose-source odometry|rbpf] [--seed S]
         [--particles 30] [--rbpf-options JSON (more pose_source fields, docs/rbpf.md)]
  every replay: [--fast | --realtime] [--robot NAME] [--voxel-grid LEAF] [--commit-every N]
         [--commit-every-s S] [--queue N (default 64 for tum, 1024 for laser logs)] [--window N] [--quiet]

  eval relations REFERENCE [ESTIMATE] [--odometry-noise T,R,B --seed S] [--random-pairs 500]
         [--max-separation 50] [--max-stamp-gap 0.01] [--max-frames N]
         (files: CARMEN .log/.log.gz (FLASER poses, at the stamps replay sends) or TUM; with
         --odometry-noise, also the noisy odometry replay --pose-source rbpf sends for REFERENCE)
  eval ate REFERENCE ESTIMATE [--max-difference 0.02] [--offset S] [--align rigid|sim3|none] [--json]
         (TUM files; evaluate_ate.py: greedy stamp association, Horn alignment, position RMSE etc.)
  eval rpe REFERENCE ESTIMATE [--delta 1] [--delta-unit s|m|rad|deg|f] [--all-pairs]
         [--max-pairs 10000] [--seed S] [--offset S] [--json]
         (evaluate_rpe.py --fixed_delta: drift per second / metre / ... of the estimate)
  eval entropy FILE.json | --map ID [--session SID | --z-min Z --z-max Z --version V]
         (mean occupancy entropy of a 2D grid's known cells, bits; lower = crisper: a grid JSON
         file, a map's slab grid with values=percent, or an RBPF session's grid)

Exit status: 0 done, 1 failed (server error, connection lost, a frame never answered), 2 bad usage.
)";

/// Bad command line: the message and the usage go to stderr, exit 2.
class UsageError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

/// Parsed arguments of one command.
class Args {
 public:
  Args(const std::vector<std::string>& tokens, const std::set<std::string>& value_options,
       const std::set<std::string>& flag_options) {
    for (size_t i = 0; i < tokens.size(); ++i) {
      std::string token = tokens[i];
      if (token == "-o") token = "--output";
      if (token.rfind("--", 0) != 0) {
        positional_.push_back(token);
        continue;
      }
      std::optional<std::string> inline_value;
      if (const size_t eq = token.find('='); eq != std::string::npos) {
        inline_value = token.substr(eq + 1);
        token = token.substr(0, eq);
      }
      const std::string name = token.substr(2);
      if (value_options.count(name) != 0) {
        if (inline_value) {
          values_[name] = *inline_value;
        } else if (i + 1 < tokens.size()) {
          values_[name] = tokens[++i];
        } else {
          throw UsageError("--" + name + " needs a value");
        }
      } else if (flag_options.count(name) != 0 && !inline_value) {
        flags_.insert(name);
      } else {
        throw UsageError("unknown option --" + name);
      }
    }
  }

  [[nodiscard]] const std::vector<std::string>& positional() const { return positional_; }
  [[nodiscard]] bool Flag(const std::string& name) const { return flags_.count(name) != 0; }
  [[nodiscard]] std::optional<std::string> Value(const std::string& name) const {
    const auto it = values_.find(name);
    return it == values_.end() ? std::nullopt : std::optional<std::string>(it->second);
  }
  [[nodiscard]] std::string Required(const std::string& name) const {
    const std::optional<std::string> v = Value(name);
    if (!v) throw UsageError("--" + name + " is required");
    return *v;
  }
  [[nodiscard]] std::optional<double> Number(const std::string& name) const {
    const std::optional<std::string> v = Value(name);
    if (!v) return std::nullopt;
    const std::optional<double> d = ParseDouble(*v);
    if (!d) throw UsageError("--" + name + " '" + *v + "' is not a number");
    return d;
  }
  [[nodiscard]] double Number(const std::string& name, double fallback) const {
    return Number(name).value_or(fallback);
  }
  [[nodiscard]] std::optional<int64_t> Integer(const std::string& name, int64_t min, int64_t max) const {
    const std::optional<std::string> v = Value(name);
    if (!v) return std::nullopt;
    const std::optional<int64_t> n = ParseInt(*v);
    if (!n || *n < min || *n > max) {
      throw UsageError("--" + name + " '" + *v + "' is not an integer in [" + std::to_string(min) + ", " +
                       std::to_string(max) + "]");
    }
    return n;
  }
  [[nodiscard]] int64_t MapId() const {
    const std::optional<int64_t> id = Integer("map", 1, std::numeric_limits<int64_t>::max());
    if (!id) throw UsageError("--map ID is required");
    return *id;
  }
  void ExpectPositional(size_t count, const std::string& what) const {
    if (positional_.size() != count) throw UsageError("expected " + what);
  }

 private:
  std::vector<std::string> positional_;
  std::map<std::string, std::string> values_;
  std::set<std::string> flags_;
};

/// Prints an HTTP error answer ("HTTP 404 map_not_found: map 7 not found") and returns kExitFailure.
int ReportHttpError(const HttpAnswer& answer) {
  const json body = json::parse(answer.body, nullptr, false);
  std::string text = "HTTP " + std::to_string(answer.status);
  if (body.is_object() && body.contains("error") && body["error"].is_object()) {
    text += " " + body["error"].value("code", std::string("?")) + ": " +
            body["error"].value("message", std::string());
  } else if (!answer.body.empty()) {
    text += ": " + answer.body.substr(0, 300);
  }
  std::cerr << "mapfuse: error: " << text << "\n";
  return kExitFailure;
}

bool Ok(const HttpAnswer& answer) { return answer.status >= 200 && answer.status < 300; }

std::string VersionQuery(const Args& args, char separator) {
  const std::optional<int64_t> version = args.Integer("version", 0, std::numeric_limits<int64_t>::max());
  return version ? std::string(1, separator) + "version=" + std::to_string(*version) : std::string();
}

json ParseJsonBody(const HttpAnswer& answer) {
  json body = json::parse(answer.body, nullptr, false);
  if (body.is_discarded())
    throw std::runtime_error("the server's answer is not JSON: " + answer.body.substr(0, 200));
  return body;
}

std::string FormatNumber(double value) {
  char buffer[32];
  std::snprintf(buffer, sizeof buffer, "%.6g", value);
  return buffer;
}

// A number for a query string: shortest round-trip form, '+' of an exponent percent-encoded.
std::string QueryNumber(double value) {
  char buffer[64];
  const auto [end, ec] = std::to_chars(buffer, buffer + sizeof buffer, value);
  std::string out;
  for (const char* c = buffer; c != end; ++c) out += *c == '+' ? std::string("%2B") : std::string(1, *c);
  return out;
}

// ---- maps -------------------------------------------------------------------------------------------

int MapsList(const ServerAddress& server, const Args& args) {
  args.ExpectPositional(0, "no argument: mapfuse maps list");
  const HttpAnswer answer = HttpRequest(server, "GET", "/v1/maps");
  if (!Ok(answer)) return ReportHttpError(answer);
  const json body = ParseJsonBody(answer);
  std::printf("%-6s %-24s %-12s %-8s %s\n", "id", "name", "resolution_m", "version", "leaves");
  for (const json& map : body.value("maps", json::array())) {
    const int64_t leaves = map.contains("stats") ? map["stats"].value("leaves", int64_t{0}) : 0;
    std::printf("%-6lld %-24s %-12s %-8lld %lld\n", static_cast<long long>(map.value("id", int64_t{0})),
                map.value("name", std::string()).c_str(),
                FormatNumber(map.value("resolution_m", 0.0)).c_str(),
                static_cast<long long>(map.value("version", int64_t{0})), static_cast<long long>(leaves));
  }
  return kExitOk;
}

int MapsCreate(const ServerAddress& server, const Args& args) {
  args.ExpectPositional(1, "a name: mapfuse maps create NAME --resolution R");
  const std::optional<double> resolution = args.Number("resolution");
  if (!resolution) throw UsageError("--resolution R is required");
  const json request = {{"name", args.positional()[0]}, {"resolution_m", *resolution}};
  const HttpAnswer answer = HttpRequest(server, "POST", "/v1/maps", request.dump());
  if (!Ok(answer)) return ReportHttpError(answer);
  const json body = ParseJsonBody(answer);
  const int64_t id = body.value("id", int64_t{0});
  std::cerr << "created map " << id << " '" << body.value("name", std::string()) << "' at "
            << FormatNumber(body.value("resolution_m", 0.0)) << " m\n";
  std::printf("%lld\n", static_cast<long long>(id));
  return kExitOk;
}

// ---- queries ----------------------------------------------------------------------------------------

json PointJson(const std::array<double, 3>& p) { return json::array({p[0], p[1], p[2]}); }

// A point on the command line; a bad one is a usage error.
std::array<double, 3> PointArgument(const std::string& text, const char* what) {
  try {
    return ParseVec3(text, what);
  } catch (const InputError& e) {
    throw UsageError(e.what());
  }
}

int QueryPoints(const ServerAddress& server, const Args& args) {
  if (args.positional().empty()) throw UsageError("expected points: mapfuse query points --map ID x,y,z ...");
  const int64_t map = args.MapId();
  json points = json::array();
  for (const std::string& text : args.positional()) points.push_back(PointJson(PointArgument(text, "point")));
  const json request = {{"points", points}};
  const HttpAnswer answer = HttpRequest(
      server, "POST", "/v1/maps/" + std::to_string(map) + "/query/points" + VersionQuery(args, '?'),
      request.dump());
  if (!Ok(answer)) return ReportHttpError(answer);
  const json body = ParseJsonBody(answer);
  const json results = body.value("results", json::array());
  for (size_t i = 0; i < results.size() && i < args.positional().size(); ++i) {
    std::printf("%s %s %s\n", args.positional()[i].c_str(),
                results[i].value("state", std::string("?")).c_str(),
                FormatNumber(results[i].value("probability", 0.0)).c_str());
  }
  std::cerr << "version " << body.value("version", int64_t{-1}) << "\n";
  return kExitOk;
}

int QuerySegment(const ServerAddress& server, const Args& args) {
  args.ExpectPositional(2, "two points: mapfuse query segment --map ID x0,y0,z0 x1,y1,z1");
  const int64_t map = args.MapId();
  const json request = {
      {"segments", json::array({{{"from", PointJson(PointArgument(args.positional()[0], "from"))},
                                 {"to", PointJson(PointArgument(args.positional()[1], "to"))}}})}};
  const HttpAnswer answer = HttpRequest(
      server, "POST", "/v1/maps/" + std::to_string(map) + "/query/segments" + VersionQuery(args, '?'),
      request.dump());
  if (!Ok(answer)) return ReportHttpError(answer);
  const json body = ParseJsonBody(answer);
  const json results = body.value("results", json::array());
  if (results.empty()) throw std::runtime_error("the server answered no segment result");
  const json& r = results[0];
  std::printf("occupied %lld free %lld unknown %lld occupied_runs %lld occupied_length_m %s length_m %s\n",
              static_cast<long long>(r.value("occupied", int64_t{0})),
              static_cast<long long>(r.value("free", int64_t{0})),
              static_cast<long long>(r.value("unknown", int64_t{0})),
              static_cast<long long>(r.value("occupied_runs", int64_t{0})),
              FormatNumber(r.value("occupied_length_m", 0.0)).c_str(),
              FormatNumber(r.value("length_m", 0.0)).c_str());
  std::cerr << "version " << body.value("version", int64_t{-1}) << "\n";
  return kExitOk;
}

// ---- export -----------------------------------------------------------------------------------------

int Export(const ServerAddress& server, const std::string& format, const Args& args) {
  args.ExpectPositional(0, "no argument after the format: mapfuse export FORMAT --map ID -o FILE");
  const int64_t map = args.MapId();
  const std::filesystem::path output = args.Required("output");
  const std::string base = "/v1/maps/" + std::to_string(map);
  std::string target;
  if (format == "bt") {
    target = base + "/octomap.bt" + VersionQuery(args, '?');
  } else if (format == "ot") {
    target = base + "/octomap.ot" + VersionQuery(args, '?');
  } else if (format == "pcd") {
    target = base + "/cloud.pcd" + VersionQuery(args, '?');
  } else if (format == "grid-pgm" || format == "grid-png" || format == "grid-yaml") {
    target = base + "/grid?format=" + format.substr(5);
    if (const auto z = args.Number("z-min")) target += "&z_min=" + QueryNumber(*z);
    if (const auto z = args.Number("z-max")) target += "&z_max=" + QueryNumber(*z);
    target += VersionQuery(args, '&');
  } else {
    throw UsageError("unknown export format '" + format + "' (bt, ot, pcd, grid-pgm, grid-png, grid-yaml)");
  }
  if (format.rfind("grid-", 0) != 0 && (args.Value("z-min") || args.Value("z-max"))) {
    throw UsageError("--z-min / --z-max only apply to grid exports");
  }
  // Written beside the target, then renamed: a failed export never leaves half a file under its name.
  // Opened before the request, so that an unwritable path fails before the download.
  const std::filesystem::path partial = output.string() + ".part";
  std::ofstream out(partial, std::ios::binary | std::ios::trunc);
  if (!out) throw InputError("cannot write " + partial.string());
  HttpAnswer answer;
  try {
    answer = HttpRequest(server, "GET", target);
  } catch (...) {
    out.close();
    std::filesystem::remove(partial);
    throw;
  }
  if (!Ok(answer)) {
    out.close();
    std::filesystem::remove(partial);
    return ReportHttpError(answer);
  }
  out.write(answer.body.data(), static_cast<std::streamsize>(answer.body.size()));
  out.close();
  if (!out) {
    std::filesystem::remove(partial);
    throw InputError("writing " + partial.string() + " failed");
  }
  std::filesystem::rename(partial, output);
  const std::string version = answer.Header("x-mapfuse-version");
  std::cerr << "wrote " << output.string() << ": " << answer.body.size() << " bytes"
            << (version.empty() ? std::string() : ", version " + version) << "\n";
  return kExitOk;
}

// ---- render -----------------------------------------------------------------------------------------

// Writes `bytes` beside `output`, then renames: a failed command never leaves half a file under its name.
void WriteWhole(const std::filesystem::path& output, const std::string& bytes) {
  const std::filesystem::path partial = output.string() + ".part";
  {
    std::ofstream out(partial, std::ios::binary | std::ios::trunc);
    if (!out) throw InputError("cannot write " + partial.string());
    out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
    out.close();
    if (!out) {
      std::filesystem::remove(partial);
      throw InputError("writing " + partial.string() + " failed");
    }
  }
  std::filesystem::rename(partial, output);
}

RenderView ParseView(const std::string& text) {
  if (text == "iso") return RenderView::kIso;
  if (text == "top") return RenderView::kTop;
  if (text == "front") return RenderView::kFront;
  throw UsageError("--view must be iso, top or front");
}

// Fetches the occupied leaves and draws them: --z-min / --z-max keep the leaves whose centre lies in
// the range (e.g. below the ceiling) and fix the colour scale to it.
int Render(const ServerAddress& server, const Args& args) {
  args.ExpectPositional(0, "no argument: mapfuse render --map ID -o FILE.png");
  const int64_t map = args.MapId();
  const std::filesystem::path output = args.Required("output");
  RenderOptions options;
  options.width_px = static_cast<int>(args.Integer("width", 16, 8192).value_or(options.width_px));
  options.height_px = static_cast<int>(args.Integer("height", 16, 8192).value_or(options.height_px));
  if (const auto view = args.Value("view")) options.view = ParseView(*view);
  options.azimuth_deg = args.Number("azimuth");
  options.elevation_deg = args.Number("elevation");
  if (options.elevation_deg && !(*options.elevation_deg >= -90 && *options.elevation_deg <= 90))
    throw UsageError("--elevation must be in -90..90");
  options.perspective = args.Flag("perspective");
  options.legend = !args.Flag("no-legend");
  options.z_min_m = args.Number("z-min");
  options.z_max_m = args.Number("z-max");
  if (options.z_min_m && options.z_max_m && *options.z_max_m < *options.z_min_m)
    throw UsageError("--z-max must be >= --z-min");

  const HttpAnswer answer = HttpRequest(
      server, "GET", "/v1/maps/" + std::to_string(map) + "/voxels?state=occupied" + VersionQuery(args, '&'));
  if (!Ok(answer)) return ReportHttpError(answer);
  const json body = ParseJsonBody(answer);
  std::vector<RenderVoxel> voxels;
  for (const json& v : body.value("voxels", json::array())) {
    const json& c = v.at("center");
    const RenderVoxel voxel{{c.at(0).get<double>(), c.at(1).get<double>(), c.at(2).get<double>()},
                            v.at("size_m").get<double>()};
    if (options.z_min_m && voxel.center_m[2] < *options.z_min_m) continue;
    if (options.z_max_m && voxel.center_m[2] > *options.z_max_m) continue;
    voxels.push_back(voxel);
  }
  const int64_t version = body.value("version", int64_t{-1});
  if (body.value("truncated", false)) {
    std::cerr << "mapfuse: warning: the server listed only " << body.value("count", int64_t{0})
              << " occupied voxels (its max_voxels_per_response); the picture is incomplete\n";
  }
  if (voxels.empty()) {
    throw InputError("map " + std::to_string(map) + " version " + std::to_string(version) +
                     " has no occupied voxels" +
                     (options.z_min_m || options.z_max_m ? " in the z range" : ""));
  }
  WriteWhole(output, EncodePng(RenderVoxels(voxels, options)));
  std::cerr << "wrote " << output.string() << ": " << options.width_px << "x" << options.height_px << ", "
            << voxels.size() << " voxels, version " << version << "\n";
  return kExitOk;
}

// ---- replays ----------------------------------------------------------------------------------------

const std::set<std::string> kReplayValues = {"server",     "map",          "robot",
                                             "voxel-grid", "commit-every", "commit-every-s",
                                             "queue",      "window",       "max-frames"};
const std::set<std::string> kReplayFlags = {"fast", "realtime", "quiet"};

std::set<std::string> With(std::set<std::string> base, std::initializer_list<std::string> more) {
  base.insert(more);
  return base;
}

// Applies the options every replay shares to its session and runs it.
// `default_queue`: frames a replay keeps in flight unless --queue says otherwise. Laser logs use a large
// one: their frames are small, and with odometry most frames are acknowledged only at the next commit
// (acks come in sequence order), so a 64-frame window would cap a replay at 64 frames per commit period.
int RunSession(const ServerAddress& server, const Args& args, SessionConfig session, FrameSource source,
               int default_queue) {
  if (args.Flag("fast") && args.Flag("realtime"))
    throw UsageError("--fast and --realtime exclude each other");
  const int64_t map = args.MapId();
  if (const auto robot = args.Value("robot")) session.robot = *robot;
  if (const auto leaf = args.Number("voxel-grid")) {
    if (*leaf <= 0) throw UsageError("--voxel-grid must be > 0");
    session.voxel_grid_leaf_m = *leaf;
  }
  if (const auto n = args.Integer("commit-every", 1, 1'000'000))
    session.commit_every_frames = static_cast<int>(*n);
  if (const auto s = args.Number("commit-every-s")) session.commit_every_s = *s;
  session.queue_max_frames = static_cast<int>(args.Integer("queue", 1, 4096).value_or(default_queue));

  ReplayOptions options;
  options.realtime = args.Flag("realtime");
  options.window_frames =
      static_cast<int>(args.Integer("window", 1, 4096).value_or(session.queue_max_frames));
  options.progress = !args.Flag("quiet");
  options.progress_carriage_return = isatty(STDERR_FILENO) != 0;
  options.progress_period_s = options.progress_carriage_return ? 0.5 : 5.0;

  std::unique_ptr<StreamTransport> transport;
  try {
    transport = ConnectStream(server, "/v1/maps/" + std::to_string(map) + "/stream");
  } catch (const ConnectError& e) {
    if (e.status() != 0) return ReportHttpError(HttpAnswer{e.status(), {}, e.body()});
    throw;
  }
  const ReplayResult result =
      RunReplay(*transport, BuildHello(session), std::move(source), options, std::cerr);
  std::cerr << SummaryLine(result) << "\n";
  if (result.failed) std::cerr << "mapfuse: error: " << result.failure << "\n";
  if (result.unanswered != 0)
    std::cerr << "mapfuse: error: " << result.unanswered << " frames were never acknowledged\n";
  return result.ok() ? kExitOk : kExitFailure;
}

FrameSource VectorSource(std::vector<OutgoingFrame> frames) {
  auto shared = std::make_shared<std::vector<OutgoingFrame>>(std::move(frames));
  auto next = std::make_shared<size_t>(0);
  return [shared, next]() -> std::optional<OutgoingFrame> {
    if (*next >= shared->size()) return std::nullopt;
    return std::move((*shared)[(*next)++]);
  };
}

size_t MaxFrames(const Args& args) {
  return static_cast<size_t>(args.Integer("max-frames", 0, std::numeric_limits<int64_t>::max()).value_or(0));
}

int ReplayTum(const ServerAddress& server, const Args& args) {
  args.ExpectPositional(1, "a folder: mapfuse replay tum DIR --map ID");
  (void)args.MapId();
  TumReplayOptions options;
  options.intrinsics.fx = args.Number("fx", options.intrinsics.fx);
  options.intrinsics.fy = args.Number("fy", options.intrinsics.fy);
  options.intrinsics.cx = args.Number("cx", options.intrinsics.cx);
  options.intrinsics.cy = args.Number("cy", options.intrinsics.cy);
  options.depth_scale = static_cast<float>(args.Number("depth-scale", options.depth_scale));
  if (options.depth_scale <= 0) throw UsageError("--depth-scale must be > 0");
  options.max_frames = MaxFrames(args);
  options.stride = static_cast<size_t>(args.Integer("stride", 1, 1'000'000).value_or(1));
  options.send_color = args.Flag("color");
  if (const auto source = args.Value("pose-source")) {
    const auto parsed = ParsePoseSource(*source);
    if (!parsed || (*parsed != PoseSource::kClient && *parsed != PoseSource::kRgbdSlam)) {
      throw UsageError("replay tum --pose-source is client (the ground truth) or rgbd_slam, not '" + *source + "'");
    }
    options.pose_source = *parsed;
  }
  if (const auto json = args.Value("slam-options")) {
    if (options.pose_source != PoseSource::kRgbdSlam) throw UsageError("--slam-options is for --pose-source rgbd_slam");
    options.slam_options_json = *json;
  }
  options.min_range_m = args.Number("min-range");
  options.max_range_m = args.Number("max-range");
  TumAssociationOptions association_options;
  association_options.max_pose_gap_s = args.Number("max-pose-gap", association_options.max_pose_gap_s);

  const TumAssociation association = AssociateTum(args.positional()[0], association_options);
  std::vector<TumFrame> frames = SelectTumFrames(association, options);
  if (frames.empty()) {
    throw InputError(args.positional()[0] + ": none of the " + std::to_string(association.depth_images) +
                     " depth images has a ground-truth pose");
  }
  const DepthImage first = LoadDepthPng(frames.front().depth_path, options.depth_scale);
  Intrinsics intrinsics = options.intrinsics;
  intrinsics.width = first.width;
  intrinsics.height = first.height;
  std::cerr << "tum: " << association.depth_images << " depth images, " << association.without_pose
            << " without a pose, sending " << frames.size() << " of " << intrinsics.width << "x"
            << intrinsics.height << (options.send_color ? " with colour" : "") << "\n";
  if (options.pose_source == PoseSource::kRgbdSlam) {
    std::cerr << "tum: no poses sent; the server's RGB-D SLAM tracks the camera from the first ground-truth pose\n";
  }
  SessionConfig session = TumSession(options, intrinsics, frames.front().T_map_camera);
  return RunSession(server, args, std::move(session),
                    TumFrameSource(std::move(frames), options, intrinsics, std::cerr), kSmallQueue);
}

// --odometry-noise T,R,B and --seed into the CARMEN options (replay carmen --pose-source rbpf, eval).
void ReadNoiseOptions(const Args& args, CarmenReplayOptions& options) {
  if (const auto noise = args.Value("odometry-noise")) {
    const std::array<double, 3> v = ParseVec3(*noise, "--odometry-noise (fraction,deg_per_m,scale_bias)");
    if (v[0] < 0 || v[1] < 0 || !(v[2] > -1 && v[2] < 1)) {
      throw UsageError("--odometry-noise: the fraction and deg/m must be >= 0, the scale bias in (-1, 1)");
    }
    options.noise_translation_fraction = v[0];
    options.noise_rotation_deg_per_m = v[1];
    options.noise_scale_bias = v[2];
  }
  if (args.Value("seed")) {
    options.seed = static_cast<uint64_t>(args.Integer("seed", 0, std::numeric_limits<int64_t>::max()).value_or(1));
  }
}

// --rbpf-options JSON (replay carmen|breezy --pose-source rbpf): RbpfOptions fields by name.
std::string RbpfOptionsJson(const Args& args, PoseSource source) {
  const auto text = args.Value("rbpf-options");
  if (!text) return {};
  if (source != PoseSource::kRbpf) throw UsageError("--rbpf-options is for --pose-source rbpf");
  const json extra = json::parse(*text, nullptr, false);
  if (!extra.is_object()) throw UsageError("--rbpf-options must be a JSON object, e.g. '{\"match_gate_sigma\": 20}'");
  if (extra.contains("kind")) throw UsageError("--rbpf-options must not set kind");
  return extra.dump();
}

int ReplayCarmen(const ServerAddress& server, const Args& args) {
  args.ExpectPositional(1, "a log: mapfuse replay carmen LOG --map ID");
  (void)args.MapId();
  CarmenReplayOptions options;
  if (const auto source = args.Value("pose-source")) {
    const std::optional<PoseSource> parsed = ParsePoseSource(*source);
    if (!parsed || *parsed == PoseSource::kRgbdSlam) throw UsageError("--pose-source must be client, odometry or rbpf");
    options.pose_source = *parsed;
  }
  ReadNoiseOptions(args, options);
  if ((args.Value("odometry-noise") || args.Value("seed") || args.Value("particles")) &&
      options.pose_source != PoseSource::kRbpf) {
    throw UsageError("--odometry-noise, --seed and --particles are for --pose-source rbpf");
  }
  options.particles = static_cast<int>(args.Integer("particles", 1, 100).value_or(options.particles));
  options.max_range_m = args.Number("max-range", options.max_range_m);
  if (options.max_range_m <= 0) throw UsageError("--max-range must be > 0");
  options.laser_height_m = args.Number("laser-height", options.laser_height_m);
  if (const auto misses = args.Value("misses")) {
    if (*misses != "free" && *misses != "no-return") throw UsageError("--misses must be free or no-return");
    options.misses_are_free = *misses == "free";
  }
  if (const auto stamps = args.Value("timestamps")) {
    if (*stamps == "auto") {
      options.stamps = StampMode::kAuto;
    } else if (*stamps == "log") {
      options.stamps = StampMode::kLog;
    } else if (*stamps == "synthetic") {
      options.stamps = StampMode::kSynthetic;
    } else {
      throw UsageError("--timestamps must be auto, log or synthetic");
    }
  }
  options.max_scans = MaxFrames(args);
  const CarmenLog log = ReadCarmenLog(args.positional()[0]);
  CarmenFrames frames = BuildCarmenFrames(log, options);
  std::cerr << "carmen: " << log.laser_count << " FLASER, " << log.odom_count << " ODOM; "
            << (frames.log_stamps ? "the log's timestamps" : "synthetic timestamps (the log's are unusable)")
            << "; sending " << frames.scans << " scans";
  if (options.pose_source == PoseSource::kOdometry) {
    std::cerr << " and " << frames.odometry << " odometry (" << frames.dropped_odometry
              << " ODOM dropped: stamp missing or going back)";
  }
  if (options.pose_source == PoseSource::kRbpf) {
    std::cerr << " with noisy odometry (" << options.noise_translation_fraction << " of the distance, "
              << options.noise_rotation_deg_per_m << " deg/m, scale bias " << options.noise_scale_bias << ", seed "
              << options.seed << ") for the server's RBPF (" << options.particles << " particles)";
  }
  std::cerr << "\n";
  SessionConfig config = CarmenSession(options);
  config.rbpf_options_json = RbpfOptionsJson(args, options.pose_source);
  if (frames.first_pose) {
    // The filter starts at the log's first pose: its trajectory is then comparable to the log's.
    config.initial_pose = PlanarPose7(frames.first_pose->x_m, frames.first_pose->y_m, frames.first_pose->theta_rad);
  }
  return RunSession(server, args, config, VectorSource(std::move(frames.frames)), kLargeQueue);
}

int EvalRelations(const Args& args) {
  if (args.positional().empty() || args.positional().size() > 2) {
    throw UsageError("eval relations takes REFERENCE and an optional ESTIMATE");
  }
  CarmenReplayOptions carmen;
  carmen.max_scans = MaxFrames(args);
  ReadNoiseOptions(args, carmen);
  RelationOptions options;
  options.random_pairs = static_cast<size_t>(args.Integer("random-pairs", 0, 10'000'000).value_or(500));
  options.max_separation = static_cast<size_t>(args.Integer("max-separation", 1, 1'000'000).value_or(50));
  options.max_stamp_gap_s = args.Number("max-stamp-gap", options.max_stamp_gap_s);
  if (!(options.max_stamp_gap_s >= 0)) throw UsageError("--max-stamp-gap must be >= 0");
  const std::vector<StampedPlanar> reference = ReadTrajectory(args.positional()[0], carmen);
  auto print = [&](const char* what, const RelationReport& r) {
    std::printf("%-9s translation %.4f +- %.4f m, rotation %.4f +- %.4f deg over %zu relations (%zu unmatched)\n",
                what, r.translation_mean_m, r.translation_std_m, r.rotation_mean_rad * 180 / M_PI,
                r.rotation_std_rad * 180 / M_PI, r.relations, r.unmatched);
  };
  if (args.Value("odometry-noise") || args.Value("seed")) {
    std::vector<CarmenScanPose> ref_poses;
    for (const auto& p : reference) ref_poses.push_back({p.stamp_ns, p.x_m, p.y_m, p.theta_rad});
    std::vector<StampedPlanar> odometry;
    for (const auto& p : NoisyOdometry(ref_poses, carmen)) odometry.push_back({p.stamp_ns, p.x_m, p.y_m, p.theta_rad});
    print("odometry", RelationError(reference, odometry, options));
  }
  if (args.positional().size() == 2) {
    print("estimate", RelationError(reference, ReadTrajectory(args.positional()[1], carmen), options));
  }
  return kExitOk;
}

std::vector<vslam::StampedPose> ReadTumPoses(const std::string& path) {
  std::vector<vslam::StampedPose> out;
  for (const TumPose& p : ReadTumTrajectory(path)) {
    vslam::StampedPose pose;
    pose.stamp_ns = p.stamp_ns;
    pose.T_world_camera.translation() = Eigen::Vector3d(p.T_map_camera[0], p.T_map_camera[1], p.T_map_camera[2]);
    pose.T_world_camera.linear() =
        Eigen::Quaterniond(p.T_map_camera[6], p.T_map_camera[3], p.T_map_camera[4], p.T_map_camera[5]).toRotationMatrix();
    out.push_back(pose);
  }
  return out;
}

nlohmann::json SummaryJson(const vslam::ErrorSummary& s, double unit) {
  return {{"rmse", s.rmse * unit}, {"mean", s.mean * unit}, {"median", s.median * unit}, {"std", s.std * unit},
          {"min", s.min * unit},   {"max", s.max * unit}};
}

// The lines evaluate_ate.py / evaluate_rpe.py --verbose print, so that figures compare at a glance.
void PrintSummary(const std::string& prefix, const vslam::ErrorSummary& s, double unit, const char* unit_name) {
  const std::pair<const char*, double> rows[] = {{"rmse", s.rmse}, {"mean", s.mean}, {"median", s.median},
                                                 {"std", s.std},   {"min", s.min},   {"max", s.max}};
  for (const auto& [name, value] : rows) std::printf("%s.%s %f %s\n", prefix.c_str(), name, value * unit, unit_name);
}

// Runs an evaluation, turning its bad-input errors (too few matches...) into the CLI's input errors.
template <typename F>
auto Evaluate(F&& f) {
  try {
    return f();
  } catch (const core::Error& e) {
    throw InputError(e.reason() + ": " + e.what());
  }
}

int EvalAte(const Args& args) {
  if (args.positional().size() != 2) throw UsageError("eval ate takes REFERENCE and ESTIMATE (TUM files)");
  vslam::AteOptions options;
  options.association.max_difference_s = args.Number("max-difference", options.association.max_difference_s);
  options.association.offset_s = args.Number("offset", 0.0);
  if (!(options.association.max_difference_s >= 0)) throw UsageError("--max-difference must be >= 0");
  const std::string align = args.Value("align").value_or("rigid");
  if (align == "rigid") {
    options.alignment = vslam::Alignment::kRigid;
  } else if (align == "sim3") {
    options.alignment = vslam::Alignment::kSimilarity;
  } else if (align == "none") {
    options.alignment = vslam::Alignment::kNone;
  } else {
    throw UsageError("--align is rigid, sim3 or none, not '" + align + "'");
  }
  const auto reference = ReadTumPoses(args.positional()[0]);
  const auto estimate = ReadTumPoses(args.positional()[1]);
  const vslam::AteResult r = Evaluate([&] { return vslam::ComputeAte(reference, estimate, options); });
  if (args.Flag("json")) {
    const Eigen::Quaterniond q(r.T_reference_estimate.linear());
    const Eigen::Vector3d t = r.T_reference_estimate.translation();
    nlohmann::json out = {{"compared_pose_pairs", r.translation_m.count},
                          {"reference_poses", r.reference_poses},
                          {"estimate_poses", r.estimate_poses},
                          {"absolute_translational_error_m", SummaryJson(r.translation_m, 1.0)},
                          {"T_reference_estimate", {t.x(), t.y(), t.z(), q.x(), q.y(), q.z(), q.w()}},
                          {"scale", r.scale}};
    std::printf("%s\n", out.dump(2).c_str());
    return kExitOk;
  }
  std::printf("compared_pose_pairs %zu pairs\n", r.translation_m.count);
  PrintSummary("absolute_translational_error", r.translation_m, 1.0, "m");
  if (options.alignment == vslam::Alignment::kSimilarity) std::printf("scale %f\n", r.scale);
  return kExitOk;
}

int EvalRpe(const Args& args) {
  if (args.positional().size() != 2) throw UsageError("eval rpe takes REFERENCE and ESTIMATE (TUM files)");
  vslam::RpeOptions options;
  options.delta = args.Number("delta", 1.0);
  if (!(options.delta > 0) || !std::isfinite(options.delta)) throw UsageError("--delta must be > 0");
  const std::string unit = args.Value("delta-unit").value_or("s");
  if (unit == "s") {
    options.unit = vslam::DeltaUnit::kSeconds;
  } else if (unit == "m") {
    options.unit = vslam::DeltaUnit::kMetres;
  } else if (unit == "rad") {
    options.unit = vslam::DeltaUnit::kRadians;
  } else if (unit == "deg") {
    options.unit = vslam::DeltaUnit::kRadians;
    options.delta *= M_PI / 180;
  } else if (unit == "f") {
    options.unit = vslam::DeltaUnit::kFrames;
  } else {
    throw UsageError("--delta-unit is s, m, rad, deg or f, not '" + unit + "'");
  }
  options.fixed_delta = !args.Flag("all-pairs");
  options.max_pairs = static_cast<size_t>(args.Integer("max-pairs", 0, 100'000'000).value_or(10'000));
  options.seed = static_cast<uint64_t>(args.Integer("seed", 0, std::numeric_limits<int64_t>::max()).value_or(1));
  options.offset_s = args.Number("offset", 0.0);
  const auto reference = ReadTumPoses(args.positional()[0]);
  const auto estimate = ReadTumPoses(args.positional()[1]);
  const vslam::RpeResult r = Evaluate([&] { return vslam::ComputeRpe(reference, estimate, options); });
  if (args.Flag("json")) {
    nlohmann::json out = {{"compared_pose_pairs", r.translation_m.count},
                          {"pairs_skipped", r.pairs_skipped},
                          {"translational_error_m", SummaryJson(r.translation_m, 1.0)},
                          {"rotational_error_deg", SummaryJson(r.rotation_rad, 180 / M_PI)}};
    std::printf("%s\n", out.dump(2).c_str());
    return kExitOk;
  }
  std::printf("compared_pose_pairs %zu pairs\n", r.translation_m.count);
  PrintSummary("translational_error", r.translation_m, 1.0, "m");
  PrintSummary("rotational_error", r.rotation_rad, 180 / M_PI, "deg");
  return kExitOk;
}

// Query parameter value, percent-encoded.
std::string UrlValue(const std::string& text) {
  std::string out;
  for (unsigned char c : text) {
    if (std::isalnum(c) || c == '-' || c == '_' || c == '.' || c == '~' || c == ',') {
      out.push_back(static_cast<char>(c));
    } else {
      char hex[4];
      std::snprintf(hex, sizeof hex, "%%%02X", c);
      out += hex;
    }
  }
  return out;
}

int EvalEntropy(const ServerAddress& server, const Args& args) {
  std::string text;
  std::string where;
  if (!args.positional().empty()) {
    args.ExpectPositional(1, "one grid JSON file, or --map ID");
    if (args.Value("map") || args.Value("session") || args.Value("z-min") || args.Value("z-max") || args.Value("version")) {
      throw UsageError("eval entropy takes a FILE or --map ID [--session SID | --z-min Z --z-max Z --version V], not both");
    }
    where = args.positional()[0];
    std::ifstream in(where, std::ios::binary);
    if (!in) throw InputError("cannot read " + where);
    text.assign(std::istreambuf_iterator<char>(in), {});
  } else {
    const std::string base = "/v1/maps/" + std::to_string(args.MapId());
    std::string target;
    if (const auto sid = args.Value("session")) {
      if (args.Value("z-min") || args.Value("z-max") || args.Value("version")) {
        throw UsageError("--z-min, --z-max and --version are for the map's grid, not a session's");
      }
      target = base + "/sessions/" + UrlValue(*sid) + "/grid?format=json";
    } else {
      target = base + "/grid?format=json&values=percent";
      if (const auto z = args.Number("z-min")) target += "&z_min=" + QueryNumber(*z);
      if (const auto z = args.Number("z-max")) target += "&z_max=" + QueryNumber(*z);
      target += VersionQuery(args, '&');
    }
    const HttpAnswer answer = HttpRequest(server, "GET", target);
    if (!Ok(answer)) return ReportHttpError(answer);
    text = answer.body;
    where = target;
  }
  const GridEntropy e = ComputeGridEntropy(ReadGridJson(text, where));
  std::printf("entropy %.4f bits per known cell (%.0f bits over %zu known cells, %zu occupied)\n", e.mean_bits,
              e.sum_bits, e.known_cells, e.occupied_cells);
  if (e.trinary && e.known_cells > 0) {
    std::cerr << "note: every known cell is 0 or 100 (a trinary grid): its entropy is 0 whatever the map; "
                 "a map's grid needs values=percent\n";
  }
  return kExitOk;
}

int ReplayBreezy(const ServerAddress& server, const Args& args) {
  args.ExpectPositional(1, "a log: mapfuse replay breezy FILE --map ID");
  (void)args.MapId();
  BreezyModel model;
  model.laser_height_m = args.Number("laser-height", model.laser_height_m);
  model.detection_margin = static_cast<size_t>(args.Integer("detection-margin", 0, 340).value_or(70));
  if (const auto zeros = args.Value("zeros")) {
    if (*zeros != "miss" && *zeros != "no-return") throw UsageError("--zeros must be miss or no-return");
    model.zero_is_miss = *zeros == "miss";
  }
  if (const auto order = args.Value("beam-order")) {
    if (*order != "ccw" && *order != "cw") throw UsageError("--beam-order must be ccw or cw");
    model.clockwise = *order == "cw";
  }
  SessionConfig config = BreezySession(model);
  if (const auto source = args.Value("pose-source")) {
    const std::optional<PoseSource> parsed = ParsePoseSource(*source);
    if (!parsed || *parsed == PoseSource::kClient || *parsed == PoseSource::kRgbdSlam) {
      throw UsageError("--pose-source must be odometry or rbpf (the log has no poses)");
    }
    config.pose_source = *parsed;
  }
  if ((args.Value("seed") || args.Value("particles")) && config.pose_source != PoseSource::kRbpf) {
    throw UsageError("--seed and --particles are for --pose-source rbpf");
  }
  config.rbpf_particles = static_cast<int>(args.Integer("particles", 1, 100).value_or(config.rbpf_particles));
  config.rbpf_seed = static_cast<uint64_t>(args.Integer("seed", 0, std::numeric_limits<int64_t>::max()).value_or(1));
  config.rbpf_options_json = RbpfOptionsJson(args, config.pose_source);
  const std::vector<BreezyRecord> records = ReadBreezyLog(args.positional()[0], model);
  std::vector<OutgoingFrame> frames = BuildBreezyFrames(records, model, MaxFrames(args));
  std::cerr << "breezy: " << records.size() << " scans of " << model.ranges << " ranges; sending "
            << frames.size() / 2 << " scans with wheel odometry"
            << (config.pose_source == PoseSource::kRbpf ? " for the server's RBPF" : "") << "\n";
  return RunSession(server, args, config, VectorSource(std::move(frames)), kLargeQueue);
}

// ---- initial guesses, merging, comparison (docs/merging.md) ---------------------------------------


int InitialGuessUpload(const ServerAddress& server, const Args& args) {
  args.ExpectPositional(1, "a model file: mapfuse initial-guess upload FILE --map ID");
  const int64_t map = args.MapId();
  const std::filesystem::path file = args.positional()[0];
  std::ifstream in(file, std::ios::binary);
  if (!in) throw UsageError("cannot read " + file.string());
  const std::string bytes((std::istreambuf_iterator<char>(in)), {});
  std::string query;
  auto add = [&](const char* option, const char* param) {
    if (const auto v = args.Value(option)) query += std::string(query.empty() ? "?" : "&") + param + "=" + UrlValue(*v);
  };
  add("format", "format");
  add("name", "name");
  add("units", "units");
  add("scale", "scale");
  add("T-map-model", "T_map_model");
  add("translation", "translation");
  add("rpy-deg", "rpy_deg");
  if (!args.Value("name")) query += std::string(query.empty() ? "?" : "&") + "name=" + UrlValue(file.filename().string());
  const HttpAnswer answer = HttpRequest(server, "POST", "/v1/maps/" + std::to_string(map) + "/initial-guess" + query,
                                        bytes, "application/octet-stream");
  if (!Ok(answer)) return ReportHttpError(answer);
  const json g = ParseJsonBody(answer);
  std::cerr << "initial guess " << g.value("id", int64_t{0}) << " '" << g.value("name", std::string()) << "': "
            << g.value("kind", std::string()) << ", " << g.value("points", uint64_t{0}) << " points";
  if (g.value("kind", std::string()) == "mesh") {
    std::cerr << ", " << g.value("triangles", uint64_t{0}) << " triangles, "
              << (g.value("closed", false) ? "closed, " + std::to_string(g.value("enclosed_voxels", uint64_t{0})) +
                                                 " enclosed voxels"
                                           : std::string("open"));
  }
  std::cerr << "\n";
  std::printf("%lld\n", static_cast<long long>(g.value("id", int64_t{0})));
  return kExitOk;
}

int InitialGuessList(const ServerAddress& server, const Args& args) {
  args.ExpectPositional(0, "no argument: mapfuse initial-guess list --map ID");
  const HttpAnswer answer =
      HttpRequest(server, "GET", "/v1/maps/" + std::to_string(args.MapId()) + "/initial-guess");
  if (!Ok(answer)) return ReportHttpError(answer);
  const json body = ParseJsonBody(answer);  // (a range-for over a member of a temporary would dangle)
  for (const json& g : body["initial_guesses"]) {
    std::printf("%lld\t%s\t%s\t%s\t%llu points\n", static_cast<long long>(g.value("id", int64_t{0})),
                g.value("name", std::string()).c_str(), g.value("kind", std::string()).c_str(),
                g.value("format", std::string()).c_str(),
                static_cast<unsigned long long>(g.value("points", uint64_t{0})));
  }
  return kExitOk;
}

int InitialGuessAlign(const ServerAddress& server, const Args& args) {
  args.ExpectPositional(0, "no argument: mapfuse initial-guess align --map ID --ig IG");
  const std::optional<int64_t> ig = args.Integer("ig", 1, std::numeric_limits<int64_t>::max());
  if (!ig) throw UsageError("--ig IG is required");
  json request = json::object();
  if (const auto m = args.Value("method")) request["method"] = *m;
  if (const auto c = args.Number("max-correspondence")) request["max_correspondence_m"] = *c;
  if (args.Flag("apply")) request["apply"] = true;
  const HttpAnswer answer = HttpRequest(
      server, "POST", "/v1/maps/" + std::to_string(args.MapId()) + "/initial-guess/" + std::to_string(*ig) + "/align",
      request.dump());
  if (!Ok(answer)) return ReportHttpError(answer);
  const json a = ParseJsonBody(answer);
  std::printf("%s\n", a.dump(2).c_str());
  return kExitOk;
}

int Merge(const ServerAddress& server, const Args& args) {
  args.ExpectPositional(0, "no argument: mapfuse merge --map ID --ig IG --strategy S");
  const std::optional<int64_t> ig = args.Integer("ig", 1, std::numeric_limits<int64_t>::max());
  if (!ig) throw UsageError("--ig IG is required");
  json request = {{"strategy", args.Required("strategy")}, {"initial_guess", *ig}};
  if (const auto seq = args.Value("sequence")) {
    json steps = json::array();
    size_t start = 0;
    while (start <= seq->size()) {
      const size_t comma = seq->find(',', start);
      steps.push_back(seq->substr(start, comma == std::string::npos ? std::string::npos : comma - start));
      if (comma == std::string::npos) break;
      start = comma + 1;
    }
    request["sequence"] = steps;
  }
  auto number = [&](const char* option, const char* field) {
    if (const auto v = args.Number(option)) request[field] = *v;
  };
  number("ig-probability", "ig_probability");
  number("prior-probability", "prior_probability");
  number("enclosed-probability", "enclosed_probability");
  number("free-probability", "free_probability");
  if (const auto e = args.Value("enclosed")) request["enclosed"] = *e;
  const HttpAnswer answer =
      HttpRequest(server, "PUT", "/v1/maps/" + std::to_string(args.MapId()) + "/merge", request.dump());
  if (!Ok(answer)) return ReportHttpError(answer);
  const json m = ParseJsonBody(answer);
  std::cerr << (m.value("created_version", false) ? "merged into version " : "no change: still version ")
            << m.value("version", uint64_t{0}) << " (" << m.value("changed_leaves", uint64_t{0})
            << " leaves changed, " << m.value("measurements", uint64_t{0}) << " recorded scans)\n";
  std::printf("%llu\n", static_cast<unsigned long long>(m.value("version", uint64_t{0})));
  return kExitOk;
}

int Compare(const ServerAddress& server, const Args& args) {
  args.ExpectPositional(0, "no argument: mapfuse compare --map ID --reference ID");
  const std::optional<int64_t> reference = args.Integer("reference", 1, std::numeric_limits<int64_t>::max());
  if (!reference) throw UsageError("--reference ID is required");
  std::string query = "?reference=" + std::to_string(*reference);
  if (const auto v = args.Value("version")) query += "&version=" + UrlValue(*v);
  if (const auto v = args.Value("reference-version")) query += "&reference_version=" + UrlValue(*v);
  if (const auto v = args.Value("openings")) query += "&openings=" + UrlValue(*v);
  if (const auto v = args.Value("interior")) query += "&interior=" + UrlValue(*v);
  const HttpAnswer answer = HttpRequest(server, "GET", "/v1/maps/" + std::to_string(args.MapId()) + "/compare" + query);
  if (!Ok(answer)) return ReportHttpError(answer);
  const json c = ParseJsonBody(answer);
  if (args.Flag("json")) {
    std::printf("%s\n", c.dump().c_str());
    return kExitOk;
  }
  auto share = [&](const char* key) {
    return c[key].is_number() ? FormatNumber(c[key].get<double>()) : std::string("-");
  };
  std::printf("completeness\t%s\nprecision\t%s\nopenings_preserved\t%s\nunknown_inside\t%s\n",
              share("completeness").c_str(), share("precision").c_str(), share("openings_preserved").c_str(),
              share("unknown_inside").c_str());
  std::cerr << "map " << c.value("map", int64_t{0}) << " v" << c.value("version", uint64_t{0}) << " against "
            << c.value("reference", int64_t{0}) << " v" << c.value("reference_version", uint64_t{0}) << "\n";
  return kExitOk;
}

// ---- dispatch ---------------------------------------------------------------------------------------

int Main(std::vector<std::string> tokens) {
  // --server may come before the command (and, being in every command's options, after it).
  std::string server_url = kDefaultServer;
  const char* env_token = std::getenv("MAPFUSE_TOKEN");
  std::string api_token = env_token != nullptr ? env_token : "";
  while (!tokens.empty() && tokens.front().rfind("-", 0) == 0) {
    const std::string token = tokens.front();
    if (token == "-h" || token == "--help") {
      std::cout << kUsage;
      return kExitOk;
    }
    if (token == "--server" && tokens.size() >= 2) {
      server_url = tokens[1];
      tokens.erase(tokens.begin(), tokens.begin() + 2);
    } else if (token.rfind("--server=", 0) == 0) {
      server_url = token.substr(9);
      tokens.erase(tokens.begin());
    } else if (token == "--token" && tokens.size() >= 2) {
      api_token = tokens[1];
      tokens.erase(tokens.begin(), tokens.begin() + 2);
    } else if (token.rfind("--token=", 0) == 0) {
      api_token = token.substr(8);
      tokens.erase(tokens.begin());
    } else {
      throw UsageError("unknown option " + token + " before the command");
    }
  }
  if (tokens.size() < 2)
    throw UsageError(tokens.empty() ? "no command" : "incomplete command '" + tokens[0] + "'");
  const std::string group = tokens[0];
  const std::string command = tokens[1];
  const std::vector<std::string> rest(tokens.begin() + 2, tokens.end());
  auto parse = [&](const std::set<std::string>& values, const std::set<std::string>& flags) {
    Args args(rest, With(values, {"server", "token"}), flags);
    if (const auto url = args.Value("server")) server_url = *url;
    if (const auto token = args.Value("token")) api_token = *token;
    return args;
  };
  auto address = [&] {
    ServerAddress server = ParseServerUrl(server_url);
    server.token = api_token;
    return server;
  };

  if (group == "maps" && command == "list") {
    const Args args = parse({}, {});
    return MapsList(address(), args);
  }
  if (group == "maps" && command == "create") {
    const Args args = parse({"resolution"}, {});
    return MapsCreate(address(), args);
  }
  if (group == "query" && command == "points") {
    const Args args = parse({"map", "version"}, {});
    return QueryPoints(address(), args);
  }
  if (group == "query" && (command == "segment" || command == "segments")) {
    const Args args = parse({"map", "version"}, {});
    return QuerySegment(address(), args);
  }
  if (group == "export") {
    const Args args = parse({"map", "output", "version", "z-min", "z-max"}, {});
    return Export(address(), command, args);
  }
  if (group == "initial-guess" && command == "upload") {
    const Args args =
        parse({"map", "format", "name", "units", "scale", "T-map-model", "translation", "rpy-deg"}, {});
    return InitialGuessUpload(address(), args);
  }
  if (group == "initial-guess" && command == "list") {
    return InitialGuessList(address(), parse({"map"}, {}));
  }
  if (group == "initial-guess" && command == "align") {
    return InitialGuessAlign(address(), parse({"map", "ig", "method", "max-correspondence"}, {"apply"}));
  }
  if (group == "merge" || group == "compare") {
    // No subcommand: the first word is an option.
    std::vector<std::string> all(tokens.begin() + 1, tokens.end());
    const bool merge = group == "merge";
    Args args(all,
              merge ? std::set<std::string>{"server", "map", "ig", "strategy", "sequence", "ig-probability",
                                            "prior-probability", "enclosed", "enclosed-probability", "free-probability"}
                    : std::set<std::string>{"server", "map", "reference", "version", "reference-version", "openings",
                                            "interior"},
              merge ? std::set<std::string>{} : std::set<std::string>{"json"});
    if (const auto url = args.Value("server")) server_url = *url;
    return merge ? Merge(address(), args) : Compare(address(), args);
  }
  if (group == "render") {
    // No subcommand: put the first word back among the options.
    std::vector<std::string> all(tokens.begin() + 1, tokens.end());
    Args args(all,
              {"server", "map", "output", "version", "z-min", "z-max", "width", "height", "view", "azimuth",
               "elevation"},
              {"perspective", "no-legend"});
    if (const auto url = args.Value("server")) server_url = *url;
    return Render(address(), args);
  }
  if (group == "replay" && command == "tum") {
    const Args args = parse(With(kReplayValues, {"fx", "fy", "cx", "cy", "depth-scale", "stride", "min-range",
                                                 "max-range", "max-pose-gap", "pose-source", "slam-options"}),
                            With(kReplayFlags, {"color"}));
    return ReplayTum(address(), args);
  }
  if (group == "replay" && command == "carmen") {
    const Args args =
        parse(With(kReplayValues, {"pose-source", "max-range", "laser-height", "timestamps", "misses",
                                   "odometry-noise", "seed", "particles", "rbpf-options"}),
              kReplayFlags);
    return ReplayCarmen(address(), args);
  }
  if (group == "eval" && command == "relations") {
    const Args args = parse({"odometry-noise", "seed", "random-pairs", "max-separation", "max-stamp-gap", "max-frames"}, {});
    return EvalRelations(args);
  }
  if (group == "eval" && command == "ate") {
    return EvalAte(parse({"max-difference", "offset", "align"}, {"json"}));
  }
  if (group == "eval" && command == "rpe") {
    return EvalRpe(parse({"delta", "delta-unit", "max-pairs", "seed", "offset"}, {"all-pairs", "json"}));
  }
  if (group == "eval" && command == "entropy") {
    const Args args = parse({"map", "session", "z-min", "z-max", "version"}, {});
    return EvalEntropy(address(), args);
  }
  if (group == "replay" && command == "breezy") {
    const Args args = parse(
        With(kReplayValues, {"laser-height", "detection-margin", "zeros", "beam-order", "pose-source", "seed", "particles",
                                      "rbpf-options"}), kReplayFlags);
    return ReplayBreezy(address(), args);
  }
  throw UsageError("unknown command '" + group + " " + command + "'");
}

}  // namespace
}  // namespace mapfuse::tools

int main(int argc, char** argv) {
  using namespace mapfuse::tools;
  try {
    return Main(std::vector<std::string>(argv + 1, argv + argc));
  } catch (const UsageError& e) {
    std::cerr << "mapfuse: " << e.what() << "\n\n" << kUsage;
    return kExitUsage;
  } catch (const InputError& e) {
    std::cerr << "mapfuse: error: " << e.what() << "\n";
    return kExitFailure;
  } catch (const ConnectError& e) {
    std::cerr << "mapfuse: error: " << e.what() << "\n";
    return kExitFailure;
  } catch (const std::exception& e) {
    std::cerr << "mapfuse: error: " << e.what() << "\n";
    return kExitFailure;
  }
}
