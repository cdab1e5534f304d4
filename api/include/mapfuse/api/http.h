// Transport-independent HTTP request/response types. server/ converts Beast messages to and from
// these; api/ never sees a socket.
#pragma once

#include <cstdint>
#include <functional>
#include <map>
#include <optional>
#include <string>
#include <utility>
#include <vector>

namespace mapfuse::api {

/// A parsed HTTP request. `path` is decoded and has no query string; `query` holds decoded
/// parameters (last one wins on repeats).
struct Request {
  std::string method;  ///< "GET", "POST", ...
  std::string path;    ///< e.g. "/v1/maps/3/scans"
  std::map<std::string, std::string> query;
  std::map<std::string, std::string> headers;  ///< lower-case names
  std::string body;
  std::string remote;  ///< peer address, for logs and auth

  /// Header by lower-case name, or empty.
  [[nodiscard]] std::string Header(const std::string& lower_name) const {
    auto it = headers.find(lower_name);
    return it == headers.end() ? std::string() : it->second;
  }
  /// Media type without parameters, lower-case ("application/json").
  [[nodiscard]] std::string ContentType() const;
};

struct Response {
  int status = 200;
  std::string content_type = "application/json";
  std::string body;
  std::vector<std::pair<std::string, std::string>> headers;  ///< extra headers
  /// Who asked, set by Api::Handle for logs and metrics (never sent): "token:<id>", or "-" when
  /// auth is off (then limits count by client address).
  std::string principal;
  /// Why the request failed, for the server's error log line only (never sent): set on 5xx answers.
  std::string log_detail;
};

/// Splits "a=1&b=x%20y" into decoded pairs. Returns nullopt on bad percent-encoding.
[[nodiscard]] std::optional<std::map<std::string, std::string>> ParseQuery(const std::string& query);

/// Percent-decodes a path; nullopt on bad encoding.
[[nodiscard]] std::optional<std::string> DecodePercent(const std::string& in, bool plus_is_space);

}  // namespace mapfuse::api
