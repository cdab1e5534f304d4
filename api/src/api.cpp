// REST routes. Each handler validates its whole input before it changes anything, so a rejected
// request leaves the map and its versions as they were.
#include "mapfuse/api/api.h"

#include <cerrno>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <future>
#include <sstream>
#include <thread>

#include "auth.h"
#include "cloud_io.h"
#include "grid_io.h"
#include "initial_guess.h"
#include "json_io.h"
#include "map_service.h"
#include "refusion.h"
#include "stream_session.h"
#include "mapfuse/core/error.h"
#include "mapfuse/storage/store.h"

namespace mapfuse::api {
namespace {

using core::Error;
using core::ErrorCode;
using core::ThrowInvalid;

constexpr char kApiVersion[] = "v1";

int StatusOf(ErrorCode code) {
  switch (code) {
    case ErrorCode::kInvalidArgument:
      return 400;
    case ErrorCode::kUnauthorized:
      return 401;
    case ErrorCode::kForbidden:
      return 403;
    case ErrorCode::kNotFound:
      return 404;
    case ErrorCode::kMethodNotAllowed:
      return 405;
    case ErrorCode::kConflict:
      return 409;
    case ErrorCode::kPayloadTooLarge:
      return 413;
    case ErrorCode::kUnsupportedMediaType:
      return 415;
    case ErrorCode::kUnprocessable:
      return 422;
    case ErrorCode::kTooManyRequests:
      return 429;
    case ErrorCode::kUnavailable:
      return 503;
    case ErrorCode::kInsufficientStorage:
      return 507;
    case ErrorCode::kStorage:
    case ErrorCode::kInternal:
      break;
  }
  return 500;
}

Response ErrorResponse(int status, const std::string& code, const std::string& message) {
  return JsonResponse(status, {{"error", {{"code", code}, {"message", message}}}});
}

// A map being restored after a start is served within seconds (the biggest maps' restore time):
// clients should come back after this long.
constexpr int kLoadingRetryAfterS = 1;

// The answer to a client error (not kStorage/kInternal, which hide their message).
Response ErrorResponseOf(const Error& e) {
  Response r = ErrorResponse(StatusOf(e.code()), e.reason(), e.what());
  if (e.reason() == "map_loading") r.headers.emplace_back("Retry-After", std::to_string(kLoadingRetryAfterS));
  return r;
}

[[noreturn]] void TooLarge(const std::string& reason, const std::string& message) {
  throw Error(ErrorCode::kPayloadTooLarge, reason, message);
}

[[noreturn]] void UnsupportedType(const std::string& type, const std::string& allowed) {
  throw Error(ErrorCode::kUnsupportedMediaType, "unsupported_media_type",
              "unsupported Content-Type '" + type + "'; expected " + allowed);
}

bool IsOctetStream(const std::string& type) { return type == "application/octet-stream"; }

// A map id in a path: digits only (strtoll alone takes " 1" and "+1" for map 1), 1 to INT64_MAX.
std::optional<int64_t> ParseMapId(const std::string& text) {
  if (text.empty() || text.find_first_not_of("0123456789") != std::string::npos) return std::nullopt;
  errno = 0;
  const long long v = std::strtoll(text.c_str(), nullptr, 10);
  if (errno != 0 || v <= 0) return std::nullopt;
  return v;
}

// Little-endian float32 triples (x86 and ARM hosts are little-endian; checked at compile time).
static_assert(std::endian::native == std::endian::little, "binary forms assume a little-endian host");

// Copies body bytes into aligned floats (the body string has no alignment guarantee for float).
std::vector<float> AlignedFloats(const std::string& body, size_t& count, const char* what) {
  if (body.size() % 12 != 0) {
    ThrowInvalid("invalid_binary", std::string(what) + " body must be a whole number of float32 x,y,z triples (" +
                                       std::to_string(body.size()) + " bytes)");
  }
  count = body.size() / 12;
  std::vector<float> xyz(count * 3);
  if (!body.empty()) std::memcpy(xyz.data(), body.data(), body.size());
  for (size_t i = 0; i < xyz.size(); ++i) {
    if (!std::isfinite(xyz[i])) ThrowInvalid("invalid_points", "point " + std::to_string(i / 3) + " is NaN or infinite");
  }
  return xyz;
}

core::Points3f PointsFromJson(const json& value, const std::string& where, uint64_t limit) {
  if (!value.is_array()) ThrowInvalid("invalid_field", where + " must be an array of [x, y, z]");
  if (value.size() > limit) TooLarge("too_many_points", where + " has more than " + std::to_string(limit) + " points");
  core::Points3f points;
  points.reserve(value.size());
  for (size_t i = 0; i < value.size(); ++i) {
    const json& p = value[i];
    if (!p.is_array() || p.size() != 3) ThrowInvalid("invalid_field", where + "[" + std::to_string(i) + "] must be [x, y, z]");
    float xyz[3];
    for (int k = 0; k < 3; ++k) {
      if (!p[k].is_number()) ThrowInvalid("invalid_field", where + "[" + std::to_string(i) + "] must hold numbers");
      xyz[k] = static_cast<float>(p[k].get<double>());
      if (!std::isfinite(xyz[k])) ThrowInvalid("invalid_points", where + "[" + std::to_string(i) + "] is not finite");
    }
    points.emplace_back(xyz[0], xyz[1], xyz[2]);
  }
  return points;
}

double MaxRangeFrom(const json* value, const std::string& text) {
  double r = -1.0;
  if (value != nullptr) r = FiniteNumber(*value, "max_range_m");
  if (!text.empty()) r = ParseFiniteDouble(text, "max_range_m");
  if ((value != nullptr || !text.empty()) && !(r > 0.0)) {
    ThrowInvalid(value != nullptr ? "invalid_field" : "invalid_parameter", "max_range_m must be > 0");
  }
  return r;
}

std::string ValidName(const json* value) {
  if (value == nullptr || !value->is_string()) ThrowInvalid("invalid_name", "name must be a string");
  const std::string name = value->get<std::string>();
  if (name.empty() || name.size() > 200) ThrowInvalid("invalid_name", "name must have 1 to 200 bytes");
  for (unsigned char c : name) {
    if (c < 0x20 || c == 0x7f) ThrowInvalid("invalid_name", "name must not contain control characters");
  }
  return name;
}

struct Route {
  std::string method;
  std::vector<std::string> segments;
  RouteInfo info;
  std::function<Response(const Request&, int64_t)> handler;
  /// Instead of `handler`, for routes whose answer depends on who asks (the map list).
  std::function<Response(const Request&, const Principal&)> principal_handler;
};


const char* ContentTypeOfFile(const std::filesystem::path& p) {
  const std::string ext = p.extension().string();
  if (ext == ".html") return "text/html; charset=utf-8";
  if (ext == ".js" || ext == ".mjs") return "text/javascript; charset=utf-8";
  if (ext == ".css") return "text/css; charset=utf-8";
  if (ext == ".json") return "application/json";
  if (ext == ".png") return "image/png";
  if (ext == ".svg") return "image/svg+xml";
  if (ext == ".wasm") return "application/wasm";
  return "application/octet-stream";
}

}  // namespace

struct Api::Impl {
  Impl(storage::Store& store, ApiOptions opts)
      : options(std::move(opts)),
        service(store, MapServiceOptions{.materialized_cache_entries = 4,
                                         .max_map_leaves = options.limits.max_map_leaves,
                                         .loading = options.map_loading,
                                         .load_gate_file = options.load_gate_file}),
        streams(service),
        guesses(service, options.limits),
        guard(store, options.security) {
    streams.SetMaxSessionsPerClient(options.security.max_sessions_per_client);
    streams.SetRefusion(&refusion);
    refusion.SetLiveCheck([this](const std::string& session) {
      const auto live = streams.Find(session);
      return live != nullptr && !live->finished();
    });
    streams.SetFusionBudget({options.limits.max_scan_ray_voxels, options.limits.max_scan_updated_voxels});
    streams.SetRbpfMaxBytes(static_cast<double>(options.limits.max_rbpf_session_bytes));
    AddRoutes();
  }

  ApiOptions options;
  MapService service;
  Refusion refusion{service, [this] {
    RefusionOptions o;
    o.retention_sweep_s = options.retention_sweep_s;
    return o;
  }()};  // after service, before streams: sessions submit corrections to it
  StreamHub streams;  // after service: sessions commit through it, so they end first
  InitialGuessRoutes guesses;
  Guard guard;  // tokens, scopes, Host/Origin/Content-Type/CORS, rates (auth.h)
  std::vector<Route> routes;
  Metrics metrics;
  const std::vector<std::string> serve_list = LoadServeList();

  void Add(const std::string& method, const std::string& pattern, const std::string& scope,
           std::function<Response(const Request&, int64_t)> handler) {
    routes.push_back({method, SplitPath(pattern), {method, pattern, scope}, std::move(handler), {}});
  }

