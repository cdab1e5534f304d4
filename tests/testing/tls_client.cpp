#include "testing/tls_client.h"

#include <boost/asio/connect.hpp>
#include <boost/asio/io_context.hpp>
#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/ssl.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>
#include <boost/beast/ssl.hpp>
#include <boost/beast/websocket.hpp>
#include <boost/beast/websocket/ssl.hpp>
#include <chrono>
#include <stdexcept>

namespace mapfuse::testing {
namespace {

namespace asio = boost::asio;
namespace beast = boost::beast;
namespace http = beast::http;
namespace ssl = asio::ssl;
namespace websocket = beast::websocket;
using tcp = asio::ip::tcp;

[[noreturn]] void Fail(const std::string& what) { throw std::runtime_error("TlsClient: " + what); }

std::chrono::steady_clock::duration Seconds(double s) {
  return std::chrono::duration_cast<std::chrono::steady_clock::duration>(std::chrono::duration<double>(s));
}

// The TCP connection (bound to the source address if asked), then optionally TLS.
struct Transport {
  Transport(uint16_t port, const TlsClientOptions& o)
      : options(o), context(ssl::context::tls_client), stream(ioc, context) {
    if (!options.ca_file.empty()) {
      context.load_verify_file(options.ca_file);
      context.set_verify_mode(ssl::verify_peer);
      stream.set_verify_callback(ssl::host_name_verification(options.server_name));
    } else {
      context.set_verify_mode(ssl::verify_none);
    }
    tcp::socket& socket = beast::get_lowest_layer(stream).socket();
    socket.open(tcp::v4());
    if (!options.source_address.empty()) {
      socket.bind(tcp::endpoint(asio::ip::make_address_v4(options.source_address), 0));
    }
    Await(
        [&](auto done) {
          beast::get_lowest_layer(stream).async_connect(
              tcp::endpoint(asio::ip::make_address_v4("127.0.0.1"), port), done);
        },
        "connect");
    if (options.tls) {
      if (!SSL_set_tlsext_host_name(stream.native_handle(), options.server_name.c_str())) Fail("SNI");
      Await([&](auto done) { stream.async_handshake(ssl::stream_base::client, done); }, "TLS handshake");
    }
  }

  // Starts one operation through `start(handler)` and runs the io_context until it completes or
  // the timeout passes (then the socket is closed and this throws).
  template <class Start>
  size_t Await(Start&& start, const char* what, beast::error_code* error = nullptr) {
    bool done = false;
    beast::error_code ec;
    size_t bytes = 0;
    start([&](beast::error_code e, auto&&... rest) {
      ec = e;
      done = true;
      if constexpr (sizeof...(rest) == 1) bytes = static_cast<size_t>((rest, ...));
    });
    ioc.restart();
    ioc.run_for(Seconds(options.timeout_s));
    if (!done) {
      beast::error_code ignored;
      beast::get_lowest_layer(stream).socket().close(ignored);
      ioc.restart();
      ioc.run();
      Fail(std::string("timed out: ") + what);
    }
    if (error) {
      *error = ec;
    } else if (ec) {
      Fail(std::string(what) + ": " + ec.message());
    }
    return bytes;
  }

  template <class Buffers>
  void Write(const Buffers& buffers) {
    if (options.tls) {
      Await([&](auto done) { asio::async_write(stream, buffers, done); }, "write");
    } else {
      Await([&](auto done) { asio::async_write(beast::get_lowest_layer(stream), buffers, done); }, "write");
    }
  }

  // Appends what arrives to `into`; false on close.
  bool ReadSome(std::string& into) {
    char chunk[16384];
    beast::error_code ec;
    size_t n = 0;
    if (options.tls) {
      n = Await([&](auto done) { stream.async_read_some(asio::buffer(chunk), done); }, "read", &ec);
    } else {
      n = Await(
          [&](auto done) { beast::get_lowest_layer(stream).async_read_some(asio::buffer(chunk), done); },
          "read", &ec);
    }
    into.append(chunk, n);
    if (ec == asio::error::eof || ec == ssl::error::stream_truncated || ec == asio::error::connection_reset) {
      return n > 0;
    }
    if (ec) Fail(std::string("read: ") + ec.message());
    return true;
  }

