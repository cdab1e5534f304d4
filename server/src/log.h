// Line-oriented logging to stderr: "<ISO-8601 UTC time> <LEVEL> <message>", one write per line.
#pragma once

#include <mutex>
#include <string>
#include <string_view>

#include "mapfuse/server/server.h"

namespace mapfuse::server {

/// Thread safe: any thread may log at any time; whole lines never interleave.
class Logger {
 public:
  explicit Logger(LogLevel level) : level_(level) {}

  /// Whether lines of `level` are written; check before building an expensive line.
  [[nodiscard]] bool Enabled(LogLevel level) const { return level <= level_; }

  /// Writes one line (a trailing newline is added).
  void Log(LogLevel level, std::string_view message);

  /// Replaces `line` with the prefix "<time> <LEVEL> ", for callers that build lines in a buffer they
  /// reuse; finish with Write(line).
  static void BeginLine(std::string& line, LogLevel level);
  /// Appends a newline to `line` and writes it.
  void Write(std::string& line);

 private:
  const LogLevel level_;
  std::mutex mutex_;
};

}  // namespace mapfuse::server
