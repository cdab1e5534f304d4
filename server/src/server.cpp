#include "mapfuse/server/server.h"

#include "mapfuse/api/api.h"

#include <unistd.h>

#include <boost/asio/executor_work_guard.hpp>
#include <boost/asio/io_context.hpp>
#include <boost/asio/ip/address.hpp>
#include <boost/asio/post.hpp>
#include <boost/asio/signal_set.hpp>
#include <boost/asio/thread_pool.hpp>
#include <condition_variable>
#include <csignal>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <mutex>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include "connection_limits.h"
#include "listener.h"
#include "log.h"
#include "shared_state.h"
#include "tls.h"

namespace mapfuse::server {
namespace {

namespace asio = boost::asio;
using tcp = asio::ip::tcp;

tcp::endpoint ParseEndpoint(const ServerOptions& options) {
  boost::system::error_code ec;
  const asio::ip::address address = asio::ip::make_address(options.host, ec);
  if (ec) throw std::runtime_error("bad listen address '" + options.host + "': " + ec.message());
  return {address, options.port};
}

// Written to a temporary file and renamed, so a reader never sees a partial number.
void WritePortFile(const std::string& path, uint16_t port) {
  const std::string temporary = path + ".tmp." + std::to_string(::getpid());
  {
    std::ofstream out(temporary, std::ios::trunc);
    out << port << '\n';
    out.close();
    if (!out) throw std::runtime_error("cannot write port file '" + temporary + "'");
  }
  std::error_code ec;
  std::filesystem::rename(temporary, path, ec);
  if (ec) {
    std::filesystem::remove(temporary, ec);
    throw std::runtime_error("cannot rename port file to '" + path + "'");
  }
}

std::string Url(const std::string& host, uint16_t port, bool tls) {
  const bool v6 = host.find(':') != std::string::npos;
  return (tls ? "https://" : "http://") + (v6 ? "[" + host + "]" : host) + ":" + std::to_string(port);
}

std::string FormatSeconds(double s) {
  char text[32];
  std::snprintf(text, sizeof text, "%g s", s);
  return text;
}

// Past the shutdown timeout: for the 503/1001 answers to get out, then for handlers to end.
constexpr auto kShutdownMargin = std::chrono::seconds(1);
// File descriptors kept apart from the connection cap: the database and its WAL, the listener,
// logs, the io context, lingering refusals of over-cap connections.
constexpr size_t kReservedFiles = 128;

// The total connection cap that fits the open-file limit (raised to the hard limit first).
size_t ConnectionCap(const ServerOptions& options, Logger& logger) {
  std::string note;
  const size_t files = RaiseOpenFileLimit(&note);
  if (!note.empty()) logger.Log(LogLevel::kInfo, note);
  if (files == 0) return options.max_connections;
  const size_t fits = files > kReservedFiles + 16 ? files - kReservedFiles : 16;
  if (options.max_connections == 0 || options.max_connections > fits) {
    logger.Log(LogLevel::kWarn, "the open-file limit (" + std::to_string(files) + ") allows " + std::to_string(fits) +
                                    " connections, not " +
                                    (options.max_connections == 0 ? std::string("unlimited")
                                                                  : std::to_string(options.max_connections)) +
                                    ": capped at " + std::to_string(fits) + " (raise `ulimit -n`)");
    return fits;
  }
  return options.max_connections;
}

std::unique_ptr<TlsContext> LoadTls(const ServerOptions& options) {
  if (options.tls_cert_file.empty() != options.tls_key_file.empty()) {
    throw std::invalid_argument("TLS needs both a certificate file and a key file (--tls-cert and --tls-key)");
  }
  if (options.tls_cert_file.empty()) return nullptr;
  return std::make_unique<TlsContext>(options.tls_cert_file, options.tls_key_file);
}

}  // namespace

struct Server::Impl {
  Impl(ServerOptions server_options, api::Api& api_ref)
      : options(std::move(server_options)),
        logger(options.log_level, options.log_format),
        tls(LoadTls(options)),
        connection_slots(ConnectionCap(options, logger), options.max_connections_per_address),
        watcher_slots(options.max_event_watchers, options.max_event_watchers_per_address),
        state{options, api_ref, logger, workers, connections, "mapfused/" + std::string(Version())},
        ioc(options.io_threads),
        workers(static_cast<size_t>(options.worker_threads)),
        signals(ioc),
        listener(std::make_shared<Listener>(ioc, ParseEndpoint(options), state)) {
    state.tls = tls.get();
    state.connection_slots = &connection_slots;
    state.watcher_slots = &watcher_slots;
    // Read at each scrape of /metrics; removed in ~Server, as the API outlives the server.
    state.api.metrics().SetConnectionsSource([this] { return static_cast<uint64_t>(connections.size()); });
  }

