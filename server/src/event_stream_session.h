// One watcher of a map's event feed over HTTP (Server-Sent Events, docs/api/events.md): takes over the
// socket of a GET /v1/maps/{id}/events request, writes the response header and then every event the
// feed hands it, with heartbeat comments while idle. No thread per watcher: asynchronous writes on
// the connection's strand, a bounded queue (a watcher that stops reading is closed and reconnects
// with Last-Event-ID).
#pragma once

#include <boost/asio/any_io_executor.hpp>
#include <boost/asio/ip/tcp.hpp>
#include <memory>
#include <string>

#include "mapfuse/api/events.h"
#include "shared_state.h"

namespace mapfuse::server {

class EventStreamSession;

/// Made before the subscription so the feed can be given the sink; `executor` is the connection's
/// strand. Events handed to the sink before Start() are written after the header.
std::shared_ptr<EventStreamSession> MakeEventStreamSession(SharedState& state, std::string remote,
                                                           boost::asio::any_io_executor executor);
std::shared_ptr<api::EventSink> AsEventSink(const std::shared_ptr<EventStreamSession>& session);

/// On the connection's strand: writes the header and serves the stream until the watcher leaves,
/// the map is deleted or the server shuts down.
void StartEventStreamSession(const std::shared_ptr<EventStreamSession>& session,
                             boost::asio::ip::tcp::socket socket,
                             std::unique_ptr<api::EventSubscription> subscription);

}  // namespace mapfuse::server
