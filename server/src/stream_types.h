// The two transports a connection runs on: plain TCP, or TLS over TCP (--tls-cert/--tls-key). Both
// keep Beast's timeouts on the TCP layer (beast::get_lowest_layer). Private: only the session files
// include it, so Beast and OpenSSL headers stay out of the rest of the server.
#pragma once

#include <boost/beast/core/tcp_stream.hpp>
#include <boost/beast/ssl/ssl_stream.hpp>

namespace mapfuse::server {

using PlainStream = boost::beast::tcp_stream;
using TlsStream = boost::beast::ssl_stream<boost::beast::tcp_stream>;

/// Whether `Stream` is the TLS one.
template <class Stream>
inline constexpr bool kIsTls = std::is_same_v<Stream, TlsStream>;

}  // namespace mapfuse::server
