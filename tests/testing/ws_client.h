// A small blocking WebSocket client for tests (RFC 6455 over POSIX sockets, no Beast: tests compile
// fast). Client frames are masked as the RFC requires; fragmented server messages are joined.
#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <string_view>

namespace mapfuse::testing {

struct WsMessage {
  bool text = true;
  std::string data;
};

/// Not thread safe: one owner thread. Throws std::runtime_error on connection or protocol failures.
class WsClient {
 public:
  /// Connects to 127.0.0.1:port, sends the upgrade for `target` offering `subprotocol` (empty: none).
  /// Throws with the HTTP status line and body if the server does not answer 101.
  /// `extra_headers`: raw header lines sent with the upgrade ("Authorization: Bearer ...\r\n").
  WsClient(uint16_t port, const std::string& target, const std::string& subprotocol = "mapfuse.v1",
           double timeout_s = 30, const std::string& extra_headers = {});
  ~WsClient();
  WsClient(const WsClient&) = delete;
  WsClient& operator=(const WsClient&) = delete;

  /// The Sec-WebSocket-Protocol the server answered.
  [[nodiscard]] const std::string& protocol() const { return protocol_; }

  void SendText(std::string_view text);
  void SendBinary(std::string_view bytes);
  /// Sends a close frame with `code`.
  void SendClose(uint16_t code = 1000);

  /// The next text or binary message; nullopt once the server has closed (close_code() tells how).
  /// Answers pings. Throws on timeout.
  std::optional<WsMessage> Receive();
  /// The close code the server sent (0 if none yet; 1006 if the connection dropped without one).
  [[nodiscard]] uint16_t close_code() const { return close_code_; }

  /// Drops the TCP connection without a close handshake (a robot losing its network).
  void Drop();

 private:
  void SendFrame(uint8_t opcode, std::string_view payload);
  void ReadExact(char* out, size_t n);

  int fd_ = -1;
  double timeout_s_;
  std::string protocol_;
  std::string pending_;  // bytes read past the handshake
  uint16_t close_code_ = 0;
};

}  // namespace mapfuse::testing
