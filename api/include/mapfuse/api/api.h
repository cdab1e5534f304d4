// The REST API: routes requests to handlers over the map service. Thread safe: Handle() may be
// called from any number of threads at once.
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <string>

#include "mapfuse/api/http.h"

namespace mapfuse::storage {
class Store;
}

namespace mapfuse::api {

/// Limits enforced by the API (the server enforces the body limit before reading the body).
struct Limits {
  uint64_t max_body_bytes = 256ull << 20;        ///< 413 above
  uint64_t max_points_per_request = 20'000'000;  ///< scans and point queries
  uint64_t max_rays_per_request = 1'000'000;
  uint64_t max_ray_voxels_per_request = 200'000'000;  ///< sum over rays of max_range / resolution
  uint64_t max_voxels_per_response = 2'000'000;
  uint64_t max_grid_cells = 64'000'000;
};

/// What a route is, for the auth hook: e.g. {"GET", "/v1/maps/{id}", "maps:read"}.
struct RouteInfo {
  std::string method;
  std::string pattern;
  std::string scope;  ///< "maps:read" or "maps:write" (issue: auth scopes)
};

/// Called before every routed handler. Return a Response to reject the request (e.g. 401), or
/// nullopt to let it through. Must be thread safe.
using AuthHook = std::function<std::optional<Response>(const Request&, const RouteInfo&)>;

struct ApiOptions {
  Limits limits;
  std::string server_version = "0.1.0";
  /// Directory of the static viewer served at "/", empty to disable.
  std::string web_root;
  /// Octree snapshot cadence: a full snapshot once this many leaves changed since the last one.
  uint64_t snapshot_every_changed_leaves = 2'000'000;
  AuthHook auth;  ///< empty: allow all
};

class Api {
 public:
  /// Loads every stored map into memory (restores the latest versions).
  Api(storage::Store& store, ApiOptions options);
  ~Api();
  Api(const Api&) = delete;
  Api& operator=(const Api&) = delete;

  /// Thread safe. Never throws: errors become {"error":{"code","message"}} responses.
  [[nodiscard]] Response Handle(const Request& request);

  [[nodiscard]] const ApiOptions& options() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace mapfuse::api