  Response Handle(const Request& request) {
    Principal who;
    Response r = HandleAs(request, who);
    r.principal = who.Label();
    guard.AddCorsHeaders(request, r);
    return r;
  }

  Response HandleAs(const Request& request, Principal& who) {
    try {
      return Dispatch(request, who);
    } catch (const Error& e) {
      if (e.code() == ErrorCode::kStorage || e.code() == ErrorCode::kInternal) {
        Response r = ErrorResponse(500, e.code() == ErrorCode::kStorage ? "storage_error" : "internal",
                                   e.code() == ErrorCode::kStorage ? "the store failed; nothing was changed"
                                                                   : "internal error");
        r.log_detail = std::string(e.what()) + " (" + e.detail() + ")";  // logged by the server with the request id
        return r;
      }
      return ErrorResponseOf(e);
    } catch (const std::bad_alloc&) {
      return ErrorResponse(413, "too_large", "the request needs more memory than the server can give it");
    } catch (const std::exception& e) {
      Response r = ErrorResponse(500, "internal", "internal error");
      r.log_detail = e.what();
      return r;
    }
  }

  // The pattern of the route a request falls under (Dispatch's matching, without running it).
  std::string RouteOf(const Request& request) const {
    if (Api::IsStreamRequest(request)) return "/v1/maps/{id}/stream";
    const std::vector<std::string> segments = SplitPath(request.path);
    const Route* shape = nullptr;
    for (const Route& route : routes) {
      if (route.segments.size() != segments.size()) continue;
      bool match = true;
      for (size_t i = 0; i < segments.size() && match; ++i) {
        match = route.segments[i] == "{id}" || route.segments[i] == "{ig}" || route.segments[i] == "{token}" ||
                route.segments[i] == "{sid}" || route.segments[i] == segments[i];
      }
      if (!match) continue;
      if (route.method == request.method || (route.method == "GET" && request.method == "HEAD")) {
        return route.info.pattern;
      }
      if (shape == nullptr) shape = &route;  // a 405: counted under the path's pattern
    }
    if (shape != nullptr) return shape->info.pattern;
    if (!options.web_root.empty() && (request.method == "GET" || request.method == "HEAD") &&
        request.path.rfind("/v1/", 0) != 0) {
      return "/{static}";
    }
    return "unmatched";
  }

  Response MetricsText() {
    ScrapeSample sample;
    sample.database_path = options.database_path == ":memory:" ? std::string() : options.database_path;
    for (const auto& record : service.List()) {
      // Only maps served; asking for one still loading would move it to the front of the restore.
      if (service.StateOf(record.id) != MapState::kReady) continue;
      try {
        const auto stats = service.StatsOf(record.id);
        sample.maps.push_back({record.id, stats.version, stats.leaves, stats.memory_bytes});
      } catch (const Error&) {
        // deleted (or unavailable) since listed: not reported
      }
    }
    sample.sessions = streams.Samples();
    const LoadProgress progress = service.Progress();
    sample.map_states = {progress.ready, progress.loading, progress.unavailable};
    Response r;
    r.content_type = Metrics::kContentType;
    r.body = metrics.Expose(sample);
    r.headers.emplace_back("Cache-Control", "no-store");
    return r;
  }

  // GET /readyz: public like /healthz, for orchestrators' probes, so it tells only counts and the
  // id of the map being restored (no names, sizes or versions; docs/security.md).
  Response Readiness() {
    const LoadProgress p = service.Progress();
    json body = {
        {"ready", p.done()},
        {"maps",
         {{"total", p.total()}, {"ready", p.ready}, {"loading", p.loading}, {"unavailable", p.unavailable}}},
        {"load_s", std::round(p.elapsed_s * 1000) / 1000}};
    if (p.done()) {
      Response r = JsonResponse(200, body);
      r.headers.emplace_back("Cache-Control", "no-store");
      return r;
    }
    body["loading_map"] = p.current;
    body["error"] = {
        {"code", "not_ready"},
        {"message", "restoring the stored maps: " + std::to_string(p.ready + p.unavailable) + " of " +
                        std::to_string(p.total()) + " done, map " + std::to_string(p.current) + " loading"}};
    Response r = JsonResponse(503, body);
    r.headers.emplace_back("Cache-Control", "no-store");
    r.headers.emplace_back("Retry-After", std::to_string(kLoadingRetryAfterS));
    return r;
  }

  Response Dispatch(const Request& request, Principal& who) {
    if (auto refused = guard.CheckBrowser(request, false)) return *refused;
    if (request.body.size() > options.limits.max_body_bytes) {
      TooLarge("payload_too_large", "body over the limit of " + std::to_string(options.limits.max_body_bytes) + " bytes");
    }
    if (request.body.size() > options.limits.max_json_body_bytes && request.ContentType() == "application/json") {
      TooLarge("json_too_large", "JSON body over the limit of " + std::to_string(options.limits.max_json_body_bytes) +
                                     " bytes; send points as application/octet-stream float32 triples");
    }
    const std::vector<std::string> segments = SplitPath(request.path);
    std::string allowed;
    for (const Route& route : routes) {
      if (route.segments.size() != segments.size()) continue;
      int64_t id = 0;
      bool match = true;
      const std::string* bad_id = nullptr;
      for (size_t i = 0; i < segments.size() && match; ++i) {
        if (route.segments[i] == "{ig}" || route.segments[i] == "{token}" || route.segments[i] == "{sid}") {
          continue;  // the handler parses it (initial_guess_not_found, token_not_found)
        } else if (route.segments[i] == "{id}") {
          if (const auto parsed = ParseMapId(segments[i])) {
            id = *parsed;
          } else {
            bad_id = &segments[i];
          }
        } else {
          match = route.segments[i] == segments[i];
        }
      }
      if (!match) continue;
      // A path of a route's shape with a bad id names no map.
      if (bad_id != nullptr) throw Error(ErrorCode::kNotFound, "map_not_found", "map '" + *bad_id + "' not found");
      if (route.method != request.method && !(route.method == "GET" && request.method == "HEAD")) {
        allowed += (allowed.empty() ? "" : ", ") + route.method;
        continue;
      }
      // EventSource cannot send headers: the event feed also takes ?access_token= (docs/security.md).
      Guard::Verdict verdict = guard.Authorize(
          request, route.info.scope, id,
          route.info.pattern == "/v1/maps/{id}/events" ? TokenSources::kHeaderOrQuery : TokenSources::kHeader);
      who = verdict.principal;
      if (verdict.rejection) return *verdict.rejection;
      if (options.auth) {
        if (auto rejected = options.auth(request, route.info)) return *rejected;
      }
      if (route.principal_handler) return route.principal_handler(request, who);
      // A map quarantined at load answers only GET (its state) and DELETE; every other route 503.
      if (id > 0 && !(route.info.pattern == "/v1/maps/{id}" && (route.method == "GET" || route.method == "DELETE"))) {
        service.ThrowIfUnavailable(id);
      }
      return route.handler(request, id);
    }
    const bool is_static = allowed.empty() && !options.web_root.empty() &&
                           (request.method == "GET" || request.method == "HEAD") && request.path.rfind("/v1/", 0) != 0;
    if (!is_static) {  // no route, or a wrong method: still only for holders of a token
      Guard::Verdict verdict = guard.Authorize(request, "authenticated", 0, TokenSources::kHeader);
      who = verdict.principal;
      if (verdict.rejection) return *verdict.rejection;
    }
    if (!allowed.empty()) {
      Response r = ErrorResponse(405, "method_not_allowed", request.method + " not allowed here; use " + allowed);
      r.headers.emplace_back("Allow", allowed);
      return r;
    }
    if (!options.web_root.empty() && (request.method == "GET" || request.method == "HEAD") &&
        request.path.rfind("/v1/", 0) != 0) {
      return StaticFile(request, who);
    }
    throw Error(ErrorCode::kNotFound, "route_not_found", "no route for " + request.method + " " + request.path);
  }

  // The web root's `serve.list` names what it serves (one path prefix per line, '#' comments; a
  // prefix ending in '/' is a folder). Without one, every file but hidden ones and node_modules/.
  // Read once at start: the viewer's files do not change under a running server.
  std::vector<std::string> LoadServeList() const {
    std::vector<std::string> prefixes;
    if (options.web_root.empty()) return prefixes;
    std::ifstream in(std::filesystem::path(options.web_root) / "serve.list");
    std::string line;
    while (std::getline(in, line)) {
      line.erase(0, line.find_first_not_of(" \t"));
      line.erase(line.find_last_not_of(" \t\r") + 1);
      if (!line.empty() && line.front() != '#') prefixes.push_back(line);
    }
    return prefixes;
  }

