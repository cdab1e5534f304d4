// Beast HTTP and WebSocket client. Every network operation runs on one I/O thread per connection; the
// caller waits on futures (with the stream's own timeouts), so no socket is touched by two threads.
#include "client.h"

#include <boost/asio/connect.hpp>
#include <boost/asio/io_context.hpp>
#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/post.hpp>
#include <boost/asio/use_future.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>
#include <boost/beast/websocket.hpp>
#include <chrono>
#include <condition_variable>
#include <deque>
#include <future>
#include <limits>
#include <mutex>
#include <optional>
#include <thread>

namespace mapfuse::tools {
namespace {

namespace beast = boost::beast;
namespace http = beast::http;
namespace websocket = beast::websocket;
namespace net = boost::asio;
using tcp = net::ip::tcp;

constexpr const char kSubprotocol[] = "mapfuse.v1";
constexpr const char kUserAgent[] = "mapfuse-cli/0.1";
constexpr size_t kMaxMessageBytes = 64u << 20;

std::chrono::steady_clock::duration Seconds(double s) {
  return std::chrono::duration_cast<std::chrono::steady_clock::duration>(std::chrono::duration<double>(s));
}

std::string HostHeader(const ServerAddress& server) {
  const bool ipv6 = server.host.find(':') != std::string::npos;
  return (ipv6 ? "[" + server.host + "]" : server.host) + ":" + server.port;
}

// An io_context running on its own thread until destroyed.
class IoThread {
 public:
  IoThread() : guard_(net::make_work_guard(ioc_)), thread_([this] { ioc_.run(); }) {}
  ~IoThread() { Stop(); }
  IoThread(const IoThread&) = delete;
  IoThread& operator=(const IoThread&) = delete;

  net::io_context& ioc() { return ioc_; }
  void Stop() {
    guard_.reset();
    ioc_.stop();
    if (thread_.joinable()) thread_.join();
  }

 private:
  net::io_context ioc_;
  net::executor_work_guard<net::io_context::executor_type> guard_;
  std::thread thread_;
};

template <class T>
T Wait(std::future<T> future, const std::string& what) {
  try {
    return future.get();
  } catch (const boost::system::system_error& e) {
    const bool timeout = e.code() == beast::error::timeout;
    throw ConnectError(what + ": " + (timeout ? std::string("timed out") : e.code().message()));
  }
}

tcp::resolver::results_type Resolve(IoThread& io, const ServerAddress& server) {
  tcp::resolver resolver(io.ioc());
  return Wait(resolver.async_resolve(server.host, server.port, net::use_future),
              "cannot resolve " + server.host + ":" + server.port);
}

// A stream transport: the I/O thread reads continuously into inbox_ and drains outbox_ in order.
class WebSocketTransport final : public StreamTransport {
 public:
  WebSocketTransport() : ws_(io_.ioc()) {}
  ~WebSocketTransport() override { Close(); }

  void Connect(const ServerAddress& server, const std::string& target, double timeout_s) {
    const auto endpoints = Resolve(io_, server);
    auto& socket = beast::get_lowest_layer(ws_);
    socket.expires_after(Seconds(timeout_s));
    Wait(socket.async_connect(endpoints, net::use_future), "cannot connect to " + HostHeader(server));
    ws_.set_option(websocket::stream_base::decorator([token = server.token](websocket::request_type& request) {
      request.set(http::field::sec_websocket_protocol, kSubprotocol);
      request.set(http::field::user_agent, kUserAgent);
      if (!token.empty()) request.set(http::field::authorization, "Bearer " + token);
    }));
    websocket::response_type response;
    try {
      ws_.async_handshake(response, HostHeader(server), target, net::use_future).get();
    } catch (const boost::system::system_error& e) {
      if (response.result_int() != 0 && response.result() != http::status::switching_protocols) {
        throw ConnectError("the server refused the stream: HTTP " + std::to_string(response.result_int()),
                           static_cast<int>(response.result_int()), response.body());
      }
      throw ConnectError("WebSocket handshake with " + HostHeader(server) + target + " failed: " +
                         (e.code() == beast::error::timeout ? std::string("timed out") : e.code().message()));
    }
    const auto protocol = response[http::field::sec_websocket_protocol];
    if (protocol != beast::string_view(kSubprotocol)) {
      throw ConnectError("the server did not agree to the " + std::string(kSubprotocol) +
                         " subprotocol (it answered '" + std::string(protocol) + "')");
    }
    // From here on the WebSocket's own timeouts apply; tcp_stream's would close idle sessions.
    socket.expires_never();
    websocket::stream_base::timeout timeouts =
        websocket::stream_base::timeout::suggested(beast::role_type::client);
    timeouts.idle_timeout = websocket::stream_base::none();
    ws_.set_option(timeouts);
    ws_.read_message_max(kMaxMessageBytes);
    ws_.auto_fragment(false);
    open_ = true;
    net::post(io_.ioc(), [this] { Read(); });
  }

  void SendText(const std::string& text) override { Send(text, /*binary=*/false); }
  void SendBinary(const std::string& bytes) override { Send(bytes, /*binary=*/true); }

  std::optional<std::string> Receive(std::chrono::milliseconds timeout) override {
    std::unique_lock lock(mutex_);
    cv_.wait_for(lock, timeout, [this] { return !inbox_.empty() || closed_; });
    if (!inbox_.empty()) {
      std::string text = std::move(inbox_.front());
      inbox_.pop_front();
      return text;
    }
    if (closed_) throw std::runtime_error(close_reason_);
    return std::nullopt;
  }

