// One watcher of a map's event feed over HTTP (Server-Sent Events, docs/api/events.md): takes over the
// socket of a GET /v1/maps/{id}/events request, writes the response header and then every event the
// feed hands it, with heartbeat comments while idle. No thread per watcher: asynchronous writes on
// the connection's strand, a bounded queue and a write timeout (a watcher that stops reading is
// closed and reconnects with Last-Event-ID). Runs over plain TCP or TLS (stream_types.h).
#pragma once

#include <boost/asio/any_io_executor.hpp>
#include <memory>
#include <string>

#include "connection_limits.h"
#include "mapfuse/api/events.h"
#include "shared_state.h"
#include "stream_types.h"

namespace mapfuse::server {

class EventStreamSession;

/// Made before the subscription so the feed can be given the sink; `executor` is the connection's
/// strand. Events handed to the sink before Start() are written after the header.
std::shared_ptr<EventStreamSession> MakeEventStreamSession(SharedState& state, std::string remote,
                                                           boost::asio::any_io_executor executor);
std::shared_ptr<api::EventSink> AsEventSink(const std::shared_ptr<EventStreamSession>& session);

/// On the connection's strand: writes the header and serves the stream until the watcher leaves,
/// the map is deleted or the server shuts down. The session holds the connection's and the
/// watcher's slots until it ends.
void StartEventStreamSession(const std::shared_ptr<EventStreamSession>& session, PlainStream stream,
                             Slot connection_slot, Slot watcher_slot,
                             std::unique_ptr<api::EventSubscription> subscription);
void StartEventStreamSession(const std::shared_ptr<EventStreamSession>& session, TlsStream stream,
                             Slot connection_slot, Slot watcher_slot,
                             std::unique_ptr<api::EventSubscription> subscription);

}  // namespace mapfuse::server
