// Prometheus metrics over prometheus-cpp's core library: a registry of the counted families (HTTP
// exchanges), and families built at each scrape from what the API reads then (maps, sessions,
// database, process), serialised together with prometheus::TextSerializer. No exposer: the text is
// served by the API's own route.
#include "mapfuse/api/metrics.h"

#include <prometheus/counter.h>
#include <prometheus/family.h>
#include <prometheus/histogram.h>
#include <prometheus/metric_family.h>
#include <prometheus/registry.h>
#include <prometheus/text_serializer.h>
#include <sys/resource.h>
#include <sys/stat.h>
#include <unistd.h>

#include <array>
#include <filesystem>
#include <fstream>
#include <mutex>
#include <sstream>

namespace mapfuse::api {
namespace {

// Upper bounds in seconds: from a cached point query (~0.1 ms) to a large merge (tens of seconds).
const prometheus::Histogram::BucketBoundaries kLatencyBuckets = {
    0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30, 60};

// A fixed set, so a client inventing methods does not add series.
std::string MethodLabel(std::string_view method) {
  static constexpr std::array<std::string_view, 7> kKnown = {"GET",   "HEAD",   "POST",   "PUT",
                                                             "PATCH", "DELETE", "OPTIONS"};
  for (std::string_view known : kKnown) {
    if (method == known) return std::string(known);
  }
  return "other";
}

std::string StatusLabel(int status) {
  return status >= 100 && status <= 599 ? std::to_string(status) : "other";
}

using Labels = std::vector<prometheus::ClientMetric::Label>;

prometheus::MetricFamily Family(std::string name, std::string help, prometheus::MetricType type) {
  prometheus::MetricFamily family;
  family.name = std::move(name);
  family.help = std::move(help);
  family.type = type;
  return family;
}

void AddGauge(prometheus::MetricFamily& family, Labels labels, double value) {
  prometheus::ClientMetric metric;
  metric.label = std::move(labels);
  metric.gauge.value = value;
  family.metric.push_back(std::move(metric));
}

void AddCounter(prometheus::MetricFamily& family, Labels labels, double value) {
  prometheus::ClientMetric metric;
  metric.label = std::move(labels);
  metric.counter.value = value;
  family.metric.push_back(std::move(metric));
}

prometheus::MetricFamily Single(std::string name, std::string help, double value) {
  prometheus::MetricFamily family = Family(std::move(name), std::move(help), prometheus::MetricType::Gauge);
  AddGauge(family, {}, value);
  return family;
}

// Bytes of a file, or -1 if it does not exist (":memory:", no WAL yet).
double FileBytes(const std::string& path) {
  struct stat st {};
  return ::stat(path.c_str(), &st) == 0 ? static_cast<double>(st.st_size) : -1.0;
}

void AppendProcess(std::vector<prometheus::MetricFamily>& out) {
  // statm: size resident shared text lib data dt, in pages.
  std::ifstream statm("/proc/self/statm");
  uint64_t size_pages = 0, resident_pages = 0;
  if (statm >> size_pages >> resident_pages) {
    const double page = static_cast<double>(::sysconf(_SC_PAGESIZE));
    out.push_back(
        Single("process_resident_memory_bytes", "Resident memory size in bytes.", resident_pages * page));
    out.push_back(Single("process_virtual_memory_bytes", "Virtual memory size in bytes.", size_pages * page));
  }
  std::error_code ec;
  double fds = 0;
  for (auto it = std::filesystem::directory_iterator("/proc/self/fd", ec);
       !ec && it != std::filesystem::directory_iterator(); it.increment(ec)) {
    ++fds;
  }
  if (!ec) out.push_back(Single("process_open_fds", "Number of open file descriptors.", fds));
  struct rlimit limit {};
  if (::getrlimit(RLIMIT_NOFILE, &limit) == 0 && limit.rlim_cur != RLIM_INFINITY) {
    out.push_back(Single("process_max_fds", "Maximum number of open file descriptors.",
                         static_cast<double>(limit.rlim_cur)));
  }
}

}  // namespace

struct Metrics::Impl {
  Impl()
      : registry(std::make_shared<prometheus::Registry>()),
        requests(prometheus::BuildCounter()
                     .Name("mapfuse_http_requests_total")
                     .Help("HTTP requests answered, by method, route pattern and status.")
                     .Register(*registry)),
        latency(
            prometheus::BuildHistogram()
                .Name("mapfuse_http_request_duration_seconds")
                .Help("From a request's first byte to the end of its response, by method and route pattern.")
                .Register(*registry)),
        bytes_in(prometheus::BuildCounter()
                     .Name("mapfuse_http_request_bytes_total")
                     .Help("Request body bytes received, by route pattern.")
                     .Register(*registry)),
        bytes_out(prometheus::BuildCounter()
                      .Name("mapfuse_http_response_bytes_total")
                      .Help("Response body bytes sent, by route pattern.")
                      .Register(*registry)) {}

  std::shared_ptr<prometheus::Registry> registry;
  prometheus::Family<prometheus::Counter>& requests;
  prometheus::Family<prometheus::Histogram>& latency;
  prometheus::Family<prometheus::Counter>& bytes_in;
  prometheus::Family<prometheus::Counter>& bytes_out;

