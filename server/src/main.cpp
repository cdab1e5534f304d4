// mapfused: parse the configuration, open the store, load the API, serve until SIGTERM/SIGINT.
// Exit codes: 0 after a clean shutdown (and for --help/--version), 1 when startup fails (database,
// address in use...), 2 for a bad configuration.
#include <csignal>
#include <cstdio>
#include <optional>
#include <cstdlib>
#include <exception>
#include <string>

#include "mapfuse/api/api.h"
#include "mapfuse/core/error.h"
#include "mapfuse/server/config.h"
#include "mapfuse/server/server.h"

// jemalloc's options (server/CMakeLists.txt links it; read at its start, MALLOC_CONF overrides).
// By default allocations of 8 MiB and more get an arena that returns their pages at once, so every
// big request body or answer (a 12 MB batch query, a diff) took fresh page faults: batch queries ran
// 1.5-2.4x slower than with glibc. Without that arena they reuse pages like everything else, which
// decay back to the system after 10 s (docs/performance.md, query_bench).
extern "C" {
// NOLINTNEXTLINE: the name jemalloc looks for.
const char* malloc_conf = "oversize_threshold:67108864";
}
#include "mapfuse/storage/store.h"
#include "backup_command.h"
#include "token_command.h"

namespace {

constexpr int kExitStartupFailed = 1;

void IgnoreStopSignals() {
  std::signal(SIGTERM, SIG_IGN);
  std::signal(SIGINT, SIG_IGN);
}
constexpr int kExitBadConfig = 2;

}  // namespace

int main(int argc, char** argv) {
  using namespace mapfuse;
  if (server::IsTokenCommand(argc, argv)) return server::RunTokenCommand(argc, argv);
  if (server::IsBackupCommand(argc, argv)) return server::RunBackupCommand(argc, argv);
  server::CommandLine command_line;
  try {
    command_line = server::ParseCommandLine(argc, argv);
  } catch (const server::ConfigError& e) {
    std::fprintf(stderr, "mapfused: bad configuration: %s\nmapfused: see --help\n", e.what());
    return kExitBadConfig;
  }
  switch (command_line.command) {
    case server::Command::kHelp:
      std::fputs(server::HelpText().c_str(), stdout);
      return 0;
    case server::Command::kVersion:
      std::printf("mapfused %.*s\n", static_cast<int>(server::Version().size()), server::Version().data());
      return 0;
    case server::Command::kRun:
      break;
  }

  server::DaemonOptions& options = command_line.options;
  options.server.handle_signals = true;
  std::string stage = "cannot open the database '" + options.store.path + "'";
  try {
    // Destroyed in reverse: the server (all handlers finished) before the API before the store,
    // which closes SQLite cleanly.
    storage::Store store(options.store);
    if (!options.auth_warning.empty()) std::fprintf(stderr, "%s", options.auth_warning.c_str());
    if (options.api.security.require_tokens && store.ListTokens().empty()) {
      std::fprintf(
          stderr,
          "mapfused: auth is on and the database has no tokens: every request but /healthz and /readyz gets "
          "401; create one with `mapfused token create --name NAME --scope server:admin --db %s`\n",
          options.store.path.c_str());
    }
    stage = "cannot load the maps";
    api::Api api(store, options.api);
    stage = "cannot start the server";
    std::optional<server::Server> server(std::in_place, options.server, api);
    server->Run();
    // From here on a second SIGTERM/SIGINT (Ctrl-C twice, a supervisor's repeat) must not kill the
    // process half-way through the API's teardown, where sessions commit what they hold. ~Server
    // releases its signal set and ignores them again itself (the set's destruction restores the
    // default action); this covers the rest.
    IgnoreStopSignals();
    const int left = server->handlers_left();
    if (left == 0) {
      server.reset();
      IgnoreStopSignals();
    }
    if (left > 0) {
      // Waiting would break the shutdown bound, and destroying the API under running handlers is not
      // safe: leave now, as after kill -9 (each acknowledged version is durable; their clients were
      // answered 503 shutting_down).
      std::fprintf(stderr, "mapfused: exiting with %d request handlers still running\n", left);
      std::fflush(nullptr);
      std::_Exit(0);
    }
  } catch (const core::Error& e) {
    std::fprintf(stderr, "mapfused: %s: %s (%s%s%s)\n", stage.c_str(), e.what(), e.reason().c_str(),
                 e.detail().empty() ? "" : "; ", e.detail().c_str());
    return kExitStartupFailed;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "mapfused: %s: %s\n", stage.c_str(), e.what());
    return kExitStartupFailed;
  }
  return 0;
}
