// mapfused's configuration: command-line flags and an optional INI file (`key = value`, the same
// names as the flags), checked against a schema at start.
#pragma once

#include <stdexcept>
#include <string>

#include "mapfuse/api/api.h"
#include "mapfuse/server/server.h"
#include "mapfuse/storage/store.h"

namespace mapfuse::server {

/// Everything mapfused is configured with: one options struct per component it builds.
struct DaemonOptions {
  ServerOptions server;
  storage::StoreOptions store;  ///< path ("db"), sync, snapshot policy
  /// web_root, server_version; limits.max_body_bytes equals
  /// server.max_body_bytes.
  api::ApiOptions api;
  /// Printed at start when auth is off on a non-loopback address (--auth off): empty otherwise.
  std::string auth_warning;
};

/// A configuration that cannot be used. what() is the message for the operator.
class ConfigError : public std::runtime_error {
 public:
  ConfigError(std::string key, const std::string& message)
      : std::runtime_error(message), key_(std::move(key)) {}
  /// The offending option ("port"), or empty when the problem is not one option's.
  [[nodiscard]] const std::string& key() const noexcept { return key_; }

 private:
  std::string key_;
};

/// What the command line asks mapfused to do.
enum class Command { kRun, kHelp, kVersion };

struct CommandLine {
  Command command = Command::kRun;
  DaemonOptions options;
};

/// Parses `argv` and, if given, the `--config FILE` it names; a flag wins over the same key in the
/// file. Unknown keys, repeated flags and bad values throw ConfigError. Thread safe.
[[nodiscard]] CommandLine ParseCommandLine(int argc, const char* const* argv);

/// The --help text: every option with its default.
[[nodiscard]] std::string HelpText();

}  // namespace mapfuse::server