  void Close() override {
    if (!open_) {
      io_.Stop();
      return;
    }
    open_ = false;
    std::promise<void> done;
    std::future<void> finished = done.get_future();
    net::post(io_.ioc(), [this, &done] {
      if (!ws_.is_open() || closing_) {
        done.set_value();
        return;
      }
      closing_ = true;
      ws_.async_close(websocket::close_code::normal, [&done](beast::error_code) { done.set_value(); });
    });
    finished.wait_for(std::chrono::seconds(3));
    // Whatever is left (a read waiting for the server's close) is cancelled with the thread.
    net::post(io_.ioc(), [this] {
      beast::error_code ignored;
      beast::get_lowest_layer(ws_).socket().close(ignored);
    });
    finished.wait_for(std::chrono::seconds(1));
    io_.Stop();
  }

 private:
  struct Outgoing {
    std::shared_ptr<const std::string> bytes;
    bool binary;
  };

  void Send(const std::string& bytes, bool binary) {
    {
      std::lock_guard lock(mutex_);
      if (closed_) throw std::runtime_error(close_reason_);
    }
    auto message = std::make_shared<const std::string>(bytes);
    net::post(io_.ioc(), [this, message, binary] {
      outbox_.push_back({message, binary});
      if (outbox_.size() == 1) Write();
    });
  }

  // On the I/O thread.
  void Write() {
    if (outbox_.empty() || closing_) return;
    const Outgoing& next = outbox_.front();
    ws_.binary(next.binary);
    ws_.async_write(net::buffer(*next.bytes), [this](beast::error_code ec, size_t) {
      if (ec) {
        MarkClosed("sending failed: " + ec.message());
        outbox_.clear();
        return;
      }
      outbox_.pop_front();
      Write();
    });
  }

  // On the I/O thread.
  void Read() {
    ws_.async_read(buffer_, [this](beast::error_code ec, size_t) {
      if (ec) {
        if (ec == websocket::error::closed) {
          const websocket::close_reason& reason = ws_.reason();
          MarkClosed("the server closed the stream (" + std::to_string(reason.code) +
                     (reason.reason.empty() ? std::string() : " " + std::string(reason.reason.c_str())) +
                     ")");
        } else {
          MarkClosed("the stream broke: " + ec.message());
        }
        return;
      }
      if (ws_.got_text()) {
        std::string text = beast::buffers_to_string(buffer_.data());
        std::lock_guard lock(mutex_);
        inbox_.push_back(std::move(text));
        cv_.notify_all();
      }
      buffer_.consume(buffer_.size());
      Read();
    });
  }

  void MarkClosed(std::string reason) {
    std::lock_guard lock(mutex_);
    if (!closed_) close_reason_ = std::move(reason);
    closed_ = true;
    cv_.notify_all();
  }

  IoThread io_;
  websocket::stream<beast::tcp_stream> ws_;
  beast::flat_buffer buffer_;    // I/O thread only
  std::deque<Outgoing> outbox_;  // I/O thread only
  bool closing_ = false;         // I/O thread only
  bool open_ = false;            // caller thread only

  std::mutex mutex_;
  std::condition_variable cv_;
  std::deque<std::string> inbox_;  // guarded by mutex_
  bool closed_ = false;            // guarded by mutex_
  std::string close_reason_;       // guarded by mutex_
};

}  // namespace

HttpAnswer HttpRequest(const ServerAddress& server, std::string_view method, const std::string& target,
                       const std::string& body, std::string_view content_type, double timeout_s) {
  IoThread io;
  const auto endpoints = Resolve(io, server);
  beast::tcp_stream stream(io.ioc());
  stream.expires_after(Seconds(timeout_s));
  Wait(stream.async_connect(endpoints, net::use_future), "cannot connect to " + HostHeader(server));

  http::request<http::string_body> request;
  request.method_string(beast::string_view(method.data(), method.size()));
  request.target(server.base_path + target);
  request.version(11);
  request.set(http::field::host, HostHeader(server));
  request.set(http::field::user_agent, kUserAgent);
  request.set(http::field::connection, "close");
  if (!server.token.empty()) request.set(http::field::authorization, "Bearer " + server.token);
  if (!body.empty() || method == "POST" || method == "PUT" || method == "PATCH") {
    request.set(http::field::content_type, beast::string_view(content_type.data(), content_type.size()));
    request.body() = body;
  }
  request.prepare_payload();
  Wait(http::async_write(stream, request, net::use_future), "sending " + std::string(method) + " " + target);

  beast::flat_buffer buffer;
  http::response_parser<http::string_body> parser;
  parser.body_limit(std::numeric_limits<std::uint64_t>::max());
  Wait(http::async_read(stream, buffer, parser, net::use_future),
       "reading the answer to " + std::string(method) + " " + target);
  http::response<http::string_body> response = parser.release();

  HttpAnswer answer;
  answer.status = static_cast<int>(response.result_int());
  for (const auto& field : response) {
    std::string name(field.name_string());
    for (char& c : name) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
    answer.headers[name] = std::string(field.value());
  }
  answer.body = std::move(response.body());
  beast::error_code ignored;
  stream.socket().shutdown(tcp::socket::shutdown_both, ignored);
  return answer;
}

std::unique_ptr<StreamTransport> ConnectStream(const ServerAddress& server, const std::string& target,
                                               double connect_timeout_s) {
  auto transport = std::make_unique<WebSocketTransport>();
  transport->Connect(server, server.base_path + target, connect_timeout_s);
  return transport;
}

}  // namespace mapfuse::tools