  // `relative`: the canonical path under the web root ("src/viewer.js").
  bool IsServed(const std::string& relative) const {
    if (relative.empty() || relative.rfind("..", 0) == 0) return false;
    if (serve_list.empty()) {
      for (const auto& part : std::filesystem::path(relative)) {
        const std::string name = part.string();
        if (name.empty() || name.front() == '.' || name == "node_modules") return false;
      }
      return true;
    }
    for (const std::string& prefix : serve_list) {
      if (prefix.back() == '/' ? relative.rfind(prefix, 0) == 0 : relative == prefix) return true;
    }
    return false;
  }

  Response StaticFile(const Request& request, Principal& who) {
    // The viewer's page is opened as /?token=...: its scripts then come with the cookie set below.
    Guard::Verdict verdict = guard.Authorize(request, "authenticated", 0, TokenSources::kStaticFile);
    who = verdict.principal;
    if (verdict.rejection) return *verdict.rejection;
    if (options.auth) {
      if (auto rejected = options.auth(request, {"GET", "/{static}", "viewer:read"})) return *rejected;
    }
    // Resolve inside the web root only: no absolute paths, no "..", no symlinks out of it.
    std::string relative = request.path;
    while (!relative.empty() && relative.front() == '/') relative.erase(0, 1);
    if (relative.empty()) relative = "index.html";
    std::error_code ec;
    const std::filesystem::path root = std::filesystem::weakly_canonical(options.web_root, ec);
    const std::filesystem::path path = std::filesystem::weakly_canonical(root / relative, ec);
    const auto [root_end, ignored] = std::mismatch(root.begin(), root.end(), path.begin(), path.end());
    if (ec || root_end != root.end() || relative.find('\0') != std::string::npos ||
        std::filesystem::path(relative).is_absolute()) {
      throw Error(ErrorCode::kNotFound, "route_not_found", "no such file");
    }
    if (!IsServed(path.lexically_relative(root).generic_string())) {
      throw Error(ErrorCode::kNotFound, "route_not_found", "no such file");
    }
    std::ifstream in(path, std::ios::binary);
    if (!in || std::filesystem::is_directory(path)) throw Error(ErrorCode::kNotFound, "route_not_found", "no such file");
    Response r;
    r.content_type = ContentTypeOfFile(path);
    r.body.assign(std::istreambuf_iterator<char>(in), {});
    r.headers.emplace_back("Cache-Control", "no-cache");
    if (auto cookie = guard.ViewerCookie(request)) r.headers.emplace_back("Set-Cookie", *cookie);
    return r;
  }

  json MapJson(const storage::MapRecord& record, bool with_stored_bytes = false) {
    json j = ToJson(record);
    if (auto failure = service.FailureOf(record.id)) {
      j["state"] = "unavailable";  // quarantined at load: listed with why, deletable, nothing else
      j["error"] = {{"code", failure->code}, {"message", failure->message}};
      return j;
    }
    if (service.StateOf(record.id) == MapState::kLoading) {
      j["state"] = "loading";  // not restored yet since the start: 503 map_loading but here
      return j;
    }
    j["state"] = "ready";
    try {
      const auto stats = service.StatsOf(record.id);
      j["stats"] = {{"leaves", stats.leaves},
                    {"nodes", stats.nodes},
                    {"memory_bytes", stats.memory_bytes}};
      // One map's read only: the list would sum every table's blobs once per map.
      if (with_stored_bytes) j["stats"]["stored_bytes"] = service.store().MapBytes(record.id);
      j["version"] = stats.version;  // the published version: what queries answer
      j["live_sessions"] = streams.LiveSessions(record.id);
    } catch (const Error&) {
      // deleted concurrently: report the record as read
    }
    return j;
  }

  void AddRoutes() {
    Add("GET", "/healthz", "public", [](const Request&, int64_t) { return JsonResponse(200, {{"status", "ok"}}); });
    Add("GET", "/readyz", "public", [this](const Request&, int64_t) { return Readiness(); });
    Add("GET", "/metrics", "server:admin", [this](const Request&, int64_t) { return MetricsText(); });
    // Scopes (docs/security.md): map:read < map:write < map:admin, each on every map or on
    // listed ones; server:admin includes them all. Routes without a map need an all-maps scope.
    Add("GET", "/v1/info", "authenticated", [this](const Request&, int64_t) { return Info(); });
    Add("POST", "/v1/maps", "map:write", [this](const Request& r, int64_t) { return CreateMap(r); });
    Add("GET", "/v1/maps", "authenticated", nullptr);
    routes.back().principal_handler = [this](const Request&, const Principal& who) {
      json list = json::array();  // the maps this token may read
      for (const auto& record : service.List()) {
        if (who.Allows("map:read", record.id)) list.push_back(MapJson(record));
      }
      return JsonResponse(200, {{"maps", list}});
    };
    Add("POST", "/v1/tokens", "server:admin", [this](const Request& r, int64_t) { return guard.CreateTokenRoute(r); });
    Add("GET", "/v1/tokens", "server:admin", [this](const Request&, int64_t) { return guard.ListTokensRoute(); });
    Add("DELETE", "/v1/tokens/{token}", "server:admin",
        [this](const Request& r, int64_t) { return guard.RevokeTokenRoute(r); });
    Add("GET", "/v1/maps/{id}", "map:read",
        [this](const Request&, int64_t id) { return JsonResponse(200, MapJson(service.Get(id), true)); });
    Add("PATCH", "/v1/maps/{id}", "map:write", [this](const Request& r, int64_t id) {
      const json body = ParseJsonObject(r);
      RejectUnknownKeys(body, {"name"}, "map update");
      const std::string name = ValidName(Member(body, "name"));
      return JsonResponse(200, MapJson(service.Rename(id, name)));
    });
    Add("DELETE", "/v1/maps/{id}", "map:admin", [this](const Request&, int64_t id) {
      service.Delete(id);
      streams.CloseMap(id);
      Response r;
      r.status = 204;
      r.content_type.clear();
      return r;
    });
    Add("POST", "/v1/maps/{id}/scans", "map:write", [this](const Request& r, int64_t id) { return InsertScan(r, id); });
    Add("POST", "/v1/maps/{id}/query/points", "map:read",
        [this](const Request& r, int64_t id) { return QueryPoints(r, id); });
    Add("POST", "/v1/maps/{id}/query/rays", "map:read", [this](const Request& r, int64_t id) { return QueryRays(r, id); });
    Add("POST", "/v1/maps/{id}/query/segments", "map:read",
        [this](const Request& r, int64_t id) { return QuerySegments(r, id); });
    Add("GET", "/v1/maps/{id}/voxels", "map:read", [this](const Request& r, int64_t id) { return Voxels(r, id); });
    Add("GET", "/v1/maps/{id}/grid", "map:read", [this](const Request& r, int64_t id) { return Grid(r, id); });
    Add("GET", "/v1/maps/{id}/octomap.bt", "map:read",
        [this](const Request& r, int64_t id) { return ExportOctomap(r, id, true); });
    Add("GET", "/v1/maps/{id}/octomap.ot", "map:read",
        [this](const Request& r, int64_t id) { return ExportOctomap(r, id, false); });
    Add("GET", "/v1/maps/{id}/cloud.pcd", "map:read", [this](const Request& r, int64_t id) { return ExportCloud(r, id); });
    Add("POST", "/v1/maps/{id}/octomap", "map:write",
        [this](const Request& r, int64_t id) { return ImportOctomap(r, id); });
    Add("GET", "/v1/maps/{id}/versions", "map:read", [this](const Request& r, int64_t id) { return Versions(r, id); });
    Add("GET", "/v1/maps/{id}/diff", "map:read", [this](const Request& r, int64_t id) { return Diff(r, id); });
    // Initial guesses and merging (initial_guess.cpp, docs/merging.md).
    Add("POST", "/v1/maps/{id}/initial-guess", "map:write",
        [this](const Request& r, int64_t id) { return guesses.Upload(r, id); });
    Add("GET", "/v1/maps/{id}/initial-guess", "map:read",
        [this](const Request& r, int64_t id) { return guesses.List(r, id); });
    Add("GET", "/v1/maps/{id}/initial-guess/{ig}", "map:read",
        [this](const Request& r, int64_t id) { return guesses.Get(r, id); });
    Add("DELETE", "/v1/maps/{id}/initial-guess/{ig}", "map:write",
        [this](const Request& r, int64_t id) { return guesses.Delete(r, id); });
    Add("POST", "/v1/maps/{id}/initial-guess/{ig}/align", "map:write",
        [this](const Request& r, int64_t id) { return guesses.Align(r, id); });
    Add("PUT", "/v1/maps/{id}/merge", "map:admin", [this](const Request& r, int64_t id) { return guesses.Merge(r, id); });
    Add("GET", "/v1/maps/{id}/compare", "map:read", [this](const Request& r, int64_t id) { return guesses.Compare(r, id); });
    AddViewerRoutes();
  }