  mutable std::mutex source_mutex;
  std::function<uint64_t()> connections;
};

Metrics::Metrics() : impl_(std::make_unique<Impl>()) {}
Metrics::~Metrics() = default;

void Metrics::ObserveRequest(const RequestSample& sample) {
  const std::string method = MethodLabel(sample.method);
  const std::string route(sample.route.empty() ? std::string_view("none") : sample.route);
  // Family::Add returns the existing series for labels it holds (under the family's mutex).
  impl_->requests.Add({{"method", method}, {"route", route}, {"status", StatusLabel(sample.status)}})
      .Increment();
  impl_->latency.Add({{"method", method}, {"route", route}}, kLatencyBuckets)
      .Observe(sample.latency_s > 0 ? sample.latency_s : 0.0);
  impl_->bytes_in.Add({{"route", route}}).Increment(static_cast<double>(sample.request_bytes));
  impl_->bytes_out.Add({{"route", route}}).Increment(static_cast<double>(sample.response_bytes));
}

void Metrics::SetConnectionsSource(std::function<uint64_t()> source) {
  std::lock_guard lock(impl_->source_mutex);
  impl_->connections = std::move(source);
}

std::string Metrics::Expose(const ScrapeSample& sample) const {
  using prometheus::MetricType;
  std::vector<prometheus::MetricFamily> families = impl_->registry->Collect();

  {
    std::lock_guard lock(impl_->source_mutex);
    if (impl_->connections) {
      families.push_back(Single("mapfuse_connections_open",
                                "Open client connections (HTTP, WebSocket streams, event streams).",
                                static_cast<double>(impl_->connections())));
    }
  }

  families.push_back(Single("mapfuse_maps", "Maps served.", static_cast<double>(sample.maps.size())));
  auto states =
      Family("mapfuse_maps_by_state",
             "Maps by state: ready (served), loading (not restored yet since the start), unavailable "
             "(failed to restore).",
             MetricType::Gauge);
  AddGauge(states, {{"state", "ready"}}, static_cast<double>(sample.map_states.ready));
  AddGauge(states, {{"state", "loading"}}, static_cast<double>(sample.map_states.loading));
  AddGauge(states, {{"state", "unavailable"}}, static_cast<double>(sample.map_states.unavailable));
  families.push_back(std::move(states));
  families.push_back(Single("mapfuse_ready",
                            "1 once every stored map is restored (or quarantined): GET /readyz 200.",
                            sample.map_states.loading == 0 ? 1.0 : 0.0));
  auto versions = Family("mapfuse_map_versions_total", "Versions committed to a map since it was created.",
                         MetricType::Counter);
  auto leaves = Family("mapfuse_map_leaves", "Leaves of a map's latest version.", MetricType::Gauge);
  auto memory = Family("mapfuse_map_memory_bytes", "Memory of a map's octree (one copy).", MetricType::Gauge);
  for (const MapSample& map : sample.maps) {
    const std::string id = std::to_string(map.id);
    AddCounter(versions, {{"map", id}}, static_cast<double>(map.version));
    AddGauge(leaves, {{"map", id}}, static_cast<double>(map.leaves));
    AddGauge(memory, {{"map", id}}, static_cast<double>(map.memory_bytes));
  }
  for (auto* family : {&versions, &leaves, &memory}) {
    if (!family->metric.empty()) families.push_back(std::move(*family));
  }

  families.push_back(Single("mapfuse_stream_sessions", "Live streaming sessions.",
                            static_cast<double>(sample.sessions.size())));
  auto received =
      Family("mapfuse_stream_frames_received_total", "Frames a session has queued.", MetricType::Counter);
  auto fused = Family("mapfuse_stream_frames_fused_total", "Frames a session has fused into its map.",
                      MetricType::Counter);
  auto rejected =
      Family("mapfuse_stream_frames_rejected_total",
             "Frames a session refused: queue_full (may be sent again) or error (answered with an error).",
             MetricType::Counter);
  auto queue = Family("mapfuse_stream_queue_depth", "Frames of a session queued or being prepared.",
                      MetricType::Gauge);
  auto connected =
      Family("mapfuse_stream_session_connected", "1 while a session has its connection.", MetricType::Gauge);
  for (const SessionSample& s : sample.sessions) {
    const Labels labels = {{"map", std::to_string(s.map_id)}, {"session", s.id}};
    auto with_reason = [&labels](const char* reason) {
      Labels l = labels;
      l.push_back({"reason", reason});
      return l;
    };
    AddCounter(received, labels, static_cast<double>(s.frames_received));
    AddCounter(fused, labels, static_cast<double>(s.frames_fused));
    AddCounter(rejected, with_reason("queue_full"), static_cast<double>(s.frames_rejected));
    AddCounter(rejected, with_reason("error"), static_cast<double>(s.frame_errors));
    AddGauge(queue, labels, static_cast<double>(s.queue_depth));
    AddGauge(connected, labels, s.connected ? 1.0 : 0.0);
  }
  for (auto* family : {&received, &fused, &rejected, &queue, &connected}) {
    if (!family->metric.empty()) families.push_back(std::move(*family));
  }

  if (!sample.database_path.empty()) {
    auto database = Family("mapfuse_database_bytes",
                           "Size of the SQLite database: the main file and its WAL.", MetricType::Gauge);
    for (const auto& [file, suffix] : {std::pair{"main", ""}, std::pair{"wal", "-wal"}}) {
      const double bytes = FileBytes(sample.database_path + suffix);
      AddGauge(database, {{"file", file}}, bytes < 0 ? 0.0 : bytes);
    }
    families.push_back(std::move(database));
  }

  AppendProcess(families);

  std::ostringstream out;
  prometheus::TextSerializer().Serialize(out, families);
  return out.str();
}

}  // namespace mapfuse::api
