// Line-oriented logging to stderr, one write per line, in one of two formats (--log-format):
//   text  "<ISO-8601 UTC time> <LEVEL> <message>[ rid=<request id>]"
//   json  {"time":"…","level":"info","msg":"…","request_id":"…"} (request lines carry more fields)
// Request ids: each HTTP exchange has one, taken from a well-formed incoming X-Request-Id or made
// here, echoed in the response and written on the exchange's request line and error lines.
#pragma once

#include <atomic>
#include <cstdint>
#include <mutex>
#include <string>
#include <string_view>

#include "mapfuse/server/server.h"

namespace mapfuse::server {

/// Thread safe: any thread may log at any time; whole lines never interleave.
/// Appends `text` as a JSON string literal (quotes, escapes; invalid UTF-8 becomes U+FFFD).
void AppendJsonString(std::string& out, std::string_view text);

class Logger {
 public:
  explicit Logger(LogLevel level, LogFormat format = LogFormat::kText);

  /// Whether lines of `level` are written; check before building an expensive line.
  [[nodiscard]] bool Enabled(LogLevel level) const { return level <= level_; }

  /// Writes one line (a trailing newline is added); `request_id`, if given, names the exchange the
  /// line is about.
  void Log(LogLevel level, std::string_view message, std::string_view request_id = {});

  /// One finished HTTP exchange.
  struct RequestLine {
    std::string_view remote;  ///< "ip:port"
    std::string_view method;
    std::string_view target;  ///< as received (path and query)
    std::string_view route;   ///< the API's route pattern
    std::string_view request_id;
    int status = 0;
    double latency_ms = 0.0;
    uint64_t request_bytes = 0;
    uint64_t response_bytes = 0;  ///< response body bytes written
    std::string_view note;        ///< e.g. "upgraded to a stream"; empty: none
  };
  /// Writes a request line at info: text "<remote> <method> <target> <status> <latency>ms <bytes>B
  /// [<note> ]rid=<id>", or a JSON object with every field. `buffer` is scratch the caller reuses.
  void LogRequest(const RequestLine& line, std::string& buffer);

  /// `incoming` (an X-Request-Id) when it is 1 to 128 characters of [A-Za-z0-9._:-], else a new id
  /// unique in this process ("<8 random hex>-<counter>").
  [[nodiscard]] std::string RequestId(std::string_view incoming);

  /// Replaces `line` with the text prefix "<time> <LEVEL> ", for callers that build text lines in a
  /// buffer they reuse; finish with Write(line).
  static void BeginLine(std::string& line, LogLevel level);
  /// Appends a newline to `line` and writes it.
  void Write(std::string& line);

 private:
  const LogLevel level_;
  const LogFormat format_;
  std::string id_prefix_;  // random per process, so ids of two runs do not collide
  std::atomic<uint64_t> next_id_{1};
  std::mutex mutex_;
};

}  // namespace mapfuse::server
