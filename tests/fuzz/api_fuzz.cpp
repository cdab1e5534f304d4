// Every REST route with a fuzzed request (api::Api::Handle over a store in memory, no server): the
// query string and body of JSON, binary, PCD, PLY, XYZ, mesh and OctoMap uploads, version
// selectors, grid and voxel parameters. Findings besides crashes: a 500 answer, an error without
// the stable {"error":{"code","message"}} body, and a refused request that changed the map.
//
// Input: byte 0 picks the route (api_routes.h), byte 1 its map (bit 0: an unknown map) and whether the
// query line is used (bit 1); then the query string up to the first '\n' (as in a URL, decoded by
// api::ParseQuery), then the body. Every input meets the same state (a store in memory holding map 1
// with one scan and one initial guess, rebuilt after each accepted write), so a finding replays alone.
#include <memory>
#include <nlohmann/json.hpp>
#include <string>

#include "api_routes.h"
#include "fuzz_util.h"
#include "mapfuse/api/api.h"
#include "mapfuse/storage/store.h"

using namespace mapfuse;

namespace {

// Smaller than the server's defaults so that one input stays fast; the checks are the same code.
api::Limits FuzzLimits() {
  api::Limits limits;
  limits.max_points_per_request = 100'000;
  limits.max_rays_per_request = 10'000;
  limits.max_ray_voxels_per_request = 10'000'000;
  limits.max_voxels_per_response = 100'000;
  limits.max_grid_cells = 4'000'000;
  limits.max_compare_voxels = 1'000'000;
  return limits;
}

// A unit cube, placed 1 m ahead: an initial guess for the {ig} routes.
constexpr char kCubeOff[] =
    "OFF\n8 12 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n0 0 1\n1 0 1\n1 1 1\n0 1 1\n"
    "3 0 2 1\n3 0 3 2\n3 4 5 6\n3 4 6 7\n3 0 1 5\n3 0 5 4\n3 2 3 7\n3 2 7 6\n3 1 2 6\n3 1 6 5\n3 0 4 7\n3 0 "
    "7 3\n";

api::Request MakeRequest(const char* method, std::string path, std::string content_type, std::string body) {
  api::Request r;
  r.method = method;
  r.path = std::move(path);
  if (!content_type.empty()) r.headers["content-type"] = std::move(content_type);
  r.body = std::move(body);
  r.remote = "127.0.0.1:1";
  return r;
}

class Fixture {
 public:
  Fixture() : store_(StoreOptions()), api_(store_, ApiOptions()) {
    Expect(201, MakeRequest("POST", "/v1/maps", "application/json", R"({"name":"fuzz","resolution_m":0.1})"));
    std::string scan = R"({"origin":[0,0,0.5],"points":[)";
    for (int i = 0; i < 20; ++i) {
      scan += (i ? "," : "") + std::string("[") + std::to_string(2.0 + 0.1 * (i % 5)) + "," +
              std::to_string(-1.0 + 0.1 * i) + ",0.5]";
    }
    Expect(200, MakeRequest("POST", "/v1/maps/1/scans", "application/json", scan + "]}"));
    api::Request ig = MakeRequest("POST", "/v1/maps/1/initial-guess", "application/octet-stream", kCubeOff);
    ig.query = {{"format", "off"}, {"name", "cube"}, {"translation", "1,0,0"}};
    Expect(201, ig);
  }

  api::Response Handle(const api::Request& r) { return api_.Handle(r); }

 private:
  static storage::StoreOptions StoreOptions() {
    storage::StoreOptions options;
    options.path = ":memory:";
    options.sync = storage::SyncMode::kNormal;
    options.snapshots.every_changed_leaves = 1000;  // snapshots happen too
    return options;
  }
  static api::ApiOptions ApiOptions() {
    api::ApiOptions options;
    options.limits = FuzzLimits();
    return options;
  }
  void Expect(int status, const api::Request& r) {
    const api::Response response = api_.Handle(r);
    if (response.status != status)
      fuzz::Fail("the fixture's setup request failed", r.path + ": " + response.body);
  }

  storage::Store store_;
  api::Api api_;
};

// {"error":{"code":"...","message":"..."}} with a non-empty snake_case code.
bool StableErrorBody(const api::Response& response) {
  if (response.content_type != "application/json") return false;
  const nlohmann::json body = nlohmann::json::parse(response.body, nullptr, false);
  if (!body.is_object() || !body.contains("error") || !body["error"].is_object()) return false;
  const nlohmann::json& error = body["error"];
  return error.contains("code") && error["code"].is_string() && !error["code"].get<std::string>().empty() &&
         error.contains("message") && error["message"].is_string();
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size < 2) return 0;
  const fuzz::Route& route = fuzz::kRoutes[data[0] % fuzz::kRouteCount];
  const bool unknown_map = data[1] & 1;
  const bool use_query = data[1] & 2;
  std::string_view rest = fuzz::AsView(data + 2, size - 2);
  std::string query;
  if (use_query) {
    const size_t eol = rest.find('\n');
    query = std::string(rest.substr(0, eol));
    rest = eol == std::string_view::npos ? std::string_view() : rest.substr(eol + 1);
  }
  std::string path = route.path;
  if (const size_t at = path.find("{map}"); at != std::string::npos)
    path.replace(at, 5, unknown_map ? "2" : "1");
  api::Request request = MakeRequest(route.method, path, route.content_type, std::string(rest));
  if (!query.empty()) {
    auto parsed = api::ParseQuery(query);
    if (!parsed) return 0;  // the server answers 400 bad_request before routing
    request.query = std::move(*parsed);
  }

  // One fixture for as long as the inputs leave it as it was: rebuilt after anything that may have
  // changed it (a write that was not refused), so every input still meets the same state.
  static std::unique_ptr<Fixture> fixture;
  static std::string versions_before;
  const api::Request probe = MakeRequest("GET", "/v1/maps/1/versions", "", "");
  if (!fixture) {
    fixture = std::make_unique<Fixture>();
    versions_before = fixture->Handle(probe).body;
  }
  const api::Response response = fixture->Handle(request);
  if (response.status == 500) {
    fuzz::Fail("500 answer", request.method + " " + request.path + " -> " + response.body);
  }
  if (response.status >= 400) {
    if (!StableErrorBody(response)) fuzz::Fail("error without the stable JSON body", response.body);
    if (fixture->Handle(probe).body != versions_before)
      fuzz::Fail("a refused request changed the map's versions");
  } else if (request.method != "GET" && request.method != "HEAD") {
    fixture.reset();
  }
  return 0;
}
