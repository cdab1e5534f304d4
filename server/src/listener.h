// Accepts connections and starts an HttpSession, on its own strand, for each.
#pragma once

#include <boost/asio/io_context.hpp>
#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/steady_timer.hpp>
#include <boost/asio/strand.hpp>
#include <cstdint>
#include <memory>

#include "shared_state.h"

namespace mapfuse::server {

class Listener : public std::enable_shared_from_this<Listener> {
 public:
  /// Opens, binds and listens on `endpoint`. Throws std::runtime_error naming the address.
  Listener(boost::asio::io_context& ioc, const boost::asio::ip::tcp::endpoint& endpoint, SharedState& state);

  /// Starts accepting. Thread safe.
  void Start();
  /// Closes the acceptor: no new connections. Thread safe.
  void Stop();
  /// The bound port. Thread safe.
  [[nodiscard]] uint16_t port() const { return port_; }

 private:
  void Accept();
  void OnAccept(boost::system::error_code ec, boost::asio::ip::tcp::socket socket);

  boost::asio::io_context& ioc_;
  boost::asio::strand<boost::asio::io_context::executor_type> strand_;
  boost::asio::ip::tcp::acceptor acceptor_;
  boost::asio::steady_timer retry_timer_;
  SharedState& state_;
  uint16_t port_ = 0;
  bool stopped_ = false;  // on strand_
};

}  // namespace mapfuse::server
