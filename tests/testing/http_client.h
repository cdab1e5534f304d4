// A small blocking HTTP/1.1 client for tests, on POSIX sockets (no Beast: tests compile fast).
// One keep-alive connection to 127.0.0.1:port, reopened when the server has closed it.
#pragma once

#include <cstdint>
#include <map>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

namespace mapfuse::testing {

/// Extra request headers, sent in order.
using HttpHeaders = std::vector<std::pair<std::string, std::string>>;

struct HttpResponse {
  int status = 0;
  std::map<std::string, std::string> headers;  ///< lower-case names; repeats joined with ", "
  std::string body;

  /// Header by lower-case name, or empty.
  [[nodiscard]] std::string Header(const std::string& lower_name) const {
    auto it = headers.find(lower_name);
    return it == headers.end() ? std::string() : it->second;
  }
};

/// Not thread safe: one client per thread. Throws std::runtime_error on connection failures,
/// timeouts and unparseable responses.
class HttpClient {
 public:
  /// Connects lazily, on the first request.
  explicit HttpClient(uint16_t port, double timeout_s = 60, std::string host = "127.0.0.1");
  ~HttpClient();
  HttpClient(const HttpClient&) = delete;
  HttpClient& operator=(const HttpClient&) = delete;
  HttpClient(HttpClient&& other) noexcept;
  HttpClient& operator=(HttpClient&& other) noexcept;

  /// Sends one request and reads its response (Content-Length, chunked, or until close). A request
  /// on a reused connection that the server had closed is retried once on a new one. Content-Type is
  /// sent when `content_type` is not empty; Content-Length always for a body (or for POST/PUT/PATCH).
  HttpResponse Request(std::string_view method, std::string_view target, std::string_view body = {},
                       std::string_view content_type = {}, const HttpHeaders& headers = {});

  HttpResponse Get(std::string_view target, const HttpHeaders& headers = {}) {
    return Request("GET", target, {}, {}, headers);
  }
  HttpResponse Post(std::string_view target, std::string_view body,
                    std::string_view content_type = "application/json", const HttpHeaders& headers = {}) {
    return Request("POST", target, body, content_type, headers);
  }
  HttpResponse Put(std::string_view target, std::string_view body,
                   std::string_view content_type = "application/json", const HttpHeaders& headers = {}) {
    return Request("PUT", target, body, content_type, headers);
  }
  HttpResponse Patch(std::string_view target, std::string_view body,
                     std::string_view content_type = "application/json", const HttpHeaders& headers = {}) {
    return Request("PATCH", target, body, content_type, headers);
  }
  HttpResponse Delete(std::string_view target, const HttpHeaders& headers = {}) {
    return Request("DELETE", target, {}, {}, headers);
  }

  /// Sends `bytes` as they are (for malformed-request tests) and reads one response, as if to a
  /// request with method `method_for_response`. Never retried.
  HttpResponse SendRaw(std::string_view bytes, std::string_view method_for_response = "GET");

  /// True if the server has closed the current connection (or there is none): the next request
  /// opens a new one. Does not block.
  [[nodiscard]] bool ServerClosed();

  /// Closes the connection; the next request opens a new one.
  void Close();

  /// How many TCP connections this client has opened so far (keep-alive tests).
  [[nodiscard]] int connections_opened() const { return connections_opened_; }

 private:
  void Connect();
  // Sends all of `data`. Returns false if the server stopped reading (closed or reset) before all was
  // sent: its response may already be waiting.
  bool SendAll(std::string_view data);
  HttpResponse ReadResponse(std::string_view method, bool* received_nothing);
  // Reads more bytes into buffer_; returns false on orderly close.
  bool Fill();

  std::string host_;
  uint16_t port_;
  double timeout_s_;
  int fd_ = -1;
  int connections_opened_ = 0;
  std::string buffer_;   // received but not yet consumed
  double deadline_ = 0;  // monotonic seconds for the current request
};

}  // namespace mapfuse::testing
