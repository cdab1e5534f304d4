// Blocking test clients that speak TLS (HTTPS, WSS, the event feed over HTTPS) and that can bind a
// chosen source address (127.0.0.2, ...: Linux routes all of 127.0.0.0/8 to lo, so each is a distinct
// client address for the server's per-address caps). Built on Beast + OpenSSL inside tls_client.cpp;
// this header stays light.
#pragma once

#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <string_view>

#include "testing/http_client.h"

namespace mapfuse::testing {

struct TlsClientOptions {
  bool tls = true;                        ///< false: plain TCP (for the source address alone)
  std::string ca_file;                    ///< PEM file of the certificate to trust; empty: no verification
  std::string server_name = "localhost";  ///< SNI and the name the certificate must carry
  std::string source_address;             ///< bind to this local IPv4 address first; empty: any
  double timeout_s = 30;                  ///< per operation (connect, handshake, one request, one message)
};

/// One connection to 127.0.0.1:port, opened in the constructor (TCP connect and the TLS handshake).
/// Not thread safe: one owner. Throws std::runtime_error on failures and timeouts.
class TlsHttpClient {
 public:
  TlsHttpClient(uint16_t port, TlsClientOptions options);
  ~TlsHttpClient();
  TlsHttpClient(const TlsHttpClient&) = delete;
  TlsHttpClient& operator=(const TlsHttpClient&) = delete;

  /// One request on this connection (keep-alive) and its whole response.
  HttpResponse Request(std::string_view method, std::string_view target, std::string_view body = {},
                       std::string_view content_type = {}, const HttpHeaders& headers = {});
  HttpResponse Get(std::string_view target) { return Request("GET", target); }

  /// Writes raw bytes (a partial request, for slow-client tests).
  void SendRaw(std::string_view bytes);
  /// Reads one response after SendRaw() (Content-Length framed, or up to the close).
  HttpResponse ReadResponse();
  /// Waits up to the timeout for the server to close the connection: true if it did (data that
  /// arrives first is read and dropped), false on timeout.
  bool WaitForClose();

  /// Sends a GET for an event stream, reads the response header; the status is returned, and the
  /// stream is then read with NextEventBlock().
  int OpenEventStream(std::string_view target);
  /// The next block up to a blank line (an event, a comment, the retry hint) of the stream; nullopt
  /// once the server has closed.
  std::optional<std::string> NextEventBlock();

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

/// A WebSocket client over TLS (wss://) on 127.0.0.1:port. Not thread safe.
class TlsWsClient {
 public:
  /// Connects, handshakes TLS, upgrades `target` offering `subprotocol`. Throws (with the HTTP
  /// status) if the server does not answer 101.
  TlsWsClient(uint16_t port, const std::string& target, TlsClientOptions options,
              const std::string& subprotocol = "mapfuse.v1");
  ~TlsWsClient();
  TlsWsClient(const TlsWsClient&) = delete;
  TlsWsClient& operator=(const TlsWsClient&) = delete;

  void SendText(std::string_view text);
  void SendBinary(std::string_view bytes);
  /// The next message (text: whether it was a text frame); nullopt once the server has closed.
  std::optional<std::pair<bool, std::string>> Receive();
  /// The close code the server sent (0 if none yet; 1006 if the connection dropped without one).
  [[nodiscard]] uint16_t close_code() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace mapfuse::testing
