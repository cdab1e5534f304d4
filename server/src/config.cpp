#include "mapfuse/server/config.h"

#include <arpa/inet.h>

#include <algorithm>
#include <boost/program_options.hpp>
#include <cctype>
#include <charconv>
#include <cmath>
#include <cstdint>
#include <fstream>
#include <limits>
#include <sstream>
#include <string_view>
#include <vector>

#include "backup_command.h"
#include "token_command.h"

namespace mapfuse::server {
namespace {

namespace po = boost::program_options;

constexpr unsigned kHelpWidth = 100;

// Every key but config/help/version, with the defaults of the options structs as text.
po::options_description SettingOptions() {
  const ServerOptions server;
  const storage::StoreOptions store;
  const api::ApiOptions api;
  po::options_description d("Settings (flags, or `key = value` lines in --config FILE)", kHelpWidth,
                            kHelpWidth / 2);
  auto text = [](std::string def, const char* name) {
    return po::value<std::string>()->default_value(std::move(def))->value_name(name);
  };
  // clang-format off
  d.add_options()
    ("host", text(server.host, "ADDR"), "numeric IPv4/IPv6 address to listen on (0.0.0.0: all)")
    ("port", text(std::to_string(server.port), "N"), "TCP port; 0 picks a free one")
    ("port-file", text(server.port_file, "FILE"), "write the bound port here once listening")
    ("io-threads", text(std::to_string(server.io_threads), "N"), "threads running the sockets")
    ("worker-threads", text(std::to_string(server.worker_threads), "N"),
       "threads running request handlers (default: hardware threads, at least 2)")
    ("max-body-bytes", text(std::to_string(server.max_body_bytes), "SIZE"),
       "largest request body (bytes, or with suffix KiB/MiB/GiB); larger gets 413")
    ("max-header-bytes", text(std::to_string(server.max_header_bytes), "SIZE"),
       "largest request header; larger gets 431")
    ("keep-alive-timeout-s", text("30", "S"), "close a connection idle this long between requests")
    ("read-header-timeout-s", text("10", "S"), "from a request's first byte to the end of its header")
    ("read-body-timeout-s", text("300", "S"), "to receive one request body")
    ("write-timeout-s", text("300", "S"), "to send one response")
    ("shutdown-timeout-s", text("10", "S"),
       "on SIGTERM/SIGINT, wait this long for in-flight requests; then those still running are "
       "answered 503 shutting_down, streams closed with 1001, and the process exits (within ~3 s)")
    ("tls-cert", text("", "FILE"), "PEM certificate chain; with --tls-key the port serves HTTPS/WSS only "
       "(plain HTTP gets 400 tls_required). Both or neither")
    ("tls-key", text("", "FILE"), "PEM private key of --tls-cert")
    ("max-connections", text(std::to_string(server.max_connections), "N"),
       "open connections in total (HTTP, streams, event watchers); beyond, 503 too_many_connections and "
       "close. Held below the open-file limit (raised to its hard limit at start). 0: no cap")
    ("max-connections-per-address", text(std::to_string(server.max_connections_per_address), "N"),
       "open connections per client address (IPv6: per /64); beyond, 503 too_many_connections. 0: no cap")
    ("min-body-bytes-per-s", text(std::to_string(server.min_body_bytes_per_s), "SIZE"),
       "after the first read-header-timeout-s of a request body, a slower average closes the "
       "connection (0: only read-body-timeout-s)")
    ("max-event-watchers", text(std::to_string(server.max_event_watchers), "N"),
       "event streams (GET .../events) in total; beyond, 503 too_many_watchers. 0: no cap")
    ("max-event-watchers-per-address", text(std::to_string(server.max_event_watchers_per_address), "N"),
       "event streams per client address; beyond, 503 too_many_watchers. 0: no cap")
    ("event-write-timeout-s", text("30", "S"), "drop an event watcher whose connection takes no data this long")
    ("db", text(store.path, "FILE"), "SQLite database (created if absent)")
    ("sync", text("full", "full|normal"),
       "full: a version survives power loss; normal: survives a process crash only")
    ("db-max-bytes", text("0", "SIZE"),
       "0: no cap. Else the database grows to about this size at most; writes beyond answer 507 "
       "insufficient_storage as on a full disk (caps a database on a shared disk; tests)")
    ("max-map-leaves", text(std::to_string(api.limits.max_map_leaves), "N"),
       "per map: a change that would leave a map with more leaves answers 422 map_too_large")
    ("max-merge-voxel-visits", text(std::to_string(api.limits.max_merge_voxel_visits), "N"),
       "per merge: refused with 422 merge_too_expensive when estimated (steps x points x ray voxels) above")
    ("max-scan-ray-voxels", text(std::to_string(api.limits.max_scan_ray_voxels), "N"),
       "per scan or streamed frame: voxels its rays may cross; above: 413 scan_too_expensive")
    ("max-scan-updated-voxels", text(std::to_string(api.limits.max_scan_updated_voxels), "N"),
       "per scan or streamed frame: distinct voxels it may update (bounds new leaves); above: 422 "
       "too_many_new_leaves")
    ("max-import-nodes", text(std::to_string(api.limits.max_import_nodes), "N"),
       "per .bt/.ot import: nodes the file may declare; above: 422 map_too_large")
    ("max-json-body-bytes", text(std::to_string(api.limits.max_json_body_bytes), "SIZE"),
       "largest application/json body (JSON parses to ~20x its size); larger gets 413 json_too_large")
    ("max-rbpf-session-bytes", text("2GiB", "SIZE"),
       "per pose_source rbpf session: its filter's grids and trajectories; hellos whose one update could "
       "need over half are invalid_hello, and past it scans get rbpf_memory_limit")
    ("max-json-grid-cells", text(std::to_string(api.limits.max_json_grid_cells), "N"),
       "per grid?format=json: cells (width x height); above: 413 grid_too_large (PGM/PNG: 64 M)")
    ("snapshot-history-ratio", text("0.5", "R"),
       "store a full snapshot of a map once rebuilding from the last one would read R x its leaves of "
       "change sets (each counting --snapshot-version-cost-leaves too); 0: off. Snapshots then hold at "
       "most 1/R x the change sets (docs/architecture.md)")
    ("snapshot-version-cost-leaves", text(std::to_string(store.snapshots.version_cost_leaves), "N"),
       "what reading one stored change set costs beyond its leaves, in leaves (snapshot policy, diff plans)")
    ("snapshot-every-changed-leaves", text("0", "N"),
       "also store a snapshot once this many leaves changed since the last one, whatever the map's size "
       "(the only rule before schema 5, at 2000000); 0: off")
    ("map-loading", text("background", "background|before-listening"),
       "background: listen at once and restore the stored maps one by one (by id) on a thread of their "
       "own; until restored a map answers 503 map_loading, GET /readyz 503. before-listening: restore "
       "them all first, then listen (the behaviour before issue 11)")
    ("load-gate-file", text("", "FILE"),
       "TEST HOOK, not for production: the background restore of the k-th map (k from 0) waits until "
       "FILE holds a number greater than k (tests observe the restore window deterministically)")
    ("retention-sweep-s", text("30", "S"),
       "how often the maps' retention policies freeze ended sessions (docs/refusion.md)")
    ("web-root", text(api.web_root, "DIR"), "directory of the static viewer served at /; empty: none")
    ("auth", text("auto", "auto|on|off"),
       "bearer tokens (`mapfused token create`) on every route but /healthz and /readyz: auto = required when --host "
       "is not loopback, off on loopback; on = always; off = never (a loud warning beyond loopback)")
    ("allowed-host", text("", "NAME[,NAME...]"),
       "Host header names accepted besides localhost, 127.0.0.1, [::1], IP literals and names without a "
       "dot (DNS rebinding guard; others get 403 host_not_allowed); * accepts any")
    ("allowed-origin", text("", "ORIGIN[,...]"),
       "origins (https://ops.example.com) allowed cross-origin unsafe requests, WebSocket upgrades and CORS; "
       "others get 403 origin_not_allowed. Same-origin and Origin-less requests always pass")
    ("rate-limit-rps", text("200", "N"), "requests per second per token (token bucket; 429 rate_limited with "
       "Retry-After beyond); 0: no limit. Only with auth on")
    ("rate-limit-burst", text("400", "N"), "bucket size of --rate-limit-rps: requests a token may make at once")
    ("max-sessions-per-client", text("32", "N"),
       "streaming sessions one token (or one client address with auth off) may hold; beyond, the hello "
       "is refused with too_many_sessions (close 1013). 0: only the server-wide 256")
    ("log-level", text("info", "error|warn|info|debug"), "requests are logged at info")
    ("log-format", text("text", "text|json"),
       "text lines, or one JSON object per line; both carry each request's id (X-Request-Id)");
  // clang-format on
  return d;
}

po::options_description GenericOptions() {
  po::options_description d("Command", kHelpWidth, kHelpWidth / 2);
  d.add_options()("help,h", "print this help and exit")("version", "print the version and exit")(
      "config", po::value<std::string>()->value_name("FILE"), "read settings from this INI file");
  return d;
}

[[noreturn]] void Fail(const std::string& key, const std::string& value, const std::string& expected) {
  throw ConfigError(key, "invalid value '" + value + "' for option '" + key + "': expected " + expected);
}

uint64_t ParseUnsigned(const std::string& key, const std::string& value, uint64_t min, uint64_t max) {
  uint64_t out = 0;
  const char* end = value.data() + value.size();
  auto [ptr, ec] = std::from_chars(value.data(), end, out);
  const std::string expected = "an integer in [" + std::to_string(min) + ", " + std::to_string(max) + "]";
  if (value.empty() || ec != std::errc() || ptr != end || out < min || out > max) Fail(key, value, expected);
  return out;
}

// An integer count of bytes, optionally with a binary suffix (K, KiB, M, MiB, G, GiB; B allowed).
uint64_t ParseBytes(const std::string& key, const std::string& value, uint64_t min, uint64_t max) {
  const std::string expected = "a size in bytes in [" + std::to_string(min) + ", " + std::to_string(max) +
                               "], optionally with suffix KiB, MiB or GiB";
  uint64_t number = 0;
  const char* end = value.data() + value.size();
  auto [ptr, ec] = std::from_chars(value.data(), end, number);
  if (ptr == value.data() || ec != std::errc()) Fail(key, value, expected);
  std::string suffix(ptr, end);
  for (char& c : suffix) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  int shift = 0;
  if (suffix.empty() || suffix == "b") {
    shift = 0;
  } else if (suffix == "k" || suffix == "kib") {
    shift = 10;
  } else if (suffix == "m" || suffix == "mib") {
    shift = 20;
  } else if (suffix == "g" || suffix == "gib") {
    shift = 30;
  } else {
    Fail(key, value, expected);
  }
  if (number > (std::numeric_limits<uint64_t>::max() >> shift)) Fail(key, value, expected);
  const uint64_t bytes = number << shift;
  if (bytes < min || bytes > max) Fail(key, value, expected);
  return bytes;
}

double ParseSeconds(const std::string& key, const std::string& value) {
  // from_chars for double is in GCC 11+, and accepts no leading '+' or spaces: strict enough.
  double out = 0;
  const char* end = value.data() + value.size();
  auto [ptr, ec] = std::from_chars(value.data(), end, out);
  if (value.empty() || ec != std::errc() || ptr != end || !std::isfinite(out) || out <= 0 || out > 1e6) {
    Fail(key, value, "a number of seconds in (0, 1000000]");
  }
  return out;
}

// A non-negative ratio, at most 1000.
double ParseRatio(const std::string& key, const std::string& value) {
  double out = 0;
  const char* end = value.data() + value.size();
  auto [ptr, ec] = std::from_chars(value.data(), end, out);
  if (value.empty() || ec != std::errc() || ptr != end || !std::isfinite(out) || out < 0 || out > 1000) {
    Fail(key, value, "a number in [0, 1000]");
  }
  return out;
}

void CheckAddress(const std::string& key, const std::string& value) {
  unsigned char scratch[16];
  if (inet_pton(AF_INET, value.c_str(), scratch) != 1 && inet_pton(AF_INET6, value.c_str(), scratch) != 1) {
    Fail(key, value, "a numeric IPv4 or IPv6 address such as 127.0.0.1, 0.0.0.0 or ::1");
  }
}

storage::SyncMode ParseSync(const std::string& key, const std::string& value) {
  if (value == "full") return storage::SyncMode::kFull;
  if (value == "normal") return storage::SyncMode::kNormal;
  Fail(key, value, "full or normal");
}

LogLevel ParseLogLevel(const std::string& key, const std::string& value) {
  if (value == "error") return LogLevel::kError;
  if (value == "warn") return LogLevel::kWarn;
  if (value == "info") return LogLevel::kInfo;
  if (value == "debug") return LogLevel::kDebug;
  Fail(key, value, "error, warn, info or debug");
}

LogFormat ParseLogFormat(const std::string& key, const std::string& value) {
  if (value == "text") return LogFormat::kText;
  if (value == "json") return LogFormat::kJson;
  Fail(key, value, "text or json");
}

// "a, b,,c" -> {"a", "b", "c"}.
std::vector<std::string> CommaList(const std::string& text) {
  std::vector<std::string> out;
  std::stringstream in(text);
  std::string item;
  while (std::getline(in, item, ',')) {
    item.erase(0, item.find_first_not_of(" \t"));
    item.erase(item.find_last_not_of(" \t") + 1);
    if (!item.empty()) out.push_back(item);
  }
  return out;
}

bool IsLoopback(const std::string& host) {
  unsigned char v4[4];
  if (inet_pton(AF_INET, host.c_str(), v4) == 1) return v4[0] == 127;
  unsigned char v6[16];
  if (inet_pton(AF_INET6, host.c_str(), v6) != 1) return false;
  static constexpr unsigned char kLoopback6[16] = {0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1};
  static constexpr unsigned char kMapped4[12] = {0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0xff, 0xff};
  return std::equal(v6, v6 + 16, kLoopback6) || (std::equal(v6, v6 + 12, kMapped4) && v6[12] == 127);
}

void RequireNonEmpty(const std::string& key, const std::string& value) {
  if (value.empty()) Fail(key, value, "a non-empty path");
}

// --auth, the browser checks and the per-client limits (issue 9; docs/security.md).
void BuildSecurity(const po::variables_map& vm, DaemonOptions& o) {
  auto get = [&vm](const char* key) { return vm[key].as<std::string>(); };
  api::SecurityOptions& sec = o.api.security;
  const std::string auth = get("auth");
  const bool loopback = IsLoopback(o.server.host);
  if (auth == "on") {
    sec.require_tokens = true;
  } else if (auth == "off") {
    sec.require_tokens = false;
  } else if (auth == "auto") {
    sec.require_tokens = !loopback;
  } else {
    Fail("auth", auth, "auto, on or off");
  }
  if (!sec.require_tokens && !loopback) {
    o.auth_warning =
        "mapfused: WARNING: --auth off on " + o.server.host +
        ", beyond loopback: ANYONE who can reach this port can read, change and delete every map.\n"
        "mapfused: WARNING: create tokens with `mapfused token create` and drop --auth off.\n";
  }
  sec.allowed_hosts = CommaList(get("allowed-host"));
  sec.allowed_origins = CommaList(get("allowed-origin"));
  for (const std::string& origin : sec.allowed_origins) {
    if (origin != "*" && origin.rfind("http://", 0) != 0 && origin.rfind("https://", 0) != 0) {
      Fail("allowed-origin", origin, "origins such as https://ops.example.com (scheme://host[:port])");
    }
  }
  constexpr uint64_t kMaxRate = 1'000'000;
  sec.rate_limit_rps = static_cast<double>(ParseUnsigned("rate-limit-rps", get("rate-limit-rps"), 0, kMaxRate));
  sec.rate_limit_burst =
      static_cast<double>(ParseUnsigned("rate-limit-burst", get("rate-limit-burst"), 1, kMaxRate));
  sec.max_sessions_per_client = ParseUnsigned("max-sessions-per-client", get("max-sessions-per-client"), 0, 256);
}

DaemonOptions Build(const po::variables_map& vm) {
  auto get = [&vm](const char* key) { return vm[key].as<std::string>(); };
  constexpr uint64_t kMaxThreads = 1024;
  DaemonOptions o;
  ServerOptions& s = o.server;
  s.host = get("host");
  CheckAddress("host", s.host);
  s.port = static_cast<uint16_t>(ParseUnsigned("port", get("port"), 0, 65535));
  s.port_file = get("port-file");
  s.io_threads = static_cast<int>(ParseUnsigned("io-threads", get("io-threads"), 1, kMaxThreads));
  s.worker_threads = static_cast<int>(ParseUnsigned("worker-threads", get("worker-threads"), 1, kMaxThreads));
  s.max_body_bytes = ParseBytes("max-body-bytes", get("max-body-bytes"), 1, 1ull << 40);
  s.max_header_bytes =
      static_cast<uint32_t>(ParseBytes("max-header-bytes", get("max-header-bytes"), 1024, 16u << 20));
  s.keep_alive_timeout_s = ParseSeconds("keep-alive-timeout-s", get("keep-alive-timeout-s"));
  s.read_header_timeout_s = ParseSeconds("read-header-timeout-s", get("read-header-timeout-s"));
  s.read_body_timeout_s = ParseSeconds("read-body-timeout-s", get("read-body-timeout-s"));
  s.write_timeout_s = ParseSeconds("write-timeout-s", get("write-timeout-s"));
  s.shutdown_timeout_s = ParseSeconds("shutdown-timeout-s", get("shutdown-timeout-s"));
  s.tls_cert_file = get("tls-cert");
  s.tls_key_file = get("tls-key");
  if (s.tls_cert_file.empty() != s.tls_key_file.empty()) {
    const char* missing = s.tls_cert_file.empty() ? "tls-cert" : "tls-key";
    throw ConfigError(missing, std::string("TLS needs both --tls-cert and --tls-key; '") + missing + "' is missing");
  }
  constexpr uint64_t kMaxCap = 1u << 24;
  s.max_connections = ParseUnsigned("max-connections", get("max-connections"), 0, kMaxCap);
  s.max_connections_per_address =
      ParseUnsigned("max-connections-per-address", get("max-connections-per-address"), 0, kMaxCap);
  s.min_body_bytes_per_s = ParseBytes("min-body-bytes-per-s", get("min-body-bytes-per-s"), 0, 1ull << 40);
  s.max_event_watchers = ParseUnsigned("max-event-watchers", get("max-event-watchers"), 0, kMaxCap);
  s.max_event_watchers_per_address =
      ParseUnsigned("max-event-watchers-per-address", get("max-event-watchers-per-address"), 0, kMaxCap);
  s.event_write_timeout_s = ParseSeconds("event-write-timeout-s", get("event-write-timeout-s"));
  s.log_level = ParseLogLevel("log-level", get("log-level"));
  s.log_format = ParseLogFormat("log-format", get("log-format"));

  o.store.path = get("db");
  RequireNonEmpty("db", o.store.path);
  o.store.sync = ParseSync("sync", get("sync"));
  o.store.max_db_bytes = ParseBytes("db-max-bytes", get("db-max-bytes"), 0, 1ull << 50);
  o.api.limits.max_map_leaves = ParseUnsigned("max-map-leaves", get("max-map-leaves"), 1, 1ull << 40);
  o.api.limits.max_merge_voxel_visits =
      ParseUnsigned("max-merge-voxel-visits", get("max-merge-voxel-visits"), 1, std::numeric_limits<int64_t>::max());
  o.api.limits.max_scan_ray_voxels = ParseUnsigned("max-scan-ray-voxels", get("max-scan-ray-voxels"), 1, 1ull << 40);
  o.api.limits.max_scan_updated_voxels =
      ParseUnsigned("max-scan-updated-voxels", get("max-scan-updated-voxels"), 1, 1ull << 40);
  o.api.limits.max_import_nodes = ParseUnsigned("max-import-nodes", get("max-import-nodes"), 1, 0xFFFFFFFFull);
  o.api.limits.max_json_grid_cells = ParseUnsigned("max-json-grid-cells", get("max-json-grid-cells"), 1, 1ull << 40);
  o.api.limits.max_json_body_bytes = ParseBytes("max-json-body-bytes", get("max-json-body-bytes"), 1024, 1ull << 40);
  o.api.limits.max_rbpf_session_bytes =
      ParseBytes("max-rbpf-session-bytes", get("max-rbpf-session-bytes"), 1ull << 20, 1ull << 40);

  o.api.limits.max_body_bytes = s.max_body_bytes;
  o.api.server_version = std::string(Version());
  o.api.web_root = get("web-root");
  BuildSecurity(vm, o);
  o.api.database_path = o.store.path;  // the database size metrics
  o.store.snapshots.history_ratio = ParseRatio("snapshot-history-ratio", get("snapshot-history-ratio"));
  o.store.snapshots.version_cost_leaves =
      ParseUnsigned("snapshot-version-cost-leaves", get("snapshot-version-cost-leaves"), 0, 1ull << 32);
  o.store.snapshots.every_changed_leaves =
      ParseUnsigned("snapshot-every-changed-leaves", get("snapshot-every-changed-leaves"), 0,
                    std::numeric_limits<int64_t>::max());
  if (o.store.snapshots.history_ratio == 0 && o.store.snapshots.every_changed_leaves == 0) {
    throw ConfigError("snapshot-history-ratio",
                      "--snapshot-history-ratio 0 needs --snapshot-every-changed-leaves: without snapshots every "
                      "past version and diff would compose the whole history");
  }
  const std::string loading = get("map-loading");
  if (loading == "background") {
    o.api.map_loading = api::MapLoading::kInBackground;
  } else if (loading == "before-listening") {
    o.api.map_loading = api::MapLoading::kBeforeServing;
  } else {
    Fail("map-loading", loading, "background or before-listening");
  }
  o.api.load_gate_file = get("load-gate-file");
  o.api.retention_sweep_s =
      static_cast<double>(ParseUnsigned("retention-sweep-s", get("retention-sweep-s"), 1, 86400));
  return o;
}

// program_options names a flag "--port" on the command line and "port" in a file; keep the bare key.
std::string BareKey(const po::error_with_option_name& e) {
  std::string name = e.get_option_name();
  while (!name.empty() && name.front() == '-') name.erase(name.begin());
  return name;
}

}  // namespace

CommandLine ParseCommandLine(int argc, const char* const* argv) {
  const po::options_description settings = SettingOptions();
  po::options_description all;
  all.add(GenericOptions()).add(settings);

  po::variables_map vm;
  try {
    // No guessing: "--po" must not silently mean "--port".
    const int style = po::command_line_style::default_style & ~po::command_line_style::allow_guessing;
    // An empty positional description turns a stray argument into an error instead of ignoring it.
    const po::positional_options_description no_positional;
    po::store(po::command_line_parser(argc, argv).options(all).positional(no_positional).style(style).run(),
              vm);
  } catch (const po::error_with_option_name& e) {
    throw ConfigError(BareKey(e), std::string("command line: ") + e.what());
  } catch (const po::error& e) {
    throw ConfigError("", std::string("command line: ") + e.what());
  }

  CommandLine out;
  if (vm.count("help")) {
    out.command = Command::kHelp;
    return out;
  }
  if (vm.count("version")) {
    out.command = Command::kVersion;
    return out;
  }

  if (vm.count("config")) {
    const std::string path = vm["config"].as<std::string>();
    std::ifstream file(path);
    if (!file) throw ConfigError("config", "cannot read config file '" + path + "'");
    try {
      // Stored after the command line, so a flag wins over the file (program_options keeps the
      // first value stored for a key).
      po::store(po::parse_config_file(file, settings, /*allow_unregistered=*/false), vm);
    } catch (const po::error_with_option_name& e) {
      throw ConfigError(BareKey(e), "config file '" + path + "': " + e.what());
    } catch (const po::error& e) {
      throw ConfigError("", "config file '" + path + "': " + e.what());
    }
  }
  po::notify(vm);
  out.options = Build(vm);
  return out;
}

std::string HelpText() {
  po::options_description all(kHelpWidth, kHelpWidth / 2);
  all.add(GenericOptions()).add(SettingOptions());
  std::ostringstream out;
  out << "mapfused " << Version() << ": the mapfuse map server (HTTP/1.1).\n\n"
      << "Usage: mapfused [--config FILE] [--key value ...]\n"
      << "A flag wins over the same key in the config file; unknown keys are errors (exit code 2).\n\n"
      << all << "\nAPI tokens (needed when --auth is on, or auto beyond loopback):\n"
      << TokenCommandUsage() << "\nBackup and restore (docs/operations.md):\n"
      << BackupCommandUsage();
  return out.str();
}

std::string_view Version() { return MAPFUSE_VERSION; }

}  // namespace mapfuse::server
