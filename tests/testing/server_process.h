// Runs the real mapfused binary for end-to-end tests: its own temporary directory (database, port
// file, captured stderr), started on a free port, ready when /readyz (or /healthz) answers.
#pragma once

#include <sys/types.h>

#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

#include "testing/http_client.h"

namespace mapfuse::testing {

/// What a start waits for before it returns.
enum class StartWait {
  kReady,      ///< GET /readyz answers 200: every stored map is restored (or quarantined)
  kListening,  ///< GET /healthz answers 200: the server listens; maps may still be loading
};

/// Not thread safe: one owner. Throws std::runtime_error (with the tail of the server's stderr) if
/// the server does not come up.
class ServerProcess {
 public:
  /// Starts `mapfused --port-file <dir>/port --port 0 --db <dir>/mapfuse.db <extra_args...>` and
  /// waits (up to 20 s) until it is ready (`wait`). A "--port" or "--db" in `extra_args` replaces
  /// the default one.
  explicit ServerProcess(std::vector<std::string> extra_args = {}, StartWait wait = StartWait::kReady);
  /// Kills the server if it still runs, removes the temporary directory.
  ~ServerProcess();
  ServerProcess(const ServerProcess&) = delete;
  ServerProcess& operator=(const ServerProcess&) = delete;

  /// The server's process id (for tests that signal it themselves).
  [[nodiscard]] pid_t pid() const { return pid_; }
  /// The port the server listens on now (changes on Restart()).
  [[nodiscard]] uint16_t port() const { return port_; }
  /// A new client for this server.
  [[nodiscard]] HttpClient Client(double timeout_s = 60) const { return HttpClient(port_, timeout_s); }

  /// SIGTERM, then waits for the exit. Returns the exit code, or 128 + signal if killed by one.
  int Terminate();
  /// SIGKILL, then waits. Returns 128 + 9 (or the exit code if it had already exited).
  int Kill();
  /// Starts the server again on the same database (after Terminate() or Kill(); kills it first if
  /// it still runs) and waits for it as `wait` says. `extra_args` replaces the original extra
  /// arguments when given.
  void Restart(StartWait wait = StartWait::kReady);
  void Restart(std::vector<std::string> extra_args, StartWait wait = StartWait::kReady);

  /// Whether the process is still running (reaps it if it has exited).
  [[nodiscard]] bool running();
  /// Everything the server wrote to stderr (and stdout) so far, across restarts.
  [[nodiscard]] std::string stderr_text() const;
  /// The temporary directory of this server, and the database in it.
  [[nodiscard]] const std::filesystem::path& dir() const { return dir_; }
  [[nodiscard]] std::filesystem::path db_path() const { return dir_ / "mapfuse.db"; }

 private:
  void Start(StartWait wait);
  int Signal(int signal);
  int Wait();
  [[nodiscard]] std::string StderrTail(size_t max_bytes = 4000) const;

  std::filesystem::path dir_;
  std::vector<std::string> extra_args_;
  pid_t pid_ = -1;
  int exit_status_ = -1;  // of the last run, once reaped
  uint16_t port_ = 0;
};

}  // namespace mapfuse::testing
