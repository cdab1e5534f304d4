// One HTTP/1.1 connection: reads requests, runs them through api::Api on the worker pool, writes the
// responses, with keep-alive. The session class itself lives in http_session.cpp so that only that
// file compiles Beast.
#pragma once

#include <boost/asio/ip/tcp.hpp>

#include "shared_state.h"

namespace mapfuse::server {

/// Starts serving an accepted socket (whose executor must be a strand of its own). The session keeps
/// itself alive until the connection ends; it registers in state.connections for shutdown.
void StartHttpSession(boost::asio::ip::tcp::socket socket, SharedState& state);

}  // namespace mapfuse::server
