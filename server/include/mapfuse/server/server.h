// The HTTP/1.1 front end of mapfused: accepts connections on a pool of io threads and runs each
// request through api::Api on a separate worker pool. Beast and Asio stay inside server/src.
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <string_view>
#include <thread>

namespace mapfuse::api {
class Api;
}

namespace mapfuse::server {

/// Severity of a log line; lines below the configured level are dropped.
enum class LogLevel { kError, kWarn, kInfo, kDebug };

/// How log lines are written: kText "<time> <LEVEL> <message>", kJson one JSON object per line.
enum class LogFormat { kText, kJson };

/// max(2, hardware threads): handlers are CPU bound, but one slow request must not block all.
[[nodiscard]] inline int DefaultWorkerThreads() {
  const unsigned hardware = std::thread::hardware_concurrency();
  return hardware < 2 ? 2 : static_cast<int>(hardware);
}

struct ServerOptions {
  std::string host = "127.0.0.1";  ///< numeric IPv4 or IPv6 address to listen on
  uint16_t port = 8080;            ///< 0 picks a free port; see Server::port()
  /// Once listening, the bound port is written here (atomically, via rename). Empty: not written.
  std::string port_file;
  /// Threads running the sockets. One loop serves thousands of connections: handlers run on the
  /// workers (only tiny queries run inline), so more io threads mostly add contention on few cores.
  int io_threads = 1;
  int worker_threads = DefaultWorkerThreads();  ///< threads running api::Api::Handle
  uint64_t max_body_bytes = 256ull << 20;       ///< larger request bodies get 413
  uint32_t max_header_bytes = 64u << 10;        ///< larger request headers get 431
  double keep_alive_timeout_s = 30;             ///< an idle connection waiting for its next request is closed
  double read_header_timeout_s = 10;            ///< from a request's first byte to the end of its header
  double read_body_timeout_s = 300;             ///< to read one request body
  double write_timeout_s = 300;                 ///< to write one response
  double shutdown_timeout_s = 10;               ///< how long Run() waits for in-flight exchanges on Stop()
  /// PEM certificate chain and private key: both set, the port serves HTTPS and WSS only (plain
  /// HTTP is answered 400 tls_required); both empty, plain HTTP. Bad files fail the constructor.
  std::string tls_cert_file;
  std::string tls_key_file;
  /// Open connections (any kind: HTTP, WebSocket, event stream) in total and per client address
  /// (IPv6: per /64); beyond, a new connection is answered 503 too_many_connections and closed.
  /// 0: no cap. The total is also held below the open-file limit.
  size_t max_connections = 1024;
  size_t max_connections_per_address = 64;
  /// After the first read_header_timeout_s of a body, a slower average than this closes the
  /// connection (0: only read_body_timeout_s applies).
  uint64_t min_body_bytes_per_s = 1024;
  /// Event-stream watchers (GET /v1/maps/{id}/events) in total and per client address; beyond, 503
  /// too_many_watchers. 0: no cap.
  size_t max_event_watchers = 256;
  size_t max_event_watchers_per_address = 16;
  double event_write_timeout_s = 30;  ///< a watcher whose socket takes no data this long is dropped
  LogLevel log_level = LogLevel::kInfo;
  LogFormat log_format = LogFormat::kText;
  /// Run() also stops on SIGINT and SIGTERM. Not a config key: mapfused sets it, in-process tests
  /// leave it off.
  bool handle_signals = false;
};

/// The build's version, e.g. "0.1.0"; sent as `Server: mapfused/<version>`.
[[nodiscard]] std::string_view Version();

/// An HTTP server over one api::Api. Every request is logged to stderr.
///
/// Threads: the constructor, Run() and the destructor belong to one owning thread; Stop() and port()
/// may be called from any thread at any time.
class Server {
 public:
  /// Binds and listens on options.host:options.port, so port() is valid at once; connections wait in
  /// the backlog until Run(). Throws std::runtime_error (naming the address) if it cannot listen.
  /// `api` must outlive the server.
  Server(ServerOptions options, api::Api& api);
  /// Stops and waits for the threads if Run() has not finished.
  ~Server();
  Server(const Server&) = delete;
  Server& operator=(const Server&) = delete;

  /// Serves until Stop() (or a signal, with handle_signals), then shuts down gracefully: stops
  /// accepting, closes idle connections, lets running handlers finish and their responses be written
  /// (up to shutdown_timeout_s). Past it, requests still in a handler are answered 503
  /// shutting_down, streams are closed with 1001, and Run() returns at most about 3 s later even if
  /// handlers still run (see handlers_left()). Call at most once.
  void Run();

  /// After Run(): handlers still running when it returned (0 after a clean stop). The destructor
  /// waits for them; a process that wants to exit at once may _exit instead (nothing acknowledged
  /// is lost: their clients were told shutting_down, and each commit is one transaction).
  [[nodiscard]] int handlers_left() const;

  /// Asks Run() to shut down; returns at once. Before Run(), makes Run() return immediately.
  void Stop();

  /// The bound port (the real one when options.port was 0).
  [[nodiscard]] uint16_t port() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace mapfuse::server
