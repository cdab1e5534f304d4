// The server's Prometheus metrics (GET /metrics, docs/metrics.md): counters and histograms of the
// HTTP exchanges, counted as they end, and gauges read when scraped (maps, streaming sessions, the
// database files, the process). prometheus-cpp stays inside api/src/metrics.cpp.
//
// Every label takes values from a bounded set, so a client cannot grow the series without bound:
// routes are patterns ("/v1/maps/{id}/scans", "unmatched"), methods a fixed list ("other" else),
// statuses three digits, and the per-map and per-session series exist only while the map or the
// session does.
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

namespace mapfuse::api {

/// One finished HTTP exchange, as the server saw it.
struct RequestSample {
  std::string_view method;  ///< as received; mapped to a fixed list
  std::string_view route;   ///< Api::RouteOf(), or "none" when the request never reached the API
  int status = 0;
  double latency_s = 0.0;       ///< from the first byte of the request to the end of the response
  uint64_t request_bytes = 0;   ///< request body
  uint64_t response_bytes = 0;  ///< response body written
};

/// A map's figures at a scrape.
struct MapSample {
  int64_t id = 0;
  uint64_t version = 0;  ///< versions committed to the map (its latest version)
  uint64_t leaves = 0;
  uint64_t memory_bytes = 0;
};

/// A live streaming session's counters at a scrape.
struct SessionSample {
  int64_t map_id = 0;
  std::string id;
  uint64_t frames_received = 0;
  uint64_t frames_fused = 0;
  uint64_t frames_rejected = 0;  ///< refused with queue_full (the robot may send them again)
  uint64_t frame_errors = 0;     ///< answered with an error (bad payload, no pose...)
  uint64_t queue_depth = 0;      ///< frames queued or being prepared, not yet acknowledged
  bool connected = false;
};

/// The maps by state at a scrape (the restore after a start, docs/operations.md).
struct MapStatesSample {
  uint64_t ready = 0;        ///< served
  uint64_t loading = 0;      ///< not restored yet since the start
  uint64_t unavailable = 0;  ///< failed to restore (quarantined)
};

/// What the API reads when it is scraped.
struct ScrapeSample {
  std::vector<MapSample> maps;  ///< the maps served (ready) only
  MapStatesSample map_states;
  std::vector<SessionSample> sessions;
  std::string database_path;  ///< its size and its "-wal" file's are read; empty: not reported
};

/// Thread safe: every method may be called from any thread at any time.
class Metrics {
 public:
  Metrics();
  ~Metrics();
  Metrics(const Metrics&) = delete;
  Metrics& operator=(const Metrics&) = delete;

  /// Counts one finished exchange (requests, latency, bytes).
  void ObserveRequest(const RequestSample& sample);

  /// A function that tells how many connections are open, read at each scrape (the server's
  /// registry). Empty to remove it (the server goes away before the API).
  void SetConnectionsSource(std::function<uint64_t()> source);

  /// The exposition text (Prometheus text format 0.0.4) of every metric, with `sample` and the
  /// process's memory and descriptors read now.
  [[nodiscard]] std::string Expose(const ScrapeSample& sample) const;

  /// The Content-Type of Expose()'s text.
  static constexpr const char* kContentType = "text/plain; version=0.0.4; charset=utf-8";

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace mapfuse::api
