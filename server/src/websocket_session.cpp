// WebSocket session, after Boost.Beast's websocket chat-multi example: one strand per connection,
// one read loop, a write queue of shared messages with a bound (a client that stops reading is
// closed, never allowed to grow the server's memory), close codes from the protocol. The same class
// serves ws:// and wss://: it holds a websocket stream over one of the two transports.
#include "websocket_session.h"

#include <algorithm>
#include <boost/asio/dispatch.hpp>
#include <boost/asio/post.hpp>
#include <boost/asio/steady_timer.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>
#include <boost/beast/websocket.hpp>
#include <boost/beast/websocket/ssl.hpp>
#include <chrono>
#include <deque>
#include <optional>

namespace mapfuse::server {

namespace asio = boost::asio;
namespace beast = boost::beast;
namespace http = beast::http;
namespace websocket = beast::websocket;
using tcp = asio::ip::tcp;

namespace {
constexpr size_t kMaxQueuedMessages = 65536;
// On shutdown a session first commits what it holds; if that has not ended it by this share of the
// server's shutdown timeout, the server closes it with 1001 itself (the rest is for the handshake).
constexpr double kCloseGraceShare = 0.8;
// How long the closing handshake may take once the server has run out of patience.
constexpr auto kForcedCloseTimeout = std::chrono::seconds(1);

std::chrono::steady_clock::duration Seconds(double s) {
  return std::chrono::duration_cast<std::chrono::steady_clock::duration>(std::chrono::duration<double>(s));
}
}  // namespace

class WebSocketSession final : public api::StreamSink,
                               public Connection,
                               public std::enable_shared_from_this<WebSocketSession> {
 public:
  WebSocketSession(SharedState& state, std::string remote) : state_(state), remote_(std::move(remote)) {}

  ~WebSocketSession() override {
    if (registered_) state_.connections.Remove(this);
  }

  template <class Stream>
  void Start(Stream stream, Slot slot, const api::Request& upgrade,
             std::shared_ptr<api::StreamConnection> connection) {
    connection_ = std::move(connection);
    slot_ = std::move(slot);
    executor_.emplace(stream.get_executor());
    // Beast's websocket runs its own timeouts: none on the TCP layer under it.
    beast::get_lowest_layer(stream).expires_never();
    if constexpr (kIsTls<Stream>) {
      tls_ws_.emplace(std::move(stream));
    } else {
      plain_ws_.emplace(std::move(stream));
    }
    if (!state_.connections.Add(this, weak_from_this())) {
      connection_->OnClosed();
      return;
    }
    registered_ = true;
    // Rebuild the upgrade request for Beast's handshake from what the HTTP session parsed.
    http::request<http::empty_body> request;
    request.method(http::verb::get);
    request.target(upgrade.path);
    request.version(11);
    for (const auto& [name, value] : upgrade.headers) request.set(name, value);
    WithWs([&](auto& ws) {
      ws.set_option(websocket::stream_base::timeout::suggested(beast::role_type::server));
      ws.set_option(
          websocket::stream_base::decorator([server = state_.server_header](websocket::response_type& r) {
            r.set(http::field::server, server);
            r.set(http::field::sec_websocket_protocol, std::string(api::kStreamSubprotocol));
          }));
      ws.read_message_max(api::kMaxStreamMessageBytes);
      ws.async_accept(request, [self = shared_from_this()](beast::error_code ec) { self->OnAccept(ec); });
    });
  }

  // ---- api::StreamSink (any thread) ----
  void SendText(std::string text) override {
    auto message = std::make_shared<const std::string>(std::move(text));
    Post([self = shared_from_this(), message] { self->Queue(message); });
  }

  void Close(uint16_t code, std::string reason) override {
    Post([self = shared_from_this(), code, reason = std::move(reason)] {
      self->close_code_ = code;
      self->close_reason_ = reason;
      self->closing_ = true;
      if (!self->writing_) self->DoClose();
    });
  }

  // ---- Connection (shutdown) ----
  /// Going away: the session commits and acknowledges what it has, then closes with 1001. If that
  /// has not happened within kCloseGraceShare of the shutdown timeout (a commit waiting behind a
  /// merge), the server sends 1001 itself, dropping what was still queued.
  void Shutdown() override {
    Post([self = shared_from_this()] {
      if (self->connection_ && self->accepted_ && !self->finished_) {
        self->connection_->OnServerShutdown();
      } else {
        self->Close(1001, "server shutting down");
      }
      self->shutdown_timer_.emplace(*self->executor_);
      self->shutdown_timer_->expires_after(
          Seconds(self->state_.options.shutdown_timeout_s * kCloseGraceShare));
      self->shutdown_timer_->async_wait([self](beast::error_code ec) {
        if (!ec) self->ForceClose();
      });
    });
  }
  /// At the shutdown deadline: 1001 now if no close was sent yet, else drop the socket.
  void Close() override {
    Post([self = shared_from_this()] {
      if (self->close_sent_ || !self->accepted_ || self->finished_) return self->CloseSocket();
      self->ForceClose();
    });
  }

 private:
  // Runs `f` on the websocket stream, whichever transport it is on.
  template <class F>
  void WithWs(F&& f) {
    if (tls_ws_) {
      f(*tls_ws_);
    } else if (plain_ws_) {
      f(*plain_ws_);
    }
  }

  void CloseSocket() {
    WithWs([](auto& ws) {
      beast::error_code ignored;
      beast::get_lowest_layer(ws).socket().close(ignored);
    });
  }

  // Sends 1001 as soon as the write under way (if any) ends, with a short closing handshake; the
  // socket is closed if even that stalls.
  void ForceClose() {
    if (finished_) return;
    if (!accepted_ || close_sent_) return CloseSocket();
    state_.logger.Log(LogLevel::kInfo, remote_ + " stream closed by the server's shutdown (1001)");
    close_code_ = 1001;
    close_reason_ = "server shutting down";
    closing_ = true;
    queue_.erase(queue_.begin() + (writing_ ? 1 : 0), queue_.end());
    WithWs([](auto& ws) {
      websocket::stream_base::timeout timeout =
          websocket::stream_base::timeout::suggested(beast::role_type::server);
      timeout.handshake_timeout = kForcedCloseTimeout;
      ws.set_option(timeout);
    });
    if (!writing_) DoClose();
    if (!shutdown_timer_) shutdown_timer_.emplace(*executor_);
    shutdown_timer_->expires_after(2 * kForcedCloseTimeout);
    shutdown_timer_->async_wait([self = shared_from_this()](beast::error_code ec) {
      if (!ec) self->CloseSocket();
    });
  }
  template <class F>
  void Post(F&& f) {
    if (executor_) {
      asio::post(*executor_, std::forward<F>(f));
    } else {
      std::lock_guard lock(early_mutex_);  // before Start(): keep it for when the strand exists
      early_.push_back(std::forward<F>(f));
    }
  }

  void OnAccept(beast::error_code ec) {
    if (ec) {
      state_.logger.Log(LogLevel::kWarn, "websocket handshake with " + remote_ + " failed: " + ec.message());
      return Finish();
    }
    accepted_ = true;
    state_.logger.Log(LogLevel::kInfo, remote_ + " stream opened");
    std::deque<std::function<void()>> early;
    {
      std::lock_guard lock(early_mutex_);
      early.swap(early_);
    }
    for (auto& f : early) f();
    Read();
    if (!writing_ && !queue_.empty()) {
      Write();
    } else if (closing_ && !writing_) {
      DoClose();  // a Close() that came before the handshake completed
    }
  }

  void Read() {
    WithWs([&](auto& ws) {
      ws.async_read(buffer_, [self = shared_from_this()](beast::error_code ec, size_t) { self->OnRead(ec); });
    });
  }

  void OnRead(beast::error_code ec) {
    if (ec) {
      if (ec == websocket::error::message_too_big) {
        state_.logger.Log(LogLevel::kWarn, remote_ + " sent a message over the limit");
      } else if (ec != websocket::error::closed && ec != asio::error::operation_aborted) {
        state_.logger.Log(LogLevel::kDebug, remote_ + " stream read ended: " + ec.message());
      }
      return Finish();
    }
    if (finished_ || !connection_) return;  // a failed write ended the session meanwhile
    const auto data = buffer_.cdata();
    const std::string_view bytes(static_cast<const char*>(data.data()), data.size());
    bool text = true;
    WithWs([&](auto& ws) { text = ws.got_text(); });
    if (text) {
      connection_->OnText(bytes);
    } else {
      connection_->OnBinary(bytes);
    }
    buffer_.consume(buffer_.size());
    if (!finished_) Read();
  }

  void Queue(std::shared_ptr<const std::string> message) {
    if (finished_ || closing_) return;
    if (queue_.size() >= kMaxQueuedMessages) {
      // A client that sends but does not read: a close frame could not get past the stalled
      // write, so drop the connection. The message being written stays alive until its handler.
      state_.logger.Log(LogLevel::kWarn, remote_ + " does not read its stream; dropping it");
      closing_ = true;
      queue_.erase(queue_.begin() + (writing_ ? 1 : 0), queue_.end());
      CloseSocket();
      return;
    }
    queue_.push_back(std::move(message));
    if (accepted_ && !writing_) Write();
  }

  void Write() {
    writing_ = true;
    WithWs([&](auto& ws) {
      ws.text(true);
      ws.async_write(asio::buffer(*queue_.front()),
                     [self = shared_from_this()](beast::error_code ec, size_t) {
                       self->writing_ = false;
                       if (ec) return self->Finish();
                       self->queue_.pop_front();
                       if (!self->queue_.empty()) return self->Write();
                       if (self->closing_) self->DoClose();
                     });
    });
  }

  void DoClose() {
    if (!accepted_ || close_sent_) return;
    close_sent_ = true;
    websocket::close_reason reason(static_cast<websocket::close_code>(close_code_), close_reason_);
    WithWs([&](auto& ws) {
      ws.async_close(reason, [self = shared_from_this()](beast::error_code) { self->Finish(); });
    });
  }

  void Finish() {
    if (finished_) return;
    finished_ = true;
    // The connection holds this session as its sink: dropping it here breaks that cycle, so the
    // session is destroyed (and unregistered) once its last operation completes.
    if (auto connection = std::move(connection_)) connection->OnClosed();
    if (shutdown_timer_) shutdown_timer_->cancel();
    slot_ = {};
    state_.logger.Log(LogLevel::kInfo, remote_ + " stream closed");
  }

  SharedState& state_;
  const std::string remote_;
  std::optional<asio::any_io_executor> executor_;
  std::optional<websocket::stream<PlainStream>> plain_ws_;  // one of the two, from Start()
  std::optional<websocket::stream<TlsStream>> tls_ws_;
  Slot slot_;
  std::optional<asio::steady_timer> shutdown_timer_;
  std::shared_ptr<api::StreamConnection> connection_;
  beast::flat_buffer buffer_;
  std::deque<std::shared_ptr<const std::string>> queue_;
  std::mutex early_mutex_;
  std::deque<std::function<void()>> early_;
  bool registered_ = false, accepted_ = false, writing_ = false, closing_ = false, close_sent_ = false,
       finished_ = false;
  uint16_t close_code_ = 1000;
  std::string close_reason_;
};

std::shared_ptr<WebSocketSession> MakeWebSocketSession(SharedState& state, std::string remote) {
  return std::make_shared<WebSocketSession>(state, std::move(remote));
}

std::shared_ptr<api::StreamSink> AsSink(const std::shared_ptr<WebSocketSession>& session) { return session; }

void StartWebSocketSession(const std::shared_ptr<WebSocketSession>& session, PlainStream stream, Slot slot,
                           const api::Request& upgrade, std::shared_ptr<api::StreamConnection> connection) {
  session->Start(std::move(stream), std::move(slot), upgrade, std::move(connection));
}

void StartWebSocketSession(const std::shared_ptr<WebSocketSession>& session, TlsStream stream, Slot slot,
                           const api::Request& upgrade, std::shared_ptr<api::StreamConnection> connection) {
  session->Start(std::move(stream), std::move(slot), upgrade, std::move(connection));
}

}  // namespace mapfuse::server
