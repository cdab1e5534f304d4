// `mapfused token create|list|revoke`: manages the API tokens in the database, also while a server
// runs on it (the server re-reads tokens every second; docs/security.md).
#pragma once

namespace mapfuse::server {

/// True when argv names the token subcommand (`mapfused token ...`).
[[nodiscard]] bool IsTokenCommand(int argc, const char* const* argv);

/// Runs `mapfused token ...`; returns the exit code: 0 done, 1 the database failed or the token is
/// unknown, 2 bad usage. Prints a created token's text once, alone on stdout.
[[nodiscard]] int RunTokenCommand(int argc, const char* const* argv);

/// The usage lines of the subcommand, for --help.
[[nodiscard]] const char* TokenCommandUsage();

}  // namespace mapfuse::server