  // The viewer's routes (issue #5). GET .../events reaches Handle() only when the transport does not
  // stream it (HEAD, or a server without event streams): it answers with the state events and ends.
  void AddViewerRoutes() {
    Add("GET", "/v1/maps/{id}/sessions", "map:read", [this](const Request& r, int64_t id) {
      (void)service.Get(id);  // 404 for an unknown map
      const std::string trajectory = QueryParam(r, "trajectory", "true");
      if (trajectory != "true" && trajectory != "false") ThrowInvalid("invalid_parameter", "trajectory must be true or false");
      return JsonResponse(200, SessionsPage(r, id, trajectory == "true"));
    });
    Add("GET", "/v1/maps/{id}/sessions/{sid}/trajectory", "map:read",
        [this](const Request& r, int64_t id) { return GetTrajectory(r, id); });
    Add("GET", "/v1/maps/{id}/sessions/{sid}/grid", "map:read",
        [this](const Request& r, int64_t id) { return SessionGrid(r, id); });
    Add("PUT", "/v1/maps/{id}/sessions/{sid}/trajectory", "map:write",
        [this](const Request& r, int64_t id) { return PutTrajectory(r, id); });
    Add("POST", "/v1/maps/{id}/sessions/{sid}/freeze", "map:write", [this](const Request& r, int64_t id) {
      const std::string sid = SessionIdOf(r, id);
      const storage::FreezeResult f = refusion.Freeze(id, sid);
      json out = StoredSessionJson(service.store().GetSession(id, sid));
      out["records_compacted"] = f.records;
      out["bytes_before"] = f.bytes_before;
      out["bytes_after"] = f.bytes_after;
      return JsonResponse(200, out);
    });
    Add("GET", "/v1/maps/{id}/retention", "map:read",
        [this](const Request&, int64_t id) { return JsonResponse(200, RetentionJson(id)); });
    Add("PUT", "/v1/maps/{id}/retention", "map:write", [this](const Request& r, int64_t id) {
      const json body = ParseJsonObject(r);
      RejectUnknownKeys(body, {"freeze_ended_sessions_after_s", "keep_last_frames"}, "retention");
      storage::RetentionPolicy policy;
      if (const json* f = Member(body, "freeze_ended_sessions_after_s"); f != nullptr && !f->is_null()) {
        if (!f->is_number_unsigned() || f->get<uint64_t>() > 10ull * 365 * 86400) {
          ThrowInvalid("invalid_field", "freeze_ended_sessions_after_s must be null or 0..315360000 seconds");
        }
        policy.freeze_ended_after_s = f->get<int64_t>();
      }
      if (const json* k = Member(body, "keep_last_frames"); k != nullptr && !k->is_null()) {
        if (!k->is_number_unsigned() || k->get<uint64_t>() > 1'000'000'000ull) {
          ThrowInvalid("invalid_field", "keep_last_frames must be null or 0..1000000000");
        }
        policy.keep_last_frames = k->get<int64_t>();
      }
      service.store().SetRetention(id, policy);
      return JsonResponse(200, RetentionJson(id));
    });
    Add("GET", "/v1/maps/{id}/events", "map:read", [this](const Request& r, int64_t id) {
      struct Collect final : EventSink {
        std::string body;
        void SendEvent(std::shared_ptr<const std::string> text) override { body += *text; }
        void End() override {}
      };
      auto sink = std::make_shared<Collect>();
      { auto subscription = SubscribeEvents(r, id, sink); }
      Response response;
      response.content_type = "text/event-stream";
      response.body = std::move(sink->body);
      response.headers.emplace_back("Cache-Control", "no-cache");
      return response;
    });
  }

  // ---- sessions and trajectories (docs/refusion.md) ----

  static std::string SessionIdOf(const Request& r, int64_t map_id) {
    const std::vector<std::string> parts = SplitPath(r.path);
    const std::string& sid = parts.size() > 4 ? parts[4] : std::string();
    const bool ok = !sid.empty() && sid.size() <= 64 && std::all_of(sid.begin(), sid.end(), [](char c) {
      return std::isalnum(static_cast<unsigned char>(c)) || c == '-' || c == '_';
    });
    if (!ok) {
      throw Error(ErrorCode::kNotFound, "session_not_found", "map " + std::to_string(map_id) + " has no session '" + sid + "'");
    }
    return sid;
  }

  static json StoredSessionJson(const storage::SessionRecord& s) {
    return {{"id", s.id},
            {"robot", s.robot},
            {"pose_source", s.pose_source},
            {"started_ms", s.started_ms},
            {"ended_ms", s.ended_ms ? json(*s.ended_ms) : json(nullptr)},
            {"frozen_ms", s.frozen_ms ? json(*s.frozen_ms) : json(nullptr)},
            {"nodes", s.nodes}};
  }

  json RetentionJson(int64_t id) {
    const storage::RetentionPolicy p = service.store().GetRetention(id);
    return {{"map_id", id},
            {"freeze_ended_sessions_after_s", p.freeze_ended_after_s ? json(*p.freeze_ended_after_s) : json(nullptr)},
            {"keep_last_frames", p.keep_last_frames ? json(*p.keep_last_frames) : json(nullptr)}};
  }

  // Stored sessions (live and ended) by start time, paged; live ones carry their live state.
  json SessionsPage(const Request& r, int64_t id, bool with_trajectory) {
    const uint64_t limit = ParseUnsigned(QueryParam(r, "limit", "100"), "limit");
    if (limit < 1 || limit > 1000) ThrowInvalid("invalid_parameter", "limit must be 1..1000");
    const std::string after = QueryParam(r, "after");
    std::vector<storage::SessionRecord> stored = service.store().ListSessions(id, after, limit + 1);
    const bool more = stored.size() > limit;
    if (more) stored.pop_back();
    json live = streams.SessionsJson(id, with_trajectory);
    std::map<std::string, json> by_id;
    for (auto& s : live["sessions"]) by_id[s.value("id", "")] = s;
    json list = json::array();
    for (const auto& s : stored) {
      json j = StoredSessionJson(s);
      if (auto it = by_id.find(s.id); it != by_id.end()) {
        for (auto& [key, value] : it->second.items()) j[key] = value;
        j["live"] = true;
      } else {
        j["live"] = false;
        j["connected"] = false;
        j["finished"] = true;
      }
      list.push_back(std::move(j));
    }
    json out = {{"map_id", id}, {"live_sessions", live["live_sessions"]}, {"sessions", list}};
    out["next_after"] = more && !stored.empty() ? json(stored.back().id) : json(nullptr);
    return out;
  }

  Response GetTrajectory(const Request& r, int64_t id) {
    const std::string sid = SessionIdOf(r, id);
    const storage::SessionRecord session = service.store().GetSession(id, sid);
    const std::string format = QueryParam(r, "format", "json");
    if (format != "json" && format != "tum") ThrowInvalid("invalid_parameter", "format must be json or tum");
    const std::vector<storage::NodePose> nodes = service.store().LoadTrajectory(id, sid);
    if (format == "tum") {
      std::string text = "# mapfuse map " + std::to_string(id) + " session " + sid +
                         ": timestamp tx ty tz qx qy qz qw (T_map_base; timestamp in s)\n";
      char line[256];
      for (const auto& n : nodes) {
        const auto p = core::PoseToArray(n.T_map_base);
        std::snprintf(line, sizeof line, "%lld.%09lld %.17g %.17g %.17g %.17g %.17g %.17g %.17g\n",
                      static_cast<long long>(n.stamp_ns / 1'000'000'000), static_cast<long long>(std::llabs(n.stamp_ns % 1'000'000'000)),
                      p[0], p[1], p[2], p[3], p[4], p[5], p[6]);
        text += line;
      }
      Response response;
      response.content_type = "text/plain; charset=utf-8";
      response.body = std::move(text);
      return response;
    }
    json list = json::array();
    for (const auto& n : nodes) {
      list.push_back({{"node", n.node}, {"stamp_ns", n.stamp_ns}, {"T_map_base", core::PoseToArray(n.T_map_base)}});
    }
    json out = StoredSessionJson(session);
    out["map_id"] = id;
    out["trajectory"] = std::move(list);
    return JsonResponse(200, out);
  }