  void Serve();
  void ShutDown();
  void OnSignal(const boost::system::error_code& ec, int signal);

  // Destroyed in reverse order. Sessions still queued in the worker pool or the io_context die with
  // them and need `state` (and what it refers to) alive; the pool goes first as its queued sessions
  // own sockets of the io_context.
  const ServerOptions options;
  Logger logger;
  std::unique_ptr<TlsContext> tls;  // null: plain HTTP
  SlotCounter connection_slots;     // outlive the sessions holding slots
  SlotCounter watcher_slots;
  ConnectionRegistry connections;
  SharedState state;  // refers to `workers` before it is constructed; uses it only later
  asio::io_context ioc;
  asio::thread_pool workers;
  asio::signal_set signals;
  std::shared_ptr<Listener> listener;
  std::vector<std::thread> io_threads;

  std::mutex mutex;
  std::condition_variable stop_requested_cv;
  bool stop_requested = false;
  bool ran = false;
  int handlers_left = 0;  // set by ShutDown() when it gave up waiting for handlers
};

void Server::Impl::OnSignal(const boost::system::error_code& ec, int signal) {
  if (ec) return;  // cancelled
  logger.Log(LogLevel::kInfo,
             std::string("received ") + (signal == SIGTERM ? "SIGTERM" : "SIGINT") + ", shutting down");
  {
    std::lock_guard lock(mutex);
    stop_requested = true;
  }
  stop_requested_cv.notify_all();
  // Keep catching: a second signal during the drain must not kill the process half-way.
  signals.async_wait([this](const boost::system::error_code& next_ec, int next) { OnSignal(next_ec, next); });
}

void Server::Impl::Serve() {
  if (!options.port_file.empty()) WritePortFile(options.port_file, listener->port());
  if (options.handle_signals) {
    signals.add(SIGINT);
    signals.add(SIGTERM);
    signals.async_wait([this](const boost::system::error_code& ec, int signal) { OnSignal(ec, signal); });
  }
  listener->Start();
  logger.Log(LogLevel::kInfo, "mapfused " + std::string(Version()) + " listening on " +
                                  Url(options.host, listener->port(), tls != nullptr) + " (io threads " +
                                  std::to_string(options.io_threads) + ", worker threads " +
                                  std::to_string(options.worker_threads) + ", max body " +
                                  std::to_string(options.max_body_bytes) + " B, max connections " +
                                  std::to_string(connection_slots.max_total()) + " total / " +
                                  std::to_string(connection_slots.max_per_client()) + " per address)");
  // Listening first, then the maps (MapLoading::kInBackground): /healthz answers at once, /readyz
  // once every map is restored, and each map's routes as soon as it is.
  state.api.StartLoading();

  // Keeps the io threads running while handlers finish during shutdown, when no socket op is pending.
  auto work = asio::make_work_guard(ioc);
  io_threads.reserve(static_cast<size_t>(options.io_threads));
  for (int i = 0; i < options.io_threads; ++i) {
    io_threads.emplace_back([this] {
      for (;;) {
        try {
          ioc.run();
          return;
        } catch (const std::exception& e) {  // a bug in a handler: log it, keep serving
          logger.Log(LogLevel::kError, std::string("io thread caught: ") + e.what());
        }
      }
    });
  }

  {
    std::unique_lock lock(mutex);
    stop_requested_cv.wait(lock, [this] { return stop_requested; });
  }
  ShutDown();
}

void Server::Impl::ShutDown() {
  logger.Log(LogLevel::kInfo, "shutting down: closing the listener and idle connections; waiting up to " +
                                  FormatSeconds(options.shutdown_timeout_s) + " for " +
                                  std::to_string(connections.size()) + " open connections (" +
                                  std::to_string(state.handlers_running.load()) + " handlers running)");
  state.api.BeginShutdown();  // long merges answer 503 now instead of outliving the timeout
  listener->Stop();
  connections.ShutdownAll();
  const auto deadline =
      std::chrono::steady_clock::now() + std::chrono::duration_cast<std::chrono::steady_clock::duration>(
                                             std::chrono::duration<double>(options.shutdown_timeout_s));
  if (!connections.WaitUntilEmpty(deadline)) {
    logger.Log(LogLevel::kWarn, std::to_string(connections.size()) + " connections still open after " +
                                    FormatSeconds(options.shutdown_timeout_s) +
                                    "; closing them (requests still in a handler are answered 503 "
                                    "shutting_down, streams closed with 1001)");
    connections.CloseAll();
    // A moment for those answers and closes to go out on the io threads before they stop.
    (void)connections.WaitUntilEmpty(std::chrono::steady_clock::now() + kShutdownMargin);
  }
  // Streaming sessions outlive their sockets (they commit what they hold when the Api goes):
  // cut them off from the connections before the io_context, which their sinks post to, stops.
  state.api.DetachStreams();
  ioc.stop();
  for (auto& thread : io_threads) thread.join();
  io_threads.clear();
  // Handlers cannot be interrupted safely (one may be committing a version), and their clients have
  // had their answer: wait for them a little, not past the timeout and its margins.
  const auto handlers_deadline = deadline + 2 * kShutdownMargin;
  if (const int running = state.handlers_running.load(); running > 0) {
    logger.Log(LogLevel::kWarn, "waiting for " + std::to_string(running) + " running handlers to finish");
  }
  while (state.handlers_running.load() > 0 && std::chrono::steady_clock::now() < handlers_deadline) {
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  if (const int running = state.handlers_running.load(); running > 0) {
    handlers_left = running;
    logger.Log(LogLevel::kWarn, std::to_string(running) +
                                    " handlers still running past the shutdown timeout; not waiting for "
                                    "them (their clients were answered 503 shutting_down)");
    return;
  }
  workers.join();
  logger.Log(LogLevel::kInfo, "stopped");
}

Server::Server(ServerOptions options, api::Api& api) {
  if (options.io_threads < 1 || options.worker_threads < 1) {
    throw std::invalid_argument("io_threads and worker_threads must be at least 1");
  }
  impl_ = std::make_unique<Impl>(std::move(options), api);
}

Server::~Server() {
  if (!impl_) return;
  impl_->state.api.metrics().SetConnectionsSource({});
  // Run() was never called or has returned; make sure no thread is left.
  Stop();
  impl_->state.api.DetachStreams();
  impl_->ioc.stop();
  for (auto& thread : impl_->io_threads) thread.join();
  impl_->workers.join();
  if (impl_->options.handle_signals) {
    // Destroying the signal set restores the default action, and the rest of the teardown (the
    // pool, the io_context, the sessions of `state`) takes a while: a supervisor's second SIGTERM
    // then killed the process half-way (exit 143). Release the set here and ignore the signals at
    // once, before the members go.
    boost::system::error_code ignored;
    impl_->signals.clear(ignored);
    std::signal(SIGTERM, SIG_IGN);
    std::signal(SIGINT, SIG_IGN);
  }
}

void Server::Run() {
  {
    std::lock_guard lock(impl_->mutex);
    if (impl_->ran) throw std::logic_error("Server::Run() called twice");
    impl_->ran = true;
    if (impl_->stop_requested) return;
  }
  impl_->Serve();
}

void Server::Stop() {
  {
    std::lock_guard lock(impl_->mutex);
    impl_->stop_requested = true;
  }
  impl_->stop_requested_cv.notify_all();
}

uint16_t Server::port() const { return impl_->listener->port(); }

int Server::handlers_left() const { return impl_->handlers_left; }

}  // namespace mapfuse::server
