#include "listener.h"

#include <boost/asio/dispatch.hpp>
#include <boost/asio/post.hpp>
#include <stdexcept>
#include <string>

#include "http_session.h"

namespace mapfuse::server {
namespace {

namespace asio = boost::asio;
using tcp = asio::ip::tcp;

// After an accept error such as EMFILE, wait a little instead of spinning on the same error.
constexpr auto kAcceptRetryDelay = std::chrono::milliseconds(100);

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
  StartHttpSession(std::move(socket), state_);
  Accept();
}

}  // namespace mapfuse::server
