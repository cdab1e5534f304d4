// Streams a log's frames over one mapfuse.v1 session (docs/protocol.md) with flow control: a window of
// unacknowledged frames no larger than the session's queue, queue_full frames sent again, periodic
// stats, a progress line, bye and a summary. Transport-neutral: the WebSocket lives behind
// StreamTransport (tools/src/client.cpp), so the logic is tested with a fake.
#pragma once

#include <chrono>
#include <cstdint>
#include <functional>
#include <iosfwd>
#include <optional>
#include <string>

#include "mapfuse/tools/protocol.h"

namespace mapfuse::tools {

/// One binary message ready to send; its sequence number is written by the sender.
struct OutgoingFrame {
  FrameType type = FrameType::kLaserScan;
  int64_t stamp_ns = 0;  ///< log time; paces --realtime
  std::string bytes;     ///< the whole encoded message (header seq is overwritten)
};

/// Yields the frames of a log in order; nullopt at the end. May throw InputError.
using FrameSource = std::function<std::optional<OutgoingFrame>()>;

/// A connected WebSocket session, before `hello`. Not thread safe: one caller thread.
class StreamTransport {
 public:
  virtual ~StreamTransport() = default;
  /// Queues a text message. Throws std::runtime_error if the connection is gone.
  virtual void SendText(const std::string& text) = 0;
  /// Queues a binary message. Throws std::runtime_error if the connection is gone.
  virtual void SendBinary(const std::string& bytes) = 0;
  /// The next text message from the server, waiting at most `timeout`; nullopt on timeout. Throws
  /// std::runtime_error (with the close code and reason) once the connection is closed and every
  /// message received before has been returned.
  virtual std::optional<std::string> Receive(std::chrono::milliseconds timeout) = 0;
  /// Closes the connection normally (1000) if it is still open; never throws.
  virtual void Close() = 0;
};

/// How to pace and supervise a replay.
struct ReplayOptions {
  bool realtime = false;        ///< sleep to the log's timestamps instead of sending as fast as acked
  int window_frames = 64;       ///< most unacknowledged frames in flight; capped at the hello's queue
  double stats_period_s = 1.0;  ///< how often {"op":"stats"} is sent
  double welcome_timeout_s = 10;
  double ack_timeout_s = 60;  ///< after the last frame, how long to wait for its outstanding acks
  double bye_timeout_s = 60;
  double queue_full_retry_s = 0.05;  ///< pause before sending a queue_full frame again (or sooner on an ack)
  bool progress = true;              ///< print a progress line on the log stream
  double progress_period_s = 0.5;
  bool progress_carriage_return = false;  ///< rewrite one line with '\r' (a terminal) instead of new lines
  size_t max_error_lines = 20;            ///< per-frame errors printed; the rest only counted
};

/// What happened, for the summary and the exit code.
struct ReplayResult {
  uint64_t frames = 0;  ///< distinct frames sent (resends not counted)
  uint64_t acked = 0;
  uint64_t errors = 0;      ///< frames answered with an error other than queue_full
  uint64_t resent = 0;      ///< queue_full resends
  uint64_t unanswered = 0;  ///< frames that got neither ack nor error
  int64_t final_version = -1;
  std::string session;  ///< welcome.session
  double elapsed_s = 0;
  bool failed = false;  ///< the connection failed, the hello was refused, or the log could not be read
  std::string failure;  ///< why, when failed

  /// True when every frame sent was answered (ack or error) and nothing failed.
  [[nodiscard]] bool ok() const { return !failed && unanswered == 0; }
};

/// Sends `hello_json`, waits for welcome, streams every frame of `source`, waits for the acks, sends bye
/// and waits for its answer. Progress and per-frame errors go to `log` (stderr in the CLI). Throws
/// InputError from the source; transport failures end up in the result. Call from one thread.
[[nodiscard]] ReplayResult RunReplay(StreamTransport& transport, const std::string& hello_json,
                                     FrameSource source, const ReplayOptions& options, std::ostream& log);

/// "frames 910, acked 910, errors 0, resent 0, final version 92, elapsed 4.1 s, 221.9 frames/s".
[[nodiscard]] std::string SummaryLine(const ReplayResult& result);

}  // namespace mapfuse::tools
