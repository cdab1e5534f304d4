#include "testing/http_client.h"

#include <arpa/inet.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <ctime>
#include <stdexcept>

namespace mapfuse::testing {
namespace {

constexpr size_t kReadChunkBytes = 64 << 10;

double Now() {
  timespec ts{};
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return static_cast<double>(ts.tv_sec) + static_cast<double>(ts.tv_nsec) * 1e-9;
}

std::string Lower(std::string_view text) {
  std::string out(text);
  for (char& c : out) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return out;
}

std::string_view Trim(std::string_view text) {
  while (!text.empty() && (text.front() == ' ' || text.front() == '\t')) text.remove_prefix(1);
  while (!text.empty() && (text.back() == ' ' || text.back() == '\t')) text.remove_suffix(1);
  return text;
}

bool HasToken(const std::string& header_value, std::string_view token) {
  return Lower(header_value).find(token) != std::string::npos;
}

[[noreturn]] void Fail(const std::string& what) { throw std::runtime_error("HttpClient: " + what); }

}  // namespace

HttpClient::HttpClient(uint16_t port, double timeout_s, std::string host)
    : host_(std::move(host)), port_(port), timeout_s_(timeout_s) {}

HttpClient::~HttpClient() { Close(); }

HttpClient::HttpClient(HttpClient&& other) noexcept
    : host_(std::move(other.host_)),
      port_(other.port_),
      timeout_s_(other.timeout_s_),
      fd_(std::exchange(other.fd_, -1)),
      connections_opened_(other.connections_opened_),
      buffer_(std::move(other.buffer_)) {}

HttpClient& HttpClient::operator=(HttpClient&& other) noexcept {
  if (this != &other) {
    Close();
    host_ = std::move(other.host_);
    port_ = other.port_;
    timeout_s_ = other.timeout_s_;
    fd_ = std::exchange(other.fd_, -1);
    connections_opened_ = other.connections_opened_;
    buffer_ = std::move(other.buffer_);
  }
  return *this;
}

void HttpClient::Close() {
  if (fd_ >= 0) ::close(fd_);
  fd_ = -1;
  buffer_.clear();
}

bool HttpClient::ServerClosed() {
  if (fd_ < 0) return true;
  pollfd p{fd_, POLLIN, 0};
  if (::poll(&p, 1, 0) <= 0) return false;
  char byte;
  const ssize_t n = ::recv(fd_, &byte, 1, MSG_PEEK | MSG_DONTWAIT);
  return n == 0 || (n < 0 && errno != EAGAIN && errno != EWOULDBLOCK);
}

void HttpClient::Connect() {
  Close();
  fd_ = ::socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC | SOCK_NONBLOCK, 0);
  if (fd_ < 0) Fail(std::string("socket: ") + std::strerror(errno));
  const int one = 1;
  ::setsockopt(fd_, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
  sockaddr_in address{};
  address.sin_family = AF_INET;
  address.sin_port = htons(port_);
  if (::inet_pton(AF_INET, host_.c_str(), &address.sin_addr) != 1) Fail("bad host " + host_);
  if (::connect(fd_, reinterpret_cast<sockaddr*>(&address), sizeof address) != 0) {
    if (errno != EINPROGRESS) {
      const std::string error = std::strerror(errno);
      Close();
      Fail("connect to " + host_ + ":" + std::to_string(port_) + ": " + error);
    }
    pollfd p{fd_, POLLOUT, 0};
    const int ready = ::poll(&p, 1, static_cast<int>((deadline_ - Now()) * 1000) + 1);
    int error = 0;
    socklen_t length = sizeof error;
    ::getsockopt(fd_, SOL_SOCKET, SO_ERROR, &error, &length);
    if (ready <= 0 || error != 0) {
      Close();
      Fail("connect to " + host_ + ":" + std::to_string(port_) + ": " +
           (ready <= 0 ? std::string("timed out") : std::string(std::strerror(error))));
    }
  }
  ++connections_opened_;
}

bool HttpClient::SendAll(std::string_view data) {
  while (!data.empty()) {
    const double left = deadline_ - Now();
    if (left <= 0) Fail("timed out sending the request");
    // Readable while still sending: the server answered early (e.g. 413) or closed; stop sending.
    pollfd p{fd_, POLLOUT | POLLIN, 0};
    const int ready = ::poll(&p, 1, static_cast<int>(left * 1000) + 1);
    if (ready < 0 && errno == EINTR) continue;
    if (ready <= 0) continue;
    if (p.revents & (POLLIN | POLLERR | POLLHUP)) return false;
    const ssize_t n = ::send(fd_, data.data(), data.size(), MSG_NOSIGNAL);
    if (n < 0) {
      if (errno == EAGAIN || errno == EWOULDBLOCK || errno == EINTR) continue;
      if (errno == EPIPE || errno == ECONNRESET) return false;
      Fail(std::string("send: ") + std::strerror(errno));
    }
    data.remove_prefix(static_cast<size_t>(n));
  }
  return true;
}

bool HttpClient::Fill() {
  for (;;) {
    const double left = deadline_ - Now();
    if (left <= 0) Fail("timed out waiting for the response");
    pollfd p{fd_, POLLIN, 0};
    const int ready = ::poll(&p, 1, static_cast<int>(left * 1000) + 1);
    if (ready < 0 && errno == EINTR) continue;
    if (ready <= 0) continue;
    const size_t old_size = buffer_.size();
    buffer_.resize(old_size + kReadChunkBytes);
    const ssize_t n = ::recv(fd_, buffer_.data() + old_size, kReadChunkBytes, 0);
    buffer_.resize(old_size + static_cast<size_t>(n > 0 ? n : 0));
    if (n > 0) return true;
    if (n == 0) return false;
    if (errno == EAGAIN || errno == EWOULDBLOCK || errno == EINTR) continue;
    if (errno == ECONNRESET) return false;
    Fail(std::string("recv: ") + std::strerror(errno));
  }
}

HttpResponse HttpClient::ReadResponse(std::string_view method, bool* received_nothing) {
  *received_nothing = buffer_.empty();
  auto take_line = [this]() -> std::string {
    size_t end;
    while ((end = buffer_.find("\r\n")) == std::string::npos) {
      if (!Fill()) Fail("connection closed in the middle of a response");
    }
    std::string line = buffer_.substr(0, end);
    buffer_.erase(0, end + 2);
    return line;
  };
  auto take_bytes = [this](size_t n) -> std::string {
    while (buffer_.size() < n) {
      if (!Fill()) Fail("connection closed in the middle of a response body");
    }
    std::string out = buffer_.substr(0, n);
    buffer_.erase(0, n);
    return out;
  };

  HttpResponse response;
  bool http10 = false;
  for (;;) {  // skips interim 1xx responses
    while (buffer_.find("\r\n\r\n") == std::string::npos) {
      if (!Fill()) {
        if (buffer_.empty()) Fail("connection closed before a response");
        Fail("connection closed in the middle of a response header");
      }
      *received_nothing = false;
    }
    *received_nothing = false;
    const std::string status_line = take_line();
    if (status_line.size() < 12 || status_line.compare(0, 5, "HTTP/") != 0)
      Fail("bad status line: " + status_line);
    http10 = status_line.compare(0, 8, "HTTP/1.0") == 0;
    response.status = std::atoi(status_line.c_str() + 9);
    response.headers.clear();
    for (std::string line = take_line(); !line.empty(); line = take_line()) {
      const size_t colon = line.find(':');
      if (colon == std::string::npos) Fail("bad header line: " + line);
      std::string name = Lower(std::string_view(line).substr(0, colon));
      const std::string value(Trim(std::string_view(line).substr(colon + 1)));
      auto [it, inserted] = response.headers.try_emplace(name, value);
      if (!inserted) it->second += ", " + value;
    }
    if (response.status >= 200 || response.status == 101) break;
  }

  bool until_close = false;
  const bool no_body = method == "HEAD" || response.status == 204 || response.status == 304;
  if (!no_body) {
    if (HasToken(response.Header("transfer-encoding"), "chunked")) {
      for (;;) {
        const std::string size_line = take_line();
        const size_t size = std::stoull(size_line.substr(0, size_line.find(';')), nullptr, 16);
        if (size == 0) break;
        response.body += take_bytes(size);
        if (!take_line().empty()) Fail("bad chunk terminator");
      }
      while (!take_line().empty()) {  // trailers
      }
    } else if (const std::string length = response.Header("content-length"); !length.empty()) {
      response.body = take_bytes(std::stoull(length));
    } else {
      until_close = true;
      while (Fill()) {
      }
      response.body = std::move(buffer_);
      buffer_.clear();
    }
  }
  const std::string connection = response.Header("connection");
  if (until_close || HasToken(connection, "close") || (http10 && !HasToken(connection, "keep-alive")))
    Close();
  return response;
}

HttpResponse HttpClient::Request(std::string_view method, std::string_view target, std::string_view body,
                                 std::string_view content_type, const HttpHeaders& headers) {
  std::string head;
  head.reserve(256 + target.size());
  head.append(method).append(" ").append(target).append(" HTTP/1.1\r\n");
  head.append("Host: ").append(host_).append(":").append(std::to_string(port_)).append("\r\n");
  if (!content_type.empty()) head.append("Content-Type: ").append(content_type).append("\r\n");
  if (!body.empty() || method == "POST" || method == "PUT" || method == "PATCH") {
    head.append("Content-Length: ").append(std::to_string(body.size())).append("\r\n");
  }
  for (const auto& [name, value] : headers) head.append(name).append(": ").append(value).append("\r\n");
  head.append("\r\n");
  // Small bodies go in the same write as the header.
  constexpr size_t kInlineBodyBytes = 16 << 10;
  if (body.size() <= kInlineBodyBytes) {
    head.append(body);
    body = {};
  }

  deadline_ = Now() + timeout_s_;
  for (int attempt = 0;; ++attempt) {
    bool reused = fd_ >= 0;
    if (reused && ServerClosed()) {
      Close();
      reused = false;
    }
    if (fd_ < 0) Connect();
    const bool sent = SendAll(head) && (body.empty() || SendAll(body));
    bool received_nothing = false;
    try {
      HttpResponse response = ReadResponse(method, &received_nothing);
      if (!sent) Close();  // the server stopped reading our request; the connection is done
      return response;
    } catch (const std::runtime_error&) {
      Close();
      // The server closed a kept-alive connection just as we reused it: safe to send again.
      if (reused && received_nothing && attempt == 0) continue;
      throw;
    }
  }
}

HttpResponse HttpClient::SendRaw(std::string_view bytes, std::string_view method_for_response) {
  deadline_ = Now() + timeout_s_;
  if (fd_ >= 0 && ServerClosed()) Close();
  if (fd_ < 0) Connect();
  const bool sent = SendAll(bytes);
  bool received_nothing = false;
  try {
    HttpResponse response = ReadResponse(method_for_response, &received_nothing);
    if (!sent) Close();
    return response;
  } catch (...) {
    Close();
    throw;
  }
}

}  // namespace mapfuse::testing
