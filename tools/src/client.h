// The CLI's network client: blocking HTTP requests for the REST API and a WebSocket StreamTransport for
// mapfuse.v1 sessions. The only translation unit of the tools that includes Beast (client.cpp).
#pragma once

#include <map>
#include <memory>
#include <stdexcept>
#include <string>
#include <string_view>

#include "mapfuse/tools/replay.h"
#include "mapfuse/tools/text.h"

namespace mapfuse::tools {

/// Connecting failed (refused, timed out, unexpected answer). For a refused upgrade, `status` and
/// `body` hold the server's HTTP answer (e.g. 404 with a map_not_found error body).
class ConnectError : public std::runtime_error {
 public:
  ConnectError(const std::string& message, int status = 0, std::string body = {})
      : std::runtime_error(message), status_(status), body_(std::move(body)) {}
  [[nodiscard]] int status() const { return status_; }
  [[nodiscard]] const std::string& body() const { return body_; }

 private:
  int status_;
  std::string body_;
};

struct HttpAnswer {
  int status = 0;
  std::map<std::string, std::string> headers;  ///< lower-case names
  std::string body;

  [[nodiscard]] std::string Header(const std::string& lower_name) const {
    const auto it = headers.find(lower_name);
    return it == headers.end() ? std::string() : it->second;
  }
};

/// One request on a new connection; `target` is prefixed with the address's base path. A body (or a
/// POST) is sent with `content_type`. Throws ConnectError on connection failures and timeouts. Thread
/// safe (each call has its own connection).
[[nodiscard]] HttpAnswer HttpRequest(const ServerAddress& server, std::string_view method,
                                     const std::string& target, const std::string& body = {},
                                     std::string_view content_type = "application/json",
                                     double timeout_s = 300);

/// Opens a mapfuse.v1 WebSocket on `target` (e.g. "/v1/maps/1/stream"), checking that the server
/// agreed to the subprotocol. Throws ConnectError. The transport runs one I/O thread that reads the
/// server's messages as they come and writes queued messages in order.
[[nodiscard]] std::unique_ptr<StreamTransport> ConnectStream(const ServerAddress& server,
                                                             const std::string& target,
                                                             double connect_timeout_s = 10);

}  // namespace mapfuse::tools