  TlsClientOptions options;
  asio::io_context ioc;
  ssl::context context;
  beast::ssl_stream<beast::tcp_stream> stream;
};

HttpResponse ParseResponse(std::string& buffer, Transport& t) {
  size_t end;
  while ((end = buffer.find("\r\n\r\n")) == std::string::npos) {
    if (!t.ReadSome(buffer)) Fail("closed before a response header: '" + buffer.substr(0, 200) + "'");
  }
  HttpResponse response;
  const std::string head = buffer.substr(0, end);
  buffer.erase(0, end + 4);
  if (head.size() < 12 || head.compare(0, 5, "HTTP/") != 0) Fail("bad status line: " + head.substr(0, 80));
  response.status = std::stoi(head.substr(9, 3));
  size_t at = head.find("\r\n");
  while (at != std::string::npos) {
    const size_t next = head.find("\r\n", at + 2);
    const std::string line =
        head.substr(at + 2, next == std::string::npos ? std::string::npos : next - at - 2);
    const size_t colon = line.find(':');
    if (colon != std::string::npos) {
      std::string name = line.substr(0, colon);
      for (char& c : name) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
      size_t v = colon + 1;
      while (v < line.size() && line[v] == ' ') ++v;
      response.headers[name] = line.substr(v);
    }
    at = next;
  }
  const std::string length = response.Header("content-length");
  if (!length.empty()) {
    const size_t n = std::stoul(length);
    while (buffer.size() < n) {
      if (!t.ReadSome(buffer)) Fail("closed inside a response body");
    }
    response.body = buffer.substr(0, n);
    buffer.erase(0, n);
  } else if (response.Header("content-type") != "text/event-stream") {
    while (t.ReadSome(buffer)) {
    }
    response.body = std::move(buffer);
    buffer.clear();
  }
  return response;
}

}  // namespace

struct TlsHttpClient::Impl {
  Impl(uint16_t port, const TlsClientOptions& options) : transport(port, options), port(port) {}
  Transport transport;
  uint16_t port;
  std::string buffer;
};

TlsHttpClient::TlsHttpClient(uint16_t port, TlsClientOptions options)
    : impl_(std::make_unique<Impl>(port, options)) {}

TlsHttpClient::~TlsHttpClient() = default;

HttpResponse TlsHttpClient::Request(std::string_view method, std::string_view target, std::string_view body,
                                    std::string_view content_type, const HttpHeaders& headers) {
  std::string request = std::string(method) + " " + std::string(target) +
                        " HTTP/1.1\r\nHost: 127.0.0.1:" + std::to_string(impl_->port) + "\r\n";
  if (!content_type.empty()) request += "Content-Type: " + std::string(content_type) + "\r\n";
  if (!body.empty() || method == "POST" || method == "PUT" || method == "PATCH") {
    request += "Content-Length: " + std::to_string(body.size()) + "\r\n";
  }
  for (const auto& [name, value] : headers) request += name + ": " + value + "\r\n";
  request += "\r\n";
  request += body;
  SendRaw(request);
  return ReadResponse();
}

void TlsHttpClient::SendRaw(std::string_view bytes) {
  impl_->transport.Write(asio::buffer(bytes.data(), bytes.size()));
}

HttpResponse TlsHttpClient::ReadResponse() { return ParseResponse(impl_->buffer, impl_->transport); }

bool TlsHttpClient::WaitForClose() {
  try {
    while (impl_->transport.ReadSome(impl_->buffer)) impl_->buffer.clear();
    return true;
  } catch (const std::runtime_error& e) {
    if (std::string(e.what()).find("timed out") != std::string::npos) return false;
    return true;  // reset or another failure: the connection is gone
  }
}

int TlsHttpClient::OpenEventStream(std::string_view target) {
  SendRaw(std::string("GET ") + std::string(target) + " HTTP/1.1\r\nHost: 127.0.0.1:" +
          std::to_string(impl_->port) + "\r\nAccept: text/event-stream\r\n\r\n");
  return ReadResponse().status;
}

std::optional<std::string> TlsHttpClient::NextEventBlock() {
  for (;;) {
    const size_t end = impl_->buffer.find("\n\n");
    if (end != std::string::npos) {
      std::string block = impl_->buffer.substr(0, end);
      impl_->buffer.erase(0, end + 2);
      return block;
    }
    if (!impl_->transport.ReadSome(impl_->buffer)) return std::nullopt;
  }
}

struct TlsWsClient::Impl {
  Impl(uint16_t port, const TlsClientOptions& options)
      : transport(port, options), ws(std::move(transport.stream)) {}
  Transport transport;  // its stream is moved into ws; its io_context and context stay here
  websocket::stream<beast::ssl_stream<beast::tcp_stream>> ws;
  beast::flat_buffer buffer;
  uint16_t close_code = 0;

