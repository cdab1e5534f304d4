// The REST API: routes requests to handlers over the map service. Thread safe: Handle() may be
// called from any number of threads at once.
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <string>

#include "mapfuse/api/events.h"
#include "mapfuse/api/http.h"
#include "mapfuse/api/security.h"
#include "mapfuse/api/metrics.h"
#include "mapfuse/api/stream.h"

namespace mapfuse::storage {
class Store;
}

namespace mapfuse::api {

/// Limits enforced by the API (the server enforces the body limit before reading the body).
struct Limits {
  uint64_t max_body_bytes = 256ull << 20;        ///< 413 above
  uint64_t max_points_per_request = 20'000'000;  ///< scans and point queries
  uint64_t max_rays_per_request = 1'000'000;
  /// Sum over rays of max_range / resolution, over segments of the voxels they cross (413
  /// "query_too_expensive").
  uint64_t max_ray_voxels_per_request = 200'000'000;
  uint64_t max_voxels_per_response = 2'000'000;
  uint64_t max_grid_cells = 64'000'000;  ///< PGM/PNG/YAML grids, width x height (413 "grid_too_large")
  /// JSON grids (format=json, the default): a cell costs ~20 bytes while the body is built; 413
  /// "grid_too_large" above.
  uint64_t max_json_grid_cells = 4'000'000;
  /// Per RBPF session (pose_source rbpf): its particles' grids and trajectories at most; a hello whose
  /// one update could need over half of it is invalid_hello, and past it scans get
  /// "rbpf_memory_limit" (docs/rbpf.md).
  uint64_t max_rbpf_session_bytes = 2ull << 30;
  /// JSON bodies parse into a DOM of ~20x their size (a 128 MB points query took 13 GB): 413
  /// json_too_large above; the binary forms (float32 points) take up to max_body_bytes.
  uint64_t max_json_body_bytes = 16ull << 20;
  /// Per scan or streamed frame, before it is fused: voxels its rays cross (413 "scan_too_expensive";
  /// about 2.5 s of one core) and distinct voxels it updates, which bounds the leaves it creates
  /// (422 "too_many_new_leaves"; ~160 bytes a new leaf held in memory).
  uint64_t max_scan_ray_voxels = 100'000'000;  // ~3-10 s of one core; a 640x480 frame at 7 m, 5 cm: ~45 M
  uint64_t max_scan_updated_voxels = 8'000'000;
  /// .bt/.ot import: nodes the file's header may declare (422 "map_too_large", before reading).
  uint64_t max_import_nodes = 20'000'000;
  uint64_t max_compare_voxels = 50'000'000;  ///< point queries of one comparison (occupied voxels + boxes)
  /// Per map: a change that would leave a map with more leaves gets 422 "map_too_large".
  uint64_t max_map_leaves = 50'000'000;
  /// Per merge: the voxel visits it is estimated to cost (every step's points x their ray lengths
  /// in voxels), checked before any work; more gets 422 "merge_too_expensive". 5e8 is about 10 s of
  /// one free core (docs/operations.md).
  uint64_t max_merge_voxel_visits = 500'000'000;
};

/// What a route is, for the auth hook: e.g. {"GET", "/v1/maps/{id}", "maps:read"}.
struct RouteInfo {
  std::string method;
  std::string pattern;
  /// "public", "authenticated", "map:read", "map:write", "map:admin" or "server:admin"
  /// (api/src/auth.h, docs/security.md).
  std::string scope;
};

/// Called before every routed handler. Return a Response to reject the request (e.g. 401), or
/// nullopt to let it through. Must be thread safe.
using AuthHook = std::function<std::optional<Response>(const Request&, const RouteInfo&)>;

/// When the stored maps are restored at start (docs/operations.md, "Start").
enum class MapLoading {
  /// The server listens at once; a thread restores the maps one by one (Api::StartLoading), and
  /// until a map is restored its routes answer 503 map_loading with Retry-After.
  kInBackground,
  /// The Api constructor restores every map before it returns (the server listens after).
  kBeforeServing,
};

struct ApiOptions {
  Limits limits;
  std::string server_version = "0.1.0";
  /// Directory of the static viewer served at "/", empty to disable.
  std::string web_root;
  AuthHook auth;  ///< empty: allow all; runs after the token checks of `security`
  /// Tokens, browser checks and per-client limits (issue 9).
  SecurityOptions security;
  /// The SQLite file, for the database size metrics (file and WAL); empty: not reported.
  std::string database_path;
  /// How often the maps' retention policies are applied (docs/refusion.md), seconds.
  double retention_sweep_s = 30;
  MapLoading map_loading = MapLoading::kInBackground;
  /// Test hook only (mapfused --load-gate-file): the background restore of the k-th map (k from 0)
  /// waits until this file holds a number greater than k. Empty: no gate.
  std::string load_gate_file;
};

class Api {
 public:
  /// Lists the stored maps; with MapLoading::kBeforeServing also restores them all (the latest
  /// versions) before it returns.
  Api(storage::Store& store, ApiOptions options);
  ~Api();
  Api(const Api&) = delete;
  Api& operator=(const Api&) = delete;

