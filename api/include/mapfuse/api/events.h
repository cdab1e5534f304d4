// Transport-independent map event feeds (docs/api/events.md): the viewer and other watchers learn of
// new versions, streaming sessions and robot poses without polling. server/ owns the socket and
// writes what a feed hands its EventSink; the feed never waits for a slow watcher.
#pragma once

#include <memory>
#include <string>

namespace mapfuse::api {

/// Where a watcher's events go. Implementations must be thread safe and must not block: every method
/// may be called from any thread (a committing writer, a session worker, an io thread) while the
/// feed holds its lock, so they only queue work for the connection and never call back into the feed.
class EventSink {
 public:
  virtual ~EventSink() = default;
  /// Queues one event, already in the Server-Sent Events wire form ("id: ...\nevent: ...\ndata: ...\n\n").
  /// The buffer is shared by every watcher of the map.
  virtual void SendEvent(std::shared_ptr<const std::string> text) = 0;
  /// The feed ends for this watcher (its map was deleted): write what is queued, then close.
  virtual void End() = 0;
};

/// A live subscription to a map's feed; unsubscribes when destroyed. Destroy it from any thread
/// except from inside an EventSink call.
class EventSubscription {
 public:
  virtual ~EventSubscription() = default;
};

/// Seconds between heartbeat comments on an idle event stream (keeps proxies and clients from
/// timing the connection out).
inline constexpr double kEventHeartbeatS = 15.0;

}  // namespace mapfuse::api