  template <class Start>
  void Await(Start&& start, const char* what, beast::error_code* error = nullptr) {
    bool done = false;
    beast::error_code ec;
    start([&](beast::error_code e, auto&&...) {
      ec = e;
      done = true;
    });
    transport.ioc.restart();
    transport.ioc.run_for(Seconds(transport.options.timeout_s));
    if (!done) {
      beast::error_code ignored;
      beast::get_lowest_layer(ws).socket().close(ignored);
      transport.ioc.restart();
      transport.ioc.run();
      Fail(std::string("timed out: ") + what);
    }
    if (error) {
      *error = ec;
    } else if (ec) {
      Fail(std::string(what) + ": " + ec.message());
    }
  }
};

TlsWsClient::TlsWsClient(uint16_t port, const std::string& target, TlsClientOptions options,
                         const std::string& subprotocol)
    : impl_(std::make_unique<Impl>(port, options)) {
  impl_->ws.set_option(websocket::stream_base::decorator([subprotocol](websocket::request_type& r) {
    if (!subprotocol.empty()) r.set(http::field::sec_websocket_protocol, subprotocol);
  }));
  impl_->ws.read_message_max(64ull << 20);
  websocket::response_type response;
  beast::error_code ec;
  impl_->Await(
      [&](auto done) {
        impl_->ws.async_handshake(response, "127.0.0.1:" + std::to_string(port), target, done);
      },
      "websocket handshake", &ec);
  if (ec) Fail("upgrade refused: HTTP " + std::to_string(response.result_int()) + " " + response.body());
}

TlsWsClient::~TlsWsClient() = default;

void TlsWsClient::SendText(std::string_view text) {
  impl_->ws.text(true);
  impl_->Await([&](auto done) { impl_->ws.async_write(asio::buffer(text.data(), text.size()), done); },
               "send");
}

void TlsWsClient::SendBinary(std::string_view bytes) {
  impl_->ws.binary(true);
  impl_->Await([&](auto done) { impl_->ws.async_write(asio::buffer(bytes.data(), bytes.size()), done); },
               "send");
}

std::optional<std::pair<bool, std::string>> TlsWsClient::Receive() {
  impl_->buffer.clear();
  beast::error_code ec;
  impl_->Await([&](auto done) { impl_->ws.async_read(impl_->buffer, done); }, "receive", &ec);
  if (ec == websocket::error::closed) {
    impl_->close_code = static_cast<uint16_t>(impl_->ws.reason().code);
    return std::nullopt;
  }
  if (ec) {
    impl_->close_code = 1006;
    return std::nullopt;
  }
  return std::make_pair(impl_->ws.got_text(), beast::buffers_to_string(impl_->buffer.data()));
}

uint16_t TlsWsClient::close_code() const { return impl_->close_code; }

}  // namespace mapfuse::testing
