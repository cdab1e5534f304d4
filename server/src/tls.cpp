#include "tls.h"

#include <openssl/err.h>
#include <openssl/ssl.h>
#include <openssl/x509.h>

#include <boost/asio/ssl/context.hpp>
#include <fstream>
#include <stdexcept>

namespace mapfuse::server {
namespace {

namespace ssl = boost::asio::ssl;

// OpenSSL's reason for the last failure, and the queue emptied.
std::string OpenSslReason(const boost::system::error_code& ec) {
  std::string reason = ec ? ec.message() : std::string();
  while (const unsigned long code = ERR_get_error()) {
    char text[256];
    ERR_error_string_n(code, text, sizeof text);
    if (reason.empty()) reason = text;
  }
  return reason.empty() ? "unknown error" : reason;
}

void RequireReadable(const std::string& what, const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw std::runtime_error("cannot read the TLS " + what + " file '" + path + "'");
}

}  // namespace

TlsContext::TlsContext(const std::string& cert_file, const std::string& key_file)
    : context_(std::make_unique<ssl::context>(ssl::context::tls_server)) {
  RequireReadable("certificate", cert_file);
  RequireReadable("key", key_file);
  ERR_clear_error();
  boost::system::error_code ec;
  context_->set_options(ssl::context::default_workarounds | ssl::context::no_sslv2 | ssl::context::no_sslv3 |
                            ssl::context::no_tlsv1 | ssl::context::no_tlsv1_1 | ssl::context::single_dh_use,
                        ec);
  if (ec) throw std::runtime_error("cannot set up TLS: " + OpenSslReason(ec));
  context_->use_certificate_chain_file(cert_file, ec);
  if (ec) {
    throw std::runtime_error("cannot use the TLS certificate file '" + cert_file +
                             "' (a PEM certificate chain is expected): " + OpenSslReason(ec));
  }
  context_->use_private_key_file(key_file, ssl::context::pem, ec);
  if (ec) {
    const std::string reason = OpenSslReason(ec);
    if (ERR_GET_REASON(static_cast<unsigned long>(ec.value())) == X509_R_KEY_VALUES_MISMATCH ||
        reason.find("key values mismatch") != std::string::npos) {
      throw std::runtime_error("the TLS key file '" + key_file + "' does not match the certificate in '" +
                               cert_file + "'");
    }
    throw std::runtime_error("cannot use the TLS key file '" + key_file +
                             "' (a PEM private key is expected): " + reason);
  }
  if (SSL_CTX_check_private_key(context_->native_handle()) != 1) {
    throw std::runtime_error("the TLS key file '" + key_file + "' does not match the certificate in '" +
                             cert_file + "': " + OpenSslReason({}));
  }
}

TlsContext::~TlsContext() = default;

ssl::context& TlsContext::native() { return *context_; }

}  // namespace mapfuse::server