  Response PutTrajectory(const Request& r, int64_t id) {
    const std::string sid = SessionIdOf(r, id);
    (void)service.store().GetSession(id, sid);  // 404 session_not_found (also for another map's session)
    std::vector<storage::NodePose> by_node;
    std::vector<StampedPose> by_stamp;
    double tolerance_s = 0.001;
    const std::string type = r.ContentType();
    if (type == "text/plain") {
      if (r.query.count("stamp_tolerance_s")) tolerance_s = ParseFiniteDouble(QueryParam(r, "stamp_tolerance_s"), "stamp_tolerance_s");
      by_stamp = ParseTum(r.body);
    } else if (type == "application/json") {
      const json body = ParseJsonObject(r);
      RejectUnknownKeys(body, {"nodes", "stamp_tolerance_s"}, "trajectory");
      const json* nodes = Member(body, "nodes");
      if (nodes == nullptr) ThrowInvalid("invalid_correction", "nodes is required");
      if (const json* t = Member(body, "stamp_tolerance_s")) tolerance_s = FiniteNumber(*t, "stamp_tolerance_s");
      ParseCorrectionEntries(*nodes, sid, by_node, by_stamp);
    } else {
      throw Error(ErrorCode::kUnsupportedMediaType, "unsupported_media_type",
                  "a trajectory is application/json or TUM text (text/plain)");
    }
    if (by_node.size() + by_stamp.size() == 0) ThrowInvalid("invalid_correction", "the correction has no poses");
    // Before matching stamps (its cost); Refusion::Submit checks the same bound again.
    if (const size_t most = RefusionOptions{}.max_nodes_per_correction; by_node.size() + by_stamp.size() > most) {
      throw Error(ErrorCode::kPayloadTooLarge, "too_many_nodes",
                  "a correction may set at most " + std::to_string(most) + " nodes (split it)");
    }
    MatchStamps(service.store(), id, sid, by_stamp, tolerance_s, by_node);
    const CorrectionOutcome outcome = refusion.Correct(id, std::move(by_node));
    if (outcome.error) throw *outcome.error;
    return JsonResponse(200, OutcomeJson(outcome));
  }

  std::unique_ptr<EventSubscription> SubscribeEvents(const Request& r, int64_t id, std::shared_ptr<EventSink> sink) {
    VersionFeed::Start start;
    // The header EventSource sends when it reconnects wins over ?after=: EventSource reconnects to
    // the same URL, whose `after` is stale by then.
    std::string after = QueryParam(r, "after");
    const char* what = "after";
    if (!r.Header("last-event-id").empty()) {
      after = r.Header("last-event-id");
      what = "Last-Event-ID";
    }
    if (!after.empty() || r.query.count("after")) start.after = ParseUnsigned(after, what);
    (void)service.Get(id);  // 404 for an unknown map
    start.current_version = service.LatestVersion(id);
    start.sessions_json = streams.SessionsJson(id, false).dump();
    return service.feed().Subscribe(id, start, std::move(sink));
  }

  Response Info() {
    const Limits& l = options.limits;
    return JsonResponse(200, {{"server", "mapfused"},
                              {"server_version", options.server_version},
                              {"api_version", kApiVersion},
                              {"diff_format", "MFD1"},
                              {"limits",
                               {{"max_body_bytes", l.max_body_bytes},
                                {"max_points_per_request", l.max_points_per_request},
                                {"max_rays_per_request", l.max_rays_per_request},
                                {"max_ray_voxels_per_request", l.max_ray_voxels_per_request},
                                {"max_voxels_per_response", l.max_voxels_per_response},
                                {"max_grid_cells", l.max_grid_cells},
                                {"max_json_grid_cells", l.max_json_grid_cells},
                                {"max_json_body_bytes", l.max_json_body_bytes},
                                {"max_scan_ray_voxels", l.max_scan_ray_voxels},
                                {"max_scan_updated_voxels", l.max_scan_updated_voxels},
                                {"max_import_nodes", l.max_import_nodes}}},
                              {"resolution_m", {{"min", 0.001}, {"max", 10.0}}}});
  }

  Response CreateMap(const Request& r) {
    const json body = ParseJsonObject(r);
    RejectUnknownKeys(body, {"name", "resolution_m", "sensor_model"}, "map");
    const std::string name = ValidName(Member(body, "name"));
    const json* res = Member(body, "resolution_m");
    if (res == nullptr) ThrowInvalid("invalid_resolution", "resolution_m is required");
    const double resolution = FiniteNumber(*res, "resolution_m");  // range: OccupancyMap checks it
    core::SensorModel model;
    if (const json* m = Member(body, "sensor_model")) model = SensorModelFromJson(*m);
    const storage::MapRecord record = service.Create(name, resolution, model);
    Response response = JsonResponse(201, MapJson(record));
    response.headers.emplace_back("Location", "/v1/maps/" + std::to_string(record.id));
    return response;
  }

  static json SourceOf(const Request& r, const json* given, json base) {
    // The client's description (robot, session, note...) goes under "client"; what the server
    // records about the request cannot be overwritten by it.
    if (given != nullptr) {
      if (!given->is_object()) ThrowInvalid("invalid_field", "source must be an object");
      base["client"] = *given;
    }
    base["remote"] = r.remote;
    return base;
  }

  Response InsertScan(const Request& r, int64_t id) {
    const std::string type = r.ContentType();
    core::Points3f points;
    Eigen::Vector3f origin = Eigen::Vector3f::Zero();
    double max_range = -1.0;
    size_t skipped = 0;
    json source;
    if (type.empty()) {  // an empty body (a body without a type is refused before routing)
      throw Error(ErrorCode::kUnsupportedMediaType, "content_type_required", "a scan must say its Content-Type");
    }
    if (type == "application/json") {
      const json body = ParseJsonObject(r);
      RejectUnknownKeys(body, {"origin", "points", "max_range_m", "source"}, "scan");
      const json* o = Member(body, "origin");
      if (o == nullptr) ThrowInvalid("invalid_field", "origin is required");
      origin = Vec3(*o, "origin").cast<float>();
      const json* p = Member(body, "points");
      if (p == nullptr) ThrowInvalid("invalid_field", "points is required");
      points = PointsFromJson(*p, "points", options.limits.max_points_per_request);
      max_range = MaxRangeFrom(Member(body, "max_range_m"), {});
      source = SourceOf(r, Member(body, "source"), {{"kind", "scan"}, {"format", "json"}});
    } else {
      const bool known = IsOctetStream(type) || type == "application/x-pcd" || type == "application/pcd" ||
                         type == "application/x-ply" || type == "application/ply";
      if (!known) {
        UnsupportedType(type, "application/json, application/octet-stream, application/x-pcd or application/x-ply");
      }
      const std::string origin_text = QueryParam(r, "origin", "0,0,0");
      const auto o = ParseNumberList(origin_text, 3, "origin");
      origin = Eigen::Vector3f(static_cast<float>(o[0]), static_cast<float>(o[1]), static_cast<float>(o[2]));
      max_range = MaxRangeFrom(nullptr, QueryParam(r, "max_range_m"));
      std::string format;
      if (IsOctetStream(type)) {
        if (!r.query.count("origin")) ThrowInvalid("invalid_parameter", "origin=x,y,z is required for binary scans");
        size_t n = 0;
        const std::vector<float> xyz = AlignedFloats(r.body, n, "scan");
        if (n > options.limits.max_points_per_request) TooLarge("too_many_points", "too many points");
        points.reserve(n);
        for (size_t i = 0; i < n; ++i) points.emplace_back(xyz[3 * i], xyz[3 * i + 1], xyz[3 * i + 2]);
        format = "f32";
      } else if (type == "application/x-pcd" || type == "application/pcd" || type == "application/x-ply" ||
                 type == "application/ply") {
        const bool pcd = type.find("pcd") != std::string::npos;
        LoadedCloud cloud = ReadCloud(r.body, pcd ? CloudFormat::kPcd : CloudFormat::kPly);
        if (cloud.points.size() > options.limits.max_points_per_request) TooLarge("too_many_points", "too many points");
        points = std::move(cloud.points);
        skipped = cloud.skipped_nan;
        format = pcd ? "pcd" : "ply";
      } else {
        UnsupportedType(type, "application/json, application/octet-stream, application/x-pcd or application/x-ply");
      }
      source = {{"kind", "scan"}, {"format", format}, {"remote", r.remote}};
      if (auto robot = r.query.find("robot"); robot != r.query.end()) source["robot"] = robot->second;
    }
    source["points"] = points.size();
    source["origin"] = {origin.x(), origin.y(), origin.z()};
    std::vector<core::RecordedScan> measured(1);
    const auto result = service.Modify(
        id, source.dump(),
        [&](core::OccupancyMap& map) {
          return map.InsertPointCloud(points, origin, max_range, &measured[0],
                                      {options.limits.max_scan_ray_voxels, options.limits.max_scan_updated_voxels});
        },
        &measured);
    return JsonResponse(200, {{"version", result.version},
                              {"changed_leaves", result.changed_leaves},
                              {"points", points.size()},
                              {"skipped_points", skipped}});
  }

