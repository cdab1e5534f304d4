// What the listener, the sessions and the server share: options, the API, the logger, the worker
// pool and the registry of live connections used for shutdown.
#pragma once

#include <atomic>
#include <boost/asio/thread_pool.hpp>
#include <chrono>
#include <condition_variable>
#include <cstddef>
#include <memory>
#include <mutex>
#include <string>
#include <unordered_map>

#include "log.h"
#include "mapfuse/server/server.h"

namespace mapfuse::api {
class Api;
}

namespace mapfuse::server {

class SlotCounter;
class TlsContext;

/// What the server needs from a live connection when it shuts down (implemented by HttpSession).
class Connection {
 public:
  virtual ~Connection() = default;
  /// Thread safe. Finish the exchange under way (a request whose header has arrived is read,
  /// handled and answered with `Connection: close`), close when idle.
  virtual void Shutdown() = 0;
  /// Thread safe. Close the socket now.
  virtual void Close() = 0;
};

/// The live connections. Thread safe: every method may be called from any thread.
class ConnectionRegistry {
 public:
  /// Registers a connection under `key`; returns false once shutdown has begun (the caller then
  /// closes it).
  [[nodiscard]] bool Add(const Connection* key, std::weak_ptr<Connection> connection);
  /// Unregisters `key` (from the connection's destructor).
  void Remove(const Connection* key);
  /// Refuses further Add() calls and asks every live connection to Shutdown().
  void ShutdownAll();
  /// Asks every live connection to Close().
  void CloseAll();
  /// Blocks until no connection is registered or `deadline` passes; true if none is left.
  [[nodiscard]] bool WaitUntilEmpty(std::chrono::steady_clock::time_point deadline);
  [[nodiscard]] size_t size() const;

 private:
  template <typename F>
  void ForEach(F&& f);

  mutable std::mutex mutex_;
  std::condition_variable emptied_;
  bool shutting_down_ = false;
  std::unordered_map<const Connection*, std::weak_ptr<Connection>> connections_;
};

/// Everything a session needs, owned by the server and alive until every session is gone.
struct SharedState {
  const ServerOptions& options;
  api::Api& api;
  Logger& logger;
  boost::asio::thread_pool& workers;
  ConnectionRegistry& connections;
  const std::string server_header;        ///< "mapfused/<version>"
  std::atomic<int> handlers_running = 0;  ///< requests inside api::Api::Handle now
  TlsContext* tls = nullptr;              ///< set: the port serves TLS only (owned by the server)
  SlotCounter* connection_slots = nullptr;  ///< connection caps (owned by the server, always set)
  SlotCounter* watcher_slots = nullptr;     ///< event-stream watcher caps (idem)
};

}  // namespace mapfuse::server
