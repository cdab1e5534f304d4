#include "event_stream_session.h"

#include <boost/asio/post.hpp>
#include <boost/asio/steady_timer.hpp>
#include <boost/asio/write.hpp>
#include <chrono>
#include <deque>
#include <optional>

namespace mapfuse::server {

namespace asio = boost::asio;
namespace beast = boost::beast;
using tcp = asio::ip::tcp;

namespace {
constexpr size_t kMaxQueuedEvents = 4096;
constexpr size_t kMaxQueuedBytes = 8u << 20;
constexpr int kSendBufferBytes = 64 << 10;  // SO_SNDBUF of a watcher's socket
// Tells EventSource how soon to reconnect after the stream ends.
constexpr char kRetry[] = "retry: 1000\n\n";
constexpr auto kEofProbeDelay = std::chrono::milliseconds(500);
}  // namespace

class EventStreamSession final : public api::EventSink,
                                 public Connection,
                                 public std::enable_shared_from_this<EventStreamSession> {
 public:
  EventStreamSession(SharedState& state, std::string remote, asio::any_io_executor executor)
      : state_(state),
        remote_(std::move(remote)),
        executor_(std::move(executor)),
        heartbeat_(executor_),
        probe_(executor_),
        write_deadline_(executor_) {}

  ~EventStreamSession() override {
    if (registered_) state_.connections.Remove(this);
  }

  // On the strand.
  template <class Stream>
  void Start(Stream stream, Slot connection_slot, Slot watcher_slot,
             std::unique_ptr<api::EventSubscription> subscription) {
    if constexpr (kIsTls<Stream>) {
      tls_.emplace(std::move(stream));
    } else {
      plain_.emplace(std::move(stream));
    }
    started_ = true;
    connection_slot_ = std::move(connection_slot);
    watcher_slot_ = std::move(watcher_slot);
    Lowest().expires_never();
    // A small kernel send buffer: events are small, the session's own queue is bounded, and a
    // watcher that stops reading then stalls a write (and is dropped) after tens of KiB instead of
    // the megabytes Linux would otherwise buffer per socket.
    {
      boost::system::error_code ignored;
      Lowest().socket().set_option(asio::socket_base::send_buffer_size(kSendBufferBytes), ignored);
    }
    subscription_ = std::move(subscription);
    if (!state_.connections.Add(this, weak_from_this())) return Finish();
    registered_ = true;
    // The header and the retry hint go first: the events the feed handed over before Start() were
    // posted to this strand and are queued after them.
    Queue(std::make_shared<const std::string>(
        "HTTP/1.1 200 OK\r\nServer: " + state_.server_header +
        "\r\nContent-Type: text/event-stream\r\nCache-Control: no-cache\r\n"
        "X-Accel-Buffering: no\r\nConnection: close\r\n\r\n" +
        kRetry));
    Read();
    ArmHeartbeat();
  }

  // ---- api::EventSink (any thread, never blocks) ----
  void SendEvent(std::shared_ptr<const std::string> text) override {
    asio::post(executor_, [self = shared_from_this(), text = std::move(text)]() mutable {
      self->Queue(std::move(text));
    });
  }
  void End() override {
    asio::post(executor_, [self = shared_from_this()] {
      self->ending_ = true;
      if (!self->writing_) self->Finish();
    });
  }

  // ---- Connection (shutdown): nothing to finish, a watcher reconnects to the next server ----
  void Shutdown() override {
    asio::post(executor_, [self = shared_from_this()] { self->Finish(); });
  }
  void Close() override {
    asio::post(executor_, [self = shared_from_this()] { self->Finish(); });
  }

 private:
  // The TCP layer, where the timeouts and the socket are.
  beast::tcp_stream& Lowest() { return tls_ ? beast::get_lowest_layer(*tls_) : *plain_; }

  void Queue(std::shared_ptr<const std::string> text) {
    if (finished_ || !started_) return;
    if (queue_.size() >= kMaxQueuedEvents || queued_bytes_ + text->size() > kMaxQueuedBytes) {
      state_.logger.Log(LogLevel::kWarn, "event stream to " + remote_ + " fell behind; closing it");
      return Finish();
    }
    queued_bytes_ += text->size();
    queue_.push_back(std::move(text));
    if (!writing_) WriteNext();
  }

  // Each write has a deadline: a watcher that stops reading fills the socket buffers, then its
  // write stalls and it is dropped (it reconnects with Last-Event-ID once it reads again).
  // The deadline is a timer of its own, not the stream's expiry: that expiry also applies to the
  // read that is always pending, which then timed out 30 s after a write and cut every feed.
  void WriteNext() {
    writing_ = true;
    write_deadline_.expires_after(std::chrono::duration_cast<std::chrono::steady_clock::duration>(
        std::chrono::duration<double>(state_.options.event_write_timeout_s)));
    write_deadline_.async_wait([self = shared_from_this()](boost::system::error_code ec) {
      if (ec || self->finished_ || !self->writing_) return;
      self->state_.logger.Log(LogLevel::kWarn, "event stream to " + self->remote_ + " does not read; closing it");
      self->Finish();
    });
    auto done = [self = shared_from_this()](boost::system::error_code ec, size_t) { self->OnWrite(ec); };
    if (tls_) {
      asio::async_write(*tls_, asio::buffer(*queue_.front()), std::move(done));
    } else {
      asio::async_write(*plain_, asio::buffer(*queue_.front()), std::move(done));
    }
  }

  void OnWrite(boost::system::error_code ec) {
    writing_ = false;
    write_deadline_.cancel();
    if (ec) return Finish();
    queued_bytes_ -= queue_.front()->size();
    queue_.pop_front();
    if (!queue_.empty()) return WriteNext();
    if (ending_) Finish();
  }

  // The client sends nothing; a read tells when it has gone.
  void Read() {
    auto done = [self = shared_from_this()](boost::system::error_code ec, size_t) {
      // A client that half-closes after its request (shutdown(SHUT_WR)) still reads: stop reading,
      // keep writing; a gone client fails a write soon (ProbeAfterEof). Over TLS a half-close is a
      // close_notify (ssl::error::stream_truncated without one).
      if (ec == asio::error::eof || ec == asio::ssl::error::stream_truncated) return self->ProbeAfterEof();
      if (ec) return self->Finish();
      self->Read();
    };
    if (tls_) {
      tls_->async_read_some(asio::buffer(read_buffer_), std::move(done));
    } else {
      plain_->async_read_some(asio::buffer(read_buffer_), std::move(done));
    }
  }

  // The client's end has closed: half-closed (it still reads) or gone. Two heartbeats a moment
  // apart tell them apart: to a closed socket the first draws a reset, so the second fails, and the
  // watcher's slots are freed now rather than after the next heartbeat interval.
  void ProbeAfterEof() {
    if (finished_) return;
    QueueHeartbeat();
    probe_.expires_after(kEofProbeDelay);
    probe_.async_wait([self = shared_from_this()](boost::system::error_code ec) {
      if (!ec && !self->finished_) self->QueueHeartbeat();
    });
  }

  void QueueHeartbeat() {
    if (queue_.empty()) Queue(heartbeat_text_);
  }

  void ArmHeartbeat() {
    heartbeat_.expires_after(std::chrono::duration_cast<std::chrono::steady_clock::duration>(
        std::chrono::duration<double>(api::kEventHeartbeatS)));
    heartbeat_.async_wait([self = shared_from_this()](boost::system::error_code ec) {
      if (ec || self->finished_) return;
      self->QueueHeartbeat();
      self->ArmHeartbeat();
    });
  }

  void Finish() {
    if (finished_) return;
    finished_ = true;
    subscription_.reset();  // no more events
    heartbeat_.cancel();
    probe_.cancel();
    write_deadline_.cancel();
    if (started_) {
      boost::system::error_code ignored;
      Lowest().socket().shutdown(tcp::socket::shutdown_both, ignored);
      Lowest().socket().close(ignored);
    }
    // The slots are freed now, not when the last pending handler lets go of the session.
    connection_slot_ = {};
    watcher_slot_ = {};
  }

  SharedState& state_;
  const std::string remote_;
  const asio::any_io_executor executor_;
  std::optional<PlainStream> plain_;  // one of the two, from Start()
  std::optional<TlsStream> tls_;
  bool started_ = false;
  Slot connection_slot_;
  Slot watcher_slot_;
  std::unique_ptr<api::EventSubscription> subscription_;
  asio::steady_timer heartbeat_;
  asio::steady_timer probe_;  // ProbeAfterEof()
  asio::steady_timer write_deadline_;  // WriteNext()
  const std::shared_ptr<const std::string> heartbeat_text_ =
      std::make_shared<const std::string>(": heartbeat\n\n");
  std::deque<std::shared_ptr<const std::string>> queue_;
  size_t queued_bytes_ = 0;
  char read_buffer_[512];
  bool writing_ = false;
  bool ending_ = false;
  bool finished_ = false;
  bool registered_ = false;
};

std::shared_ptr<EventStreamSession> MakeEventStreamSession(SharedState& state, std::string remote,
                                                           asio::any_io_executor executor) {
  return std::make_shared<EventStreamSession>(state, std::move(remote), std::move(executor));
}

std::shared_ptr<api::EventSink> AsEventSink(const std::shared_ptr<EventStreamSession>& session) {
  return session;
}

void StartEventStreamSession(const std::shared_ptr<EventStreamSession>& session, PlainStream stream,
                             Slot connection_slot, Slot watcher_slot,
                             std::unique_ptr<api::EventSubscription> subscription) {
  session->Start(std::move(stream), std::move(connection_slot), std::move(watcher_slot),
                 std::move(subscription));
}

void StartEventStreamSession(const std::shared_ptr<EventStreamSession>& session, TlsStream stream,
                             Slot connection_slot, Slot watcher_slot,
                             std::unique_ptr<api::EventSubscription> subscription) {
  session->Start(std::move(stream), std::move(connection_slot), std::move(watcher_slot),
                 std::move(subscription));
}

}  // namespace mapfuse::server