  Response QueryPoints(const Request& r, int64_t id) {
    const std::string type = r.ContentType();
    if (IsOctetStream(type)) {
      size_t n = 0;
      const std::vector<float> xyz = AlignedFloats(r.body, n, "point query");
      if (n > options.limits.max_points_per_request) TooLarge("too_many_points", "too many points");
      std::vector<core::PointResult> results(n);
      const uint64_t version = service.Read(id, RequestedVersion(r), [&](const core::OccupancyMap& map, uint64_t v) {
        ParallelQuery(map, xyz.data(), n, results.data());
        return v;
      });
      Response response;
      response.content_type = "application/octet-stream";
      response.body.resize(24 + n * 5);
      char* out = response.body.data();
      std::memcpy(out, "MFQ1", 4);
      std::memset(out + 4, 0, 4);
      std::memcpy(out + 8, &version, 8);
      const uint64_t count = n;
      std::memcpy(out + 16, &count, 8);
      for (size_t i = 0; i < n; ++i) out[24 + i] = static_cast<char>(results[i].state);
      char* probabilities = out + 24 + n;
      for (size_t i = 0; i < n; ++i) std::memcpy(probabilities + 4 * i, &results[i].probability, 4);
      response.headers.emplace_back("X-Mapfuse-Version", std::to_string(version));
      return response;
    }
    if (!type.empty() && type != "application/json") UnsupportedType(type, "application/json or application/octet-stream");
    const json body = ParseJsonObject(r);
    RejectUnknownKeys(body, {"points", "version"}, "point query");
    const json* p = Member(body, "points");
    if (p == nullptr) ThrowInvalid("invalid_field", "points is required");
    const core::Points3f points = PointsFromJson(*p, "points", options.limits.max_points_per_request);
    std::vector<core::PointResult> results(points.size());
    const uint64_t version = service.Read(id, RequestedVersion(r, &body), [&](const core::OccupancyMap& map, uint64_t v) {
      map.QueryPoints(points.empty() ? nullptr : points[0].data(), points.size(), results.data());
      return v;
    });
    json out = json::array();
    for (const auto& res : results) {
      out.push_back({{"state", core::ToString(res.state)}, {"probability", res.probability}});
    }
    return JsonResponse(200, {{"version", version}, {"results", out}});
  }

  static void ParallelQuery(const core::OccupancyMap& map, const float* xyz, size_t n, core::PointResult* out) {
    const size_t threads = std::min<size_t>(std::max(1u, std::thread::hardware_concurrency()), 8);
    if (n < 200'000 || threads == 1) {
      map.QueryPoints(xyz, n, out);
      return;
    }
    std::vector<std::future<void>> parts;
    const size_t chunk = (n + threads - 1) / threads;
    for (size_t start = chunk; start < n; start += chunk) {
      const size_t count = std::min(chunk, n - start);
      parts.push_back(std::async(std::launch::async, [&, start, count] { map.QueryPoints(xyz + 3 * start, count, out + start); }));
    }
    map.QueryPoints(xyz, std::min(chunk, n), out);
    for (auto& part : parts) part.get();
  }

  Response QueryRays(const Request& r, int64_t id) {
    const json body = ParseJsonObject(r);
    RejectUnknownKeys(body, {"rays", "ignore_unknown", "version"}, "ray query");
    const json* rays = Member(body, "rays");
    if (rays == nullptr || !rays->is_array()) ThrowInvalid("invalid_field", "rays must be an array");
    if (rays->size() > options.limits.max_rays_per_request) TooLarge("too_many_rays", "too many rays");
    bool ignore_unknown = true;
    if (const json* iu = Member(body, "ignore_unknown")) {
      if (!iu->is_boolean()) ThrowInvalid("invalid_field", "ignore_unknown must be a boolean");
      ignore_unknown = iu->get<bool>();
    }
    std::vector<core::RayQuery> queries;
    for (size_t i = 0; i < rays->size(); ++i) {
      const json& ray = (*rays)[i];
      const std::string where = "rays[" + std::to_string(i) + "]";
      if (!ray.is_object()) ThrowInvalid("invalid_field", where + " must be an object");
      RejectUnknownKeys(ray, {"origin", "direction", "max_range_m"}, where);
      core::RayQuery q;
      const json* o = Member(ray, "origin");
      const json* d = Member(ray, "direction");
      if (o == nullptr || d == nullptr) ThrowInvalid("invalid_field", where + " needs origin and direction");
      q.origin_map = Vec3(*o, where + ".origin");
      q.direction_map = Vec3(*d, where + ".direction");
      if (q.direction_map.norm() < 1e-12) ThrowInvalid("invalid_field", where + ".direction must not be zero");
      if (const json* m = Member(ray, "max_range_m")) q.max_range_m = FiniteNumber(*m, where + ".max_range_m");
      if (!(q.max_range_m > 0.0 && q.max_range_m <= 1e5)) {
        ThrowInvalid("invalid_field", where + ".max_range_m must be in (0, 100000]");
      }
      queries.push_back(q);
    }
    json out = json::array();
    const uint64_t version = service.Read(id, RequestedVersion(r, &body), [&](const core::OccupancyMap& map, uint64_t v) {
      // A ray walks up to max_range / resolution voxels: bound the work of one request first.
      const double resolution = map.options().resolution_m;
      double walk = 0;
      for (const auto& q : queries) walk += q.max_range_m / resolution;
      if (walk > static_cast<double>(options.limits.max_ray_voxels_per_request)) {
        TooLarge("query_too_expensive", "the rays would walk more than " +
                                            std::to_string(options.limits.max_ray_voxels_per_request) +
                                            " voxels; lower max_range_m or send fewer rays");
      }
      const double bound = resolution * 32767.0;
      for (const auto& q : queries) {
        if (q.origin_map.cwiseAbs().maxCoeff() >= bound) ThrowInvalid("out_of_bounds", "ray origin outside the map volume");
        const core::RayResult res = map.CastRay(q, ignore_unknown);
        const char* stopped = res.hit ? "occupied"
                              : res.stopped_by == core::VoxelState::kUnknown ? "unknown"
                                                                             : "max_range";
        out.push_back({{"hit", res.hit},
                       {"point", {res.point_map.x(), res.point_map.y(), res.point_map.z()}},
                       {"distance_m", res.distance_m},
                       {"stopped", stopped}});
      }
      return v;
    });
    return JsonResponse(200, {{"version", version}, {"results", out}});
  }

  Response QuerySegments(const Request& r, int64_t id) {
    const json body = ParseJsonObject(r);
    RejectUnknownKeys(body, {"segments", "version"}, "segment query");
    const json* segments = Member(body, "segments");
    if (segments == nullptr || !segments->is_array()) ThrowInvalid("invalid_field", "segments must be an array");
    if (segments->size() > options.limits.max_rays_per_request) TooLarge("too_many_segments", "too many segments");
    std::vector<std::pair<Eigen::Vector3d, Eigen::Vector3d>> list;
    for (size_t i = 0; i < segments->size(); ++i) {
      const json& s = (*segments)[i];
      const std::string where = "segments[" + std::to_string(i) + "]";
      if (!s.is_object()) ThrowInvalid("invalid_field", where + " must be an object");
      RejectUnknownKeys(s, {"from", "to"}, where);
      const json* from = Member(s, "from");
      const json* to = Member(s, "to");
      if (from == nullptr || to == nullptr) ThrowInvalid("invalid_field", where + " needs from and to");
      list.emplace_back(Vec3(*from, where + ".from"), Vec3(*to, where + ".to"));
    }
    json out = json::array();
    const uint64_t version = service.Read(id, RequestedVersion(r, &body), [&](const core::OccupancyMap& map, uint64_t v) {
      const double resolution = map.options().resolution_m;
      const double bound = resolution * 32767.0;
      // Ends outside the volume first: that is the client's mistake, not the request's size.
      for (const auto& [from, to] : list) {
        if (from.cwiseAbs().maxCoeff() >= bound || to.cwiseAbs().maxCoeff() >= bound) {
          ThrowInvalid("out_of_bounds", "segment end outside the map's representable volume");
        }
      }
      // The walks cross at most the L1 distance in voxels (+1 per axis): bound the request's total.
      double walk = 0;
      for (const auto& [from, to] : list) walk += (to - from).lpNorm<1>() / resolution + 3;
      if (walk > static_cast<double>(options.limits.max_ray_voxels_per_request)) {
        TooLarge("query_too_expensive", "the segments would cross more than " +
                                            std::to_string(options.limits.max_ray_voxels_per_request) +
                                            " voxels; send shorter or fewer segments");
      }
      for (const auto& [from, to] : list) {
        // A segment walk visits length / resolution voxels: bound it like a batch of points.
        if ((to - from).norm() / resolution > static_cast<double>(options.limits.max_points_per_request)) {
          TooLarge("segment_too_long", "a segment crosses more voxels than the point limit");
        }
        const core::SegmentResult s = map.QuerySegment(from, to);
        out.push_back({{"occupied", s.occupied},
                       {"free", s.free},
                       {"unknown", s.unknown},
                       {"occupied_runs", s.occupied_runs},
                       {"occupied_length_m", s.occupied_length_m},
                       {"length_m", s.length_m}});
      }
      return v;
    });
    return JsonResponse(200, {{"version", version}, {"results", out}});
  }