  /// Thread safe. Never throws: errors become {"error":{"code","message"}} responses.
  [[nodiscard]] Response Handle(const Request& request);

  [[nodiscard]] const ApiOptions& options() const;

  /// The route pattern a request falls under, for metrics and logs: "/v1/maps/{id}/scans" (also
  /// for a wrong method or a bad id), "/{static}" for the web root, "unmatched" otherwise. Thread safe.
  [[nodiscard]] std::string RouteOf(const Request& request) const;

  /// The server's metrics, served at GET /metrics; the server counts its exchanges here.
  [[nodiscard]] Metrics& metrics();

  /// True for GET /v1/maps/{id}/stream: the server must upgrade such a request to a WebSocket.
  [[nodiscard]] static bool IsStreamRequest(const Request& request);

  /// The outcome of an upgrade request: either a response to send instead of upgrading (unknown
  /// map, auth refused, bad subprotocol), or the connection to feed with the socket's messages.
  struct StreamOpen {
    std::optional<Response> rejection;
    std::shared_ptr<StreamConnection> connection;
  };
  /// Thread safe. Checks the route's auth, the map and the subprotocol; on success the caller
  /// accepts the upgrade (answering with kStreamSubprotocol) and then feeds `connection`.
  [[nodiscard]] StreamOpen OpenStream(const Request& upgrade, std::shared_ptr<StreamSink> sink);

  /// True for GET /v1/maps/{id}/events: the server answers it with an event stream
  /// (text/event-stream, docs/api/events.md) instead of calling Handle().
  [[nodiscard]] static bool IsEventRequest(const Request& request);

  /// The outcome of an event stream request: either a response to send instead (unknown map, bad
  /// `after` / Last-Event-ID, auth refused), or the live subscription feeding `sink`.
  struct EventsOpen {
    std::optional<Response> rejection;
    std::unique_ptr<EventSubscription> subscription;
  };
  /// Thread safe. On success `sink` may already have been handed the first events (the state or
  /// the replay); the caller writes the response header before anything the sink received.
  [[nodiscard]] EventsOpen OpenEvents(const Request& request, std::shared_ptr<EventSink> sink);

  /// Thread safe. Makes every streaming session drop its sink (the transport is going away);
  /// sessions keep running and commit what they hold when the Api is destroyed.
  void DetachStreams();

  /// Thread safe; the server calls it once it listens. Starts restoring the stored maps in the
  /// background (MapLoading::kInBackground), in id order; a no-op otherwise or when called again.
  void StartLoading();

  /// Thread safe; the server calls it first thing on SIGTERM. Cancels running merges (they answer
  /// 503 "shutting_down" with nothing changed, long before the shutdown timeout) and refuses new
  /// ones the same way; stops the background restore (maps not restored by then stay 503
  /// map_loading until the process exits).
  void BeginShutdown();

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace mapfuse::api
