// One WebSocket connection of a streaming session (docs/protocol.md): takes over the socket of an
// HTTP upgrade request, accepts it with the mapfuse subprotocol, feeds every message to the API's
// StreamConnection and writes the session's answers. Beast stays in websocket_session.cpp.
#pragma once

#include <boost/asio/ip/tcp.hpp>
#include <memory>
#include <string>

#include "mapfuse/api/http.h"
#include "mapfuse/api/stream.h"
#include "shared_state.h"

namespace mapfuse::server {

class WebSocketSession;

/// The sink half, made before the upgrade so that api::Api::OpenStream can bind the session to it.
/// Messages sent before the upgrade completes are queued.
std::shared_ptr<WebSocketSession> MakeWebSocketSession(SharedState& state, std::string remote);
std::shared_ptr<api::StreamSink> AsSink(const std::shared_ptr<WebSocketSession>& session);

/// Accepts the upgrade on `socket` (whose executor is the connection's strand) with the raw request
/// bytes already read (`request_head`: method line and headers as received), then serves messages.
void StartWebSocketSession(const std::shared_ptr<WebSocketSession>& session, boost::asio::ip::tcp::socket socket,
                           const api::Request& upgrade, std::shared_ptr<api::StreamConnection> connection);

}  // namespace mapfuse::server