  Response Voxels(const Request& r, int64_t id) {
    core::Box3d box;
    const std::string bbox = QueryParam(r, "bbox");
    const bool has_box = !bbox.empty();
    if (has_box) {
      const auto b = ParseNumberList(bbox, 6, "bbox");
      box.min = Eigen::Vector3d(b[0], b[1], b[2]);
      box.max = Eigen::Vector3d(b[3], b[4], b[5]);
      if ((box.max.array() < box.min.array()).any()) ThrowInvalid("invalid_parameter", "bbox min must be <= max");
    }
    std::optional<core::VoxelState> state = core::VoxelState::kOccupied;
    const std::string state_text = QueryParam(r, "state", "occupied");
    if (state_text == "free") {
      state = core::VoxelState::kFree;
    } else if (state_text == "all") {
      state.reset();
    } else if (state_text != "occupied") {
      ThrowInvalid("invalid_parameter", "state must be occupied, free or all");
    }
    uint64_t limit = options.limits.max_voxels_per_response;
    if (r.query.count("limit")) limit = std::min(limit, ParseUnsigned(QueryParam(r, "limit"), "limit"));
    std::vector<core::LeafInfo> leaves;
    bool complete = true;
    double resolution = 0;
    float threshold = 0;
    const uint64_t version = service.Read(id, RequestedVersion(r), [&](const core::OccupancyMap& map, uint64_t v) {
      resolution = map.options().resolution_m;
      threshold = core::LogOdds(map.options().sensor_model.occupancy_threshold);
      core::Box3d b = box;
      if (!has_box) {
        const double bound = resolution * 32768.0;
        b.min = Eigen::Vector3d::Constant(-bound);
        b.max = Eigen::Vector3d::Constant(bound);
      }
      complete = map.LeavesInBox(b, state, limit, leaves);
      return v;
    });
    json list = json::array();
    for (const auto& leaf : leaves) {
      const bool occupied = leaf.log_odds >= threshold;  // OctoMap's isNodeOccupied
      list.push_back({{"center", {leaf.center_map.x(), leaf.center_map.y(), leaf.center_map.z()}},
                      {"size_m", leaf.size_m},
                      {"probability", core::Probability(leaf.log_odds)},
                      {"state", occupied ? "occupied" : "free"}});
    }
    return JsonResponse(200, {{"version", version},
                              {"resolution_m", resolution},
                              {"count", leaves.size()},
                              {"truncated", !complete},
                              {"voxels", list}});
  }

  Response Grid(const Request& r, int64_t id) {
    const double z_min = r.query.count("z_min") ? ParseFiniteDouble(QueryParam(r, "z_min"), "z_min") : -1e9;
    const double z_max = r.query.count("z_max") ? ParseFiniteDouble(QueryParam(r, "z_max"), "z_max") : 1e9;
    if (z_max < z_min) ThrowInvalid("invalid_parameter", "z_max must be >= z_min");
    const std::string format = QueryParam(r, "format", "json");
    if (format != "json" && format != "pgm" && format != "png" && format != "yaml") {
      ThrowInvalid("invalid_parameter", "format must be json, pgm, png or yaml");
    }
    const std::string values = QueryParam(r, "values", "trinary");
    if (values != "trinary" && values != "percent") ThrowInvalid("invalid_parameter", "values must be trinary or percent");
    if (values == "percent" && format != "json") {
      ThrowInvalid("invalid_parameter", "values=percent is for format=json (images are map_server trinary)");
    }
    core::Grid2d grid;
    // JSON costs far more per cell than an image (core counts the cells exactly before allocating).
    const uint64_t max_cells = format == "json" ? std::min(options.limits.max_json_grid_cells, options.limits.max_grid_cells)
                                                : options.limits.max_grid_cells;
    const uint64_t version = service.Read(id, RequestedVersion(r), [&](const core::OccupancyMap& map, uint64_t v) {
      grid = map.ProjectToGrid(z_min, z_max, max_cells, values == "percent");
      return v;
    });
    Response response = GridResponse(grid, format, "map-" + std::to_string(id) + "-v" + std::to_string(version),
                                     {{"version", version}});
    response.headers.emplace_back("X-Mapfuse-Version", std::to_string(version));
    return response;
  }

  // A grid as PGM, PNG, map_server YAML (naming `base`.pgm) or JSON (with `extra` members).
  static Response GridResponse(const core::Grid2d& grid, const std::string& format, const std::string& base,
                               json extra) {
    Response response;
    if (format == "pgm") {
      response.content_type = "image/x-portable-graymap";
      response.body = GridToPgm(grid);
    } else if (format == "png") {
      response.content_type = "image/png";
      response.body = GridToPng(grid);
    } else if (format == "yaml") {
      response.content_type = "application/yaml";
      response.body = GridToYaml(grid, base + ".pgm");
    } else {
      json cells = json::array();
      for (int8_t c : grid.cells) cells.push_back(static_cast<int>(c));
      extra["width"] = grid.width;
      extra["height"] = grid.height;
      extra["resolution_m"] = grid.resolution_m;
      extra["origin"] = {grid.origin_m.x(), grid.origin_m.y()};
      extra["data"] = cells;
      return JsonResponse(200, extra);
    }
    return response;
  }

  // The best particle's grid of a live RBPF session (pose_source rbpf, docs/rbpf.md).
  Response SessionGrid(const Request& r, int64_t id) {
    (void)service.Get(id);  // 404 for an unknown map
    const std::string sid = SessionIdOf(r, id);
    const std::string format = QueryParam(r, "format", "json");
    if (format != "json" && format != "pgm" && format != "png" && format != "yaml") {
      ThrowInvalid("invalid_parameter", "format must be json, pgm, png or yaml");
    }
    auto session = streams.Find(sid);
    std::shared_ptr<const core::Grid2d> grid;
    size_t scans = 0;
    bool stored = false;
    if (session && session->map_id() == id) {
      grid = session->RbpfGrid(&scans);
    } else {
      // Ended (or from before a restart): the last grid the session stored, if any.
      (void)service.store().GetSession(id, sid);  // 404 session_not_found for an unknown one
      if (std::optional<storage::StoredGrid> saved = service.store().LoadSessionGrid(id, sid)) {
        scans = saved->scans;
        grid = std::make_shared<const core::Grid2d>(std::move(saved->grid));
        stored = true;
      }
    }
    if (!grid) {
      throw Error(ErrorCode::kConflict, "no_grid",
                  "session '" + sid + "' has no grid: its pose_source is not rbpf, or no scan was processed yet");
    }
    if (format == "json" && grid->cells.size() > options.limits.max_json_grid_cells) {
      throw Error(ErrorCode::kPayloadTooLarge, "grid_too_large",
                  "the grid has " + std::to_string(grid->cells.size()) + " cells, over --max-json-grid-cells; ask for png or pgm");
    }
    Response response = GridResponse(*grid, format, "map-" + std::to_string(id) + "-" + sid + "-grid",
                                     {{"session", sid}, {"scans", scans}, {"live", !stored}});
    response.headers.emplace_back("X-Mapfuse-Scans", std::to_string(scans));
    response.headers.emplace_back("X-Mapfuse-Grid", stored ? "stored" : "live");
    return response;
  }

  Response ExportOctomap(const Request& r, int64_t id, bool binary) {
    std::ostringstream out;
    const uint64_t version = service.Read(id, RequestedVersion(r), [&](const core::OccupancyMap& map, uint64_t v) {
      if (binary) {
        map.WriteBinary(out);
      } else {
        map.WriteFull(out);
      }
      return v;
    });
    Response response;
    response.content_type = "application/octet-stream";
    response.body = out.str();
    response.headers.emplace_back("X-Mapfuse-Version", std::to_string(version));
    response.headers.emplace_back("Content-Disposition", "attachment; filename=\"map-" + std::to_string(id) + "-v" +
                                                             std::to_string(version) + (binary ? ".bt\"" : ".ot\""));
    return response;
  }

