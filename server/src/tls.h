// The server's TLS configuration (certificate chain and private key), loaded once at start. Asio's
// SSL context and OpenSSL stay in tls.cpp and the session files.
#pragma once

#include <memory>
#include <string>

namespace boost::asio::ssl {
class context;
}

namespace mapfuse::server {

/// Thread safe after construction: sessions of every io thread share it read-only.
class TlsContext {
 public:
  /// Loads a PEM certificate chain and its PEM private key, checks that they match, and allows
  /// TLS 1.2 and later only. Throws std::runtime_error naming the file and OpenSSL's reason.
  TlsContext(const std::string& cert_file, const std::string& key_file);
  ~TlsContext();
  TlsContext(const TlsContext&) = delete;
  TlsContext& operator=(const TlsContext&) = delete;

  /// The context for ssl_stream constructors.
  [[nodiscard]] boost::asio::ssl::context& native();

 private:
  std::unique_ptr<boost::asio::ssl::context> context_;
};

}  // namespace mapfuse::server
