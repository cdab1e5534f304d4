#include "listener.h"

#include <boost/asio/dispatch.hpp>
#include <boost/asio/post.hpp>
#include <boost/asio/write.hpp>
#include <stdexcept>
#include <string>

#include "connection_limits.h"
#include "http_session.h"

namespace mapfuse::server {
namespace {

namespace asio = boost::asio;
using tcp = asio::ip::tcp;

// After an accept error such as EMFILE, wait a little instead of spinning on the same error.
constexpr auto kAcceptRetryDelay = std::chrono::milliseconds(100);
// A refused connection: its answer, then a short wait for the client to read it before the close
// (closing with its request unread would reset the connection and lose the answer).
constexpr auto kRefusalLinger = std::chrono::seconds(1);
constexpr int kMaxRefusalsLingering = 64;
constexpr auto kRefusalLogInterval = std::chrono::seconds(10);

// One refused connection that lingers: writes `answer`, half-closes, reads and drops what the client
// sends until it closes or kRefusalLinger passes. Holds no connection slot.
class Refusal : public std::enable_shared_from_this<Refusal> {
 public:
  Refusal(tcp::socket socket, std::string answer, std::shared_ptr<std::atomic<int>> lingering)
      : socket_(std::move(socket)),
        timer_(socket_.get_executor()),
        answer_(std::move(answer)),
        lingering_(std::move(lingering)) {
    ++*lingering_;
  }
  ~Refusal() { --*lingering_; }

  void Start() {
    timer_.expires_after(kRefusalLinger);
    timer_.async_wait([self = shared_from_this()](boost::system::error_code ec) {
      if (!ec) self->Close();
    });
    asio::async_write(socket_, asio::buffer(answer_),
                      [self = shared_from_this()](boost::system::error_code ec, size_t) {
                        if (ec) return self->Close();
                        boost::system::error_code ignored;
                        self->socket_.shutdown(tcp::socket::shutdown_send, ignored);
                        self->Drain();
                      });
  }

 private:
  void Drain() {
    socket_.async_read_some(asio::buffer(scratch_),
                            [self = shared_from_this()](boost::system::error_code ec, size_t) {
                              if (ec) return self->Close();
                              self->Drain();
                            });
  }
  void Close() {
    boost::system::error_code ignored;
    timer_.cancel();
    socket_.close(ignored);
  }

  tcp::socket socket_;
  asio::steady_timer timer_;
  std::string answer_;
  std::shared_ptr<std::atomic<int>> lingering_;
  char scratch_[4096];
};

std::string TooManyConnectionsAnswer(const std::string& server_header, const std::string& why) {
  const std::string body = R"({"error":{"code":"too_many_connections","message":")" + why + R"("}})";
  return "HTTP/1.1 503 Service Unavailable\r\nServer: " + server_header +
         "\r\nContent-Type: application/json\r\nRetry-After: 1\r\nConnection: close\r\nContent-Length: " +
         std::to_string(body.size()) + "\r\n\r\n" + body;
}

std::string Describe(const tcp::endpoint& endpoint) {
  const std::string address = endpoint.address().to_string();
  return (endpoint.address().is_v6() ? "[" + address + "]" : address) + ":" + std::to_string(endpoint.port());
}

}  // namespace

Listener::Listener(asio::io_context& ioc, const tcp::endpoint& endpoint, SharedState& state)
    : ioc_(ioc), strand_(asio::make_strand(ioc)), acceptor_(strand_), retry_timer_(strand_), state_(state) {
  boost::system::error_code ec;
  auto fail = [&](const char* what) {
    throw std::runtime_error(std::string("cannot ") + what + " " + Describe(endpoint) + ": " + ec.message());
  };
  acceptor_.open(endpoint.protocol(), ec);
  if (ec) fail("open a socket for");
  acceptor_.set_option(asio::socket_base::reuse_address(true), ec);
  if (ec) fail("set SO_REUSEADDR on");
  acceptor_.bind(endpoint, ec);
  if (ec) fail("bind");
  acceptor_.listen(asio::socket_base::max_listen_connections, ec);
  if (ec) fail("listen on");
  port_ = acceptor_.local_endpoint(ec).port();
  if (ec) fail("read the bound port of");
}

void Listener::Start() {
  asio::dispatch(strand_, [self = shared_from_this()] { self->Accept(); });
}

void Listener::Stop() {
  asio::post(strand_, [self = shared_from_this()] {
    self->stopped_ = true;
    boost::system::error_code ec;
    self->retry_timer_.cancel();
    self->acceptor_.close(ec);
  });
}

void Listener::Accept() {
  if (stopped_) return;
  // Each connection gets its own strand: its handlers never run concurrently.
  acceptor_.async_accept(asio::make_strand(ioc_),
                         [self = shared_from_this()](boost::system::error_code ec, tcp::socket socket) {
                           self->OnAccept(ec, std::move(socket));
                         });
}

void Listener::OnAccept(boost::system::error_code ec, tcp::socket socket) {
  if (ec == asio::error::operation_aborted || stopped_) return;  // Stop() closed the acceptor
  if (ec) {
    state_.logger.Log(LogLevel::kWarn, "accept failed: " + ec.message());
    retry_timer_.expires_after(kAcceptRetryDelay);
    retry_timer_.async_wait([self = shared_from_this()](boost::system::error_code wait_ec) {
      if (!wait_ec) self->Accept();
    });
    return;
  }
  boost::system::error_code peer_ec;
  const tcp::endpoint peer = socket.remote_endpoint(peer_ec);
  const std::string client = peer_ec ? std::string("-") : ClientKey(peer.address().to_string());
  SlotCounter::Refusal refusal{};
  Slot slot = state_.connection_slots->TryAcquire(client, &refusal);
  if (!slot) {
    Refuse(std::move(socket), client,
           refusal == SlotCounter::Refusal::kPerClient
               ? "this client address already has " +
                     std::to_string(state_.connection_slots->max_per_client()) +
                     " open connections (the per-address limit)"
               : "the server already has " + std::to_string(state_.connection_slots->max_total()) +
                     " open connections (the total limit)");
  } else {
    StartHttpSession(std::move(socket), std::move(slot), state_);
  }
  Accept();
}

void Listener::Refuse(tcp::socket socket, const std::string& client, const std::string& why) {
  ++refusals_unlogged_;
  const auto now = std::chrono::steady_clock::now();
  if (now - last_refusal_log_ >= kRefusalLogInterval) {
    state_.logger.Log(LogLevel::kWarn, "refused " + std::to_string(refusals_unlogged_) +
                                           " connection(s), the last from " + client + ": " + why);
    refusals_unlogged_ = 0;
    last_refusal_log_ = now;
  }
  // TLS clients cannot read a plain answer (and a handshake would cost more than the refusal is
  // worth); past the bound, lingering refusals would hold file descriptors of their own.
  if (state_.tls != nullptr || refusals_lingering_->load() >= kMaxRefusalsLingering) {
    boost::system::error_code ignored;
    socket.close(ignored);
    return;
  }
  std::make_shared<Refusal>(std::move(socket), TooManyConnectionsAnswer(state_.server_header, why),
                            refusals_lingering_)
      ->Start();
}

}  // namespace mapfuse::server