  Response ExportCloud(const Request& r, int64_t id) {
    core::Points3f points;
    const uint64_t version = service.Read(id, RequestedVersion(r), [&](const core::OccupancyMap& map, uint64_t v) {
      std::vector<core::LeafInfo> leaves;
      const double bound = map.options().resolution_m * 32768.0;
      core::Box3d all{Eigen::Vector3d::Constant(-bound), Eigen::Vector3d::Constant(bound)};
      map.LeavesInBox(all, core::VoxelState::kOccupied, SIZE_MAX, leaves);
      const double res = map.options().resolution_m;
      for (const auto& leaf : leaves) {
        // Pruned leaves stand for many voxels: export every voxel centre.
        const int n = static_cast<int>(std::lround(leaf.size_m / res));
        const Eigen::Vector3d corner = leaf.center_map.array() - leaf.size_m / 2 + res / 2;
        if (static_cast<double>(points.size()) + std::pow(n, 3) > static_cast<double>(options.limits.max_points_per_request)) {
          TooLarge("too_many_points", "the cloud has more points than the point limit");
        }
        for (int z = 0; z < n; ++z)
          for (int y = 0; y < n; ++y)
            for (int x = 0; x < n; ++x) points.push_back((corner + Eigen::Vector3d(x, y, z) * res).cast<float>());
      }
      return v;
    });
    Response response;
    response.content_type = "application/x-pcd";
    response.body = WritePcd(points);
    response.headers.emplace_back("X-Mapfuse-Version", std::to_string(version));
    return response;
  }

  Response ImportOctomap(const Request& r, int64_t id) {
    const std::string type = r.ContentType();
    if (!type.empty() && !IsOctetStream(type)) UnsupportedType(type, "application/octet-stream (.bt or .ot file)");
    static constexpr char kBtHeader[] = "# Octomap OcTree binary file";
    static constexpr char kOtHeader[] = "# Octomap OcTree file";
    bool binary;
    if (r.body.rfind(kBtHeader, 0) == 0) {
      binary = true;
    } else if (r.body.rfind(kOtHeader, 0) == 0) {
      binary = false;
    } else {
      ThrowInvalid("invalid_octomap", "body is neither an OctoMap .bt nor an .ot file");
    }
    const json source = {{"kind", "import"}, {"format", binary ? "bt" : "ot"}, {"bytes", r.body.size()}, {"remote", r.remote}};
    const auto result = service.Modify(id, source.dump(), [&](core::OccupancyMap& map) {
      core::ChangeSet changes = map.ChangesToReplaceWith(
          r.body, binary ? core::OctomapFormat::kBinary : core::OctomapFormat::kFull, {options.limits.max_import_nodes});
      map.Apply(changes);
      return changes;
    });
    return JsonResponse(200, {{"version", result.version}, {"changed_leaves", result.changed_leaves}});
  }

  Response Versions(const Request& r, int64_t id) {
    const uint64_t from = r.query.count("from") ? ParseUnsigned(QueryParam(r, "from"), "from") : 0;
    const uint64_t to = r.query.count("to") ? ParseUnsigned(QueryParam(r, "to"), "to") : UINT64_MAX;
    (void)service.Get(id);  // 404 for an unknown map
    json list = json::array();
    for (const auto& v : service.store().ListVersions(id, from, to)) {
      json source = json::parse(v.source, nullptr, false);
      if (source.is_discarded()) source = v.source;
      list.push_back({{"version", v.version},
                      {"time", IsoTime(v.time_ms)},
                      {"time_ms", v.time_ms},
                      {"changed_leaves", v.changed_leaves},
                      {"source", source},
                      {"snapshot", v.has_snapshot},
                      {"diff_bytes", v.diff_bytes}});
    }
    return JsonResponse(200, {{"map_id", id}, {"versions", list}});
  }

  Response Diff(const Request& r, int64_t id) {
    if (!r.query.count("to")) ThrowInvalid("invalid_parameter", "to is required");
    const uint64_t to = ParseUnsigned(QueryParam(r, "to"), "to");
    const uint64_t from = r.query.count("from") ? ParseUnsigned(QueryParam(r, "from"), "from") : 0;
    const core::ChangeSet changes = service.Diff(id, from, to);
    Response response;
    response.content_type = "application/zstd";
    response.body = storage::Store::CompressChanges(changes);
    response.headers.emplace_back("X-Mapfuse-From", std::to_string(from));
    response.headers.emplace_back("X-Mapfuse-To", std::to_string(to));
    response.headers.emplace_back("X-Mapfuse-Changes", std::to_string(changes.size()));
    return response;
  }
};

Api::Api(storage::Store& store, ApiOptions options) : impl_(std::make_unique<Impl>(store, std::move(options))) {}
Api::~Api() = default;

Response Api::Handle(const Request& request) { return impl_->Handle(request); }

void Api::DetachStreams() { impl_->streams.DetachAll(); }

void Api::StartLoading() { impl_->service.StartLoading(); }

void Api::BeginShutdown() {
  impl_->service.StopLoading();
  impl_->guesses.CancelAll();
  impl_->refusion.BeginShutdown();
}

bool Api::IsStreamRequest(const Request& request) {
  const auto segments = SplitPath(request.path);
  return request.method == "GET" && segments.size() == 4 && segments[0] == "v1" && segments[1] == "maps" &&
         segments[3] == "stream";
}

Api::StreamOpen Api::OpenStream(const Request& upgrade, std::shared_ptr<StreamSink> sink) {
  StreamOpen result;
  const auto segments = SplitPath(upgrade.path);
  try {
    const RouteInfo route{"GET", "/v1/maps/{id}/stream", "map:write"};
    // A WebSocket is never subject to CORS: without this Origin check any web page could stream.
    if (auto refused = impl_->guard.CheckBrowser(upgrade, true)) {
      result.rejection = std::move(refused);
      return result;
    }
    const std::optional<int64_t> parsed = ParseMapId(segments.at(2));
    if (!parsed) throw Error(ErrorCode::kNotFound, "map_not_found", "map '" + segments[2] + "' not found");
    const int64_t id = *parsed;
    Guard::Verdict verdict = impl_->guard.Authorize(upgrade, route.scope, id, TokenSources::kHeader);
    if (verdict.rejection) {
      result.rejection = std::move(verdict.rejection);
      result.rejection->principal = verdict.principal.Label();
      return result;
    }
    if (impl_->options.auth) {
      if (auto rejected = impl_->options.auth(upgrade, route)) {
        result.rejection = *rejected;
        return result;
      }
    }
    (void)impl_->service.Get(id);
    impl_->service.ThrowIfUnavailable(id);
    bool offered = false;
    const std::string protocols = upgrade.Header("sec-websocket-protocol");
    size_t start = 0;
    while (start <= protocols.size()) {
      size_t comma = protocols.find(',', start);
      if (comma == std::string::npos) comma = protocols.size();
      std::string p = protocols.substr(start, comma - start);
      p.erase(0, p.find_first_not_of(' '));
      p.erase(p.find_last_not_of(' ') + 1);
      offered = offered || p == kStreamSubprotocol;
      start = comma + 1;
    }
    if (!offered) {
      throw Error(ErrorCode::kInvalidArgument, "unsupported_protocol",
                  "the WebSocket subprotocol must be " + std::string(kStreamSubprotocol));
    }
    result.connection = impl_->streams.Connect(id, std::move(sink), verdict.principal.key);
  } catch (const Error& e) {
    result.rejection = ErrorResponseOf(e);
  }
  return result;
}

bool Api::IsEventRequest(const Request& request) {
  const auto segments = SplitPath(request.path);
  return request.method == "GET" && segments.size() == 4 && segments[0] == "v1" && segments[1] == "maps" &&
         segments[3] == "events";
}

Api::EventsOpen Api::OpenEvents(const Request& request, std::shared_ptr<EventSink> sink) {
  EventsOpen result;
  const auto segments = SplitPath(request.path);
  try {
    const RouteInfo route{"GET", "/v1/maps/{id}/events", "map:read"};
    if (auto refused = impl_->guard.CheckBrowser(request, false)) {
      result.rejection = std::move(refused);
      return result;
    }
    const std::optional<int64_t> parsed = ParseMapId(segments.at(2));
    if (!parsed) throw Error(ErrorCode::kNotFound, "map_not_found", "map '" + segments[2] + "' not found");
    const int64_t id = *parsed;
    // EventSource cannot send headers: ?access_token= is accepted here (docs/security.md).
    Guard::Verdict verdict = impl_->guard.Authorize(request, route.scope, id, TokenSources::kHeaderOrQuery);
    if (verdict.rejection) {
      result.rejection = std::move(verdict.rejection);
      result.rejection->principal = verdict.principal.Label();
      return result;
    }
    if (impl_->options.auth) {
      if (auto rejected = impl_->options.auth(request, route)) {
        result.rejection = *rejected;
        return result;
      }
    }
    result.subscription = impl_->SubscribeEvents(request, id, std::move(sink));
  } catch (const Error& e) {
    result.rejection = ErrorResponseOf(e);
  } catch (const std::exception& e) {
    result.rejection = ErrorResponse(500, "internal", "internal error");
    result.rejection->log_detail = e.what();
  }
  return result;
}

const ApiOptions& Api::options() const { return impl_->options; }

std::string Api::RouteOf(const Request& request) const { return impl_->RouteOf(request); }

Metrics& Api::metrics() { return impl_->metrics; }

}  // namespace mapfuse::api
