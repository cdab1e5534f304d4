// Transport-independent streaming sessions (docs/protocol.md). server/ owns the WebSocket and feeds
// its messages to a StreamConnection; the session answers through a StreamSink.
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <string_view>

namespace mapfuse::api {

/// Where a session's messages go. Implementations must be thread safe: the session's worker thread
/// and the connection's thread both call it. Calls after the connection closed are ignored.
class StreamSink {
 public:
  virtual ~StreamSink() = default;
  /// Queues one JSON text message.
  virtual void SendText(std::string text) = 0;
  /// Closes the connection with a WebSocket close code (1000, 1002, 1008, 1009, 1011, 4004).
  virtual void Close(uint16_t code, std::string reason) = 0;
};

/// One WebSocket connection of a session. Call On* from one thread at a time (the connection's).
class StreamConnection {
 public:
  virtual ~StreamConnection() = default;
  virtual void OnText(std::string_view text) = 0;
  virtual void OnBinary(std::string_view bytes) = 0;
  /// The server is stopping: the session commits what it has received, acknowledges it, and then
  /// closes the connection with 1001. Any thread.
  virtual void OnServerShutdown() = 0;
  /// The connection is gone (closed by either side or dropped). The session stays resumable for a
  /// grace period; no call to the sink follows.
  virtual void OnClosed() = 0;
};

/// The WebSocket subprotocol of this protocol version.
inline constexpr std::string_view kStreamSubprotocol = "mapfuse.v1";
/// Largest binary or text message a session accepts (larger: close 1009).
inline constexpr uint64_t kMaxStreamMessageBytes = 64ull << 20;

}  // namespace mapfuse::api
