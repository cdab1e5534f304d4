// Accepts connections and starts an HttpSession, on its own strand, for each, within the connection
// caps: a connection over a cap is answered 503 too_many_connections (plain HTTP) or closed (TLS) at
// once, so the slots stay with the clients that hold them and /healthz stays answerable for others.
#pragma once

#include <atomic>
#include <boost/asio/io_context.hpp>
#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/steady_timer.hpp>
#include <boost/asio/strand.hpp>
#include <chrono>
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
  // Answers a connection over a cap (or just closes it); `why` for the log and the answer.
  void Refuse(boost::asio::ip::tcp::socket socket, const std::string& client, const std::string& why);

  boost::asio::io_context& ioc_;
  boost::asio::strand<boost::asio::io_context::executor_type> strand_;
  boost::asio::ip::tcp::acceptor acceptor_;
  boost::asio::steady_timer retry_timer_;
  SharedState& state_;
  uint16_t port_ = 0;
  bool stopped_ = false;  // on strand_
  // Refused connections still lingering (answer written, waiting for the client to read it);
  // beyond a bound they are closed without an answer.
  std::shared_ptr<std::atomic<int>> refusals_lingering_ = std::make_shared<std::atomic<int>>(0);
  // Refusals are logged at most once per kRefusalLogInterval, with a count (on strand_).
  std::chrono::steady_clock::time_point last_refusal_log_{};
  uint64_t refusals_unlogged_ = 0;
};

}  // namespace mapfuse::server
