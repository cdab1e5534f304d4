// One WebSocket connection of a streaming session (docs/protocol.md): takes over the socket of an
// HTTP upgrade request, accepts it with the mapfuse subprotocol, feeds every message to the API's
// StreamConnection and writes the session's answers. Beast stays in websocket_session.cpp.
#pragma once

#include <memory>
#include <string>

#include "connection_limits.h"
#include "mapfuse/api/http.h"
#include "mapfuse/api/stream.h"
#include "shared_state.h"
#include "stream_types.h"

namespace mapfuse::server {

class WebSocketSession;

/// The sink half, made before the upgrade so that api::Api::OpenStream can bind the session to it.
/// Messages sent before the upgrade completes are queued.
std::shared_ptr<WebSocketSession> MakeWebSocketSession(SharedState& state, std::string remote);
std::shared_ptr<api::StreamSink> AsSink(const std::shared_ptr<WebSocketSession>& session);

/// Accepts the upgrade `upgrade` (as the HTTP session parsed it) on `stream` (plain or TLS, its
/// executor the connection's strand), then serves messages. The session holds the connection's
/// slot until it ends.
void StartWebSocketSession(const std::shared_ptr<WebSocketSession>& session, PlainStream stream, Slot slot,
                           const api::Request& upgrade, std::shared_ptr<api::StreamConnection> connection);
void StartWebSocketSession(const std::shared_ptr<WebSocketSession>& session, TlsStream stream, Slot slot,
                           const api::Request& upgrade, std::shared_ptr<api::StreamConnection> connection);

}  // namespace mapfuse::server
