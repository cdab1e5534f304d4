// One HTTP/1.1 connection: reads requests, runs them through api::Api on the worker pool, writes the
// responses, with keep-alive. The session class itself lives in http_session.cpp so that only that
// file compiles Beast.
#pragma once

#include <boost/asio/ip/tcp.hpp>

#include "connection_limits.h"
#include "shared_state.h"

namespace mapfuse::server {

/// Starts serving an accepted socket (whose executor must be a strand of its own): over TLS when
/// state.tls is set (plain HTTP is then answered 400 tls_required), else plain. The session keeps
/// itself alive until the connection ends; it registers in state.connections for shutdown. `slot`
/// (the connection's place under the caps) is held until the connection closes.
void StartHttpSession(boost::asio::ip::tcp::socket socket, Slot slot, SharedState& state);

}  // namespace mapfuse::server
