#include "testing/ws_client.h"

#include <arpa/inet.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cstring>
#include <random>
#include <stdexcept>

namespace mapfuse::testing {
namespace {

void SendAll(int fd, const char* data, size_t n) {
  while (n > 0) {
    const ssize_t w = ::send(fd, data, n, MSG_NOSIGNAL);
    if (w <= 0) throw std::runtime_error("websocket send failed");
    data += w;
    n -= static_cast<size_t>(w);
  }
}

}  // namespace

WsClient::WsClient(uint16_t port, const std::string& target, const std::string& subprotocol, double timeout_s,
                   const std::string& extra_headers)
    : timeout_s_(timeout_s) {
  fd_ = ::socket(AF_INET, SOCK_STREAM, 0);
  if (fd_ < 0) throw std::runtime_error("socket() failed");
  int one = 1;
  ::setsockopt(fd_, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_port = htons(port);
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  if (::connect(fd_, reinterpret_cast<sockaddr*>(&addr), sizeof addr) != 0) {
    ::close(fd_);
    throw std::runtime_error("connect failed");
  }
  std::string request = "GET " + target + " HTTP/1.1\r\nHost: 127.0.0.1:" + std::to_string(port) +
                        "\r\nUpgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
                        "Sec-WebSocket-Version: 13\r\n";
  if (!subprotocol.empty()) request += "Sec-WebSocket-Protocol: " + subprotocol + "\r\n";
  request += extra_headers;
  request += "\r\n";
  SendAll(fd_, request.data(), request.size());
  std::string head;
  while (head.find("\r\n\r\n") == std::string::npos) {
    char c;
    ReadExact(&c, 1);
    head.push_back(c);
  }
  if (head.rfind("HTTP/1.1 101", 0) != 0) {
    // Read the error body (Content-Length) for the message.
    std::string body;
    const size_t cl = head.find("Content-Length: ");
    if (cl != std::string::npos) {
      body.resize(std::stoul(head.substr(cl + 16)));
      if (!body.empty()) ReadExact(body.data(), body.size());
    }
    ::close(fd_);
    fd_ = -1;
    throw std::runtime_error(head.substr(0, head.find("\r\n")) + " " + body);
  }
  const size_t p = head.find("Sec-WebSocket-Protocol: ");
  if (p != std::string::npos) protocol_ = head.substr(p + 24, head.find("\r\n", p) - p - 24);
}

WsClient::~WsClient() {
  if (fd_ >= 0) ::close(fd_);
}

void WsClient::ReadExact(char* out, size_t n) {
  while (n > 0) {
    if (!pending_.empty()) {
      const size_t k = std::min(n, pending_.size());
      std::memcpy(out, pending_.data(), k);
      pending_.erase(0, k);
      out += k;
      n -= k;
      continue;
    }
    pollfd pfd{fd_, POLLIN, 0};
    const int ready = ::poll(&pfd, 1, static_cast<int>(timeout_s_ * 1000));
    if (ready == 0) throw std::runtime_error("websocket receive timed out");
    char buffer[65536];
    const ssize_t r = ::recv(fd_, buffer, sizeof buffer, 0);
    if (r <= 0) throw std::runtime_error("websocket connection closed");
    pending_.append(buffer, static_cast<size_t>(r));
  }
}

void WsClient::SendFrame(uint8_t opcode, std::string_view payload) {
  std::string frame;
  frame.push_back(static_cast<char>(0x80 | opcode));
  const size_t n = payload.size();
  if (n < 126) {
    frame.push_back(static_cast<char>(0x80 | n));
  } else if (n < 65536) {
    frame.push_back(static_cast<char>(0x80 | 126));
    frame.push_back(static_cast<char>(n >> 8));
    frame.push_back(static_cast<char>(n & 0xFF));
  } else {
    frame.push_back(static_cast<char>(0x80 | 127));
    for (int i = 7; i >= 0; --i) frame.push_back(static_cast<char>((static_cast<uint64_t>(n) >> (8 * i)) & 0xFF));
  }
  static thread_local std::mt19937 rng(12345);
  char mask[4];
  for (char& m : mask) m = static_cast<char>(rng());
  frame.append(mask, 4);
  const size_t start = frame.size();
  frame.append(payload);
  for (size_t i = 0; i < n; ++i) frame[start + i] = static_cast<char>(frame[start + i] ^ mask[i & 3]);
  SendAll(fd_, frame.data(), frame.size());
}

void WsClient::SendText(std::string_view text) { SendFrame(0x1, text); }
void WsClient::SendBinary(std::string_view bytes) { SendFrame(0x2, bytes); }
void WsClient::SendClose(uint16_t code) {
  const char payload[2] = {static_cast<char>(code >> 8), static_cast<char>(code & 0xFF)};
  SendFrame(0x8, std::string_view(payload, 2));
}

std::optional<WsMessage> WsClient::Receive() {
  WsMessage message;
  bool first = true;
  for (;;) {
    if (close_code_ != 0) return std::nullopt;
    char h[2];
    try {
      ReadExact(h, 2);
    } catch (const std::runtime_error& e) {
      if (std::string(e.what()).find("closed") != std::string::npos) {
        close_code_ = 1006;
        return std::nullopt;
      }
      throw;
    }
    const bool fin = h[0] & 0x80;
    const uint8_t opcode = h[0] & 0x0F;
    uint64_t n = h[1] & 0x7F;
    if (n == 126) {
      unsigned char b[2];
      ReadExact(reinterpret_cast<char*>(b), 2);
      n = (b[0] << 8) | b[1];
    } else if (n == 127) {
      unsigned char b[8];
      ReadExact(reinterpret_cast<char*>(b), 8);
      n = 0;
      for (int i = 0; i < 8; ++i) n = (n << 8) | b[i];
    }
    std::string payload(n, '\0');
    if (n > 0) ReadExact(payload.data(), n);
    if (opcode == 0x8) {
      close_code_ = payload.size() >= 2 ? static_cast<uint16_t>((static_cast<unsigned char>(payload[0]) << 8) |
                                                                static_cast<unsigned char>(payload[1]))
                                        : 1005;
      try {
        SendClose(close_code_);
      } catch (const std::exception&) {
      }
      ::shutdown(fd_, SHUT_WR);  // the close handshake is done: end the TCP stream too
      return std::nullopt;
    }
    if (opcode == 0x9) {
      SendFrame(0xA, payload);
      continue;
    }
    if (opcode == 0xA) continue;
    if (first) message.text = opcode == 0x1;
    first = false;
    message.data += payload;
    if (fin) return message;
  }
}

void WsClient::Drop() {
  if (fd_ >= 0) {
    linger l{1, 0};  // reset, no FIN handshake
    ::setsockopt(fd_, SOL_SOCKET, SO_LINGER, &l, sizeof l);
    ::close(fd_);
    fd_ = -1;
  }
}

}  // namespace mapfuse::testing
