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
  LogLevel log_level = LogLevel::kInfo;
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
  /// (up to shutdown_timeout_s), and returns once no handler runs any more. Call at most once.
  void Run();

  /// Asks Run() to shut down; returns at once. Before Run(), makes Run() return immediately.
  void Stop();

  /// The bound port (the real one when options.port was 0).
  [[nodiscard]] uint16_t port() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace mapfuse::server
