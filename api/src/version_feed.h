// Private: the per-map event feeds behind GET /v1/maps/{id}/events (docs/api/events.md). Each map has
// a short history of events (for a watcher that reconnects with Last-Event-ID) and a set of watchers;
// publishing formats one shared Server-Sent Events buffer and hands it to every watcher's sink, so a
// watcher costs no thread and a slow one cannot slow a writer (its sink queues or drops it).
#pragma once

#include <cstdint>
#include <deque>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>

#include "mapfuse/api/events.h"

namespace mapfuse::api {

struct VersionFeedOptions {
  size_t history_events = 256;  ///< events kept per map for reconnecting watchers
  size_t history_bytes = 1 << 20;  ///< and at most this many bytes of them (a replay must fit a watcher's queue)
};

/// Thread safe: every method may be called from any thread.
class VersionFeed {
 public:
  explicit VersionFeed(VersionFeedOptions options = {});
  ~VersionFeed();
  VersionFeed(const VersionFeed&) = delete;
  VersionFeed& operator=(const VersionFeed&) = delete;

  /// A version was published (call after it is visible to queries). `source_json` is the version's
  /// source as stored (JSON text).
  void PublishVersion(int64_t map_id, uint64_t version, uint64_t changed_leaves,
                      const std::string& source_json);
  /// Any other event of the map (`type` "sessions" or "pose"); `data_json` is one line of JSON.
  void Publish(int64_t map_id, const std::string& type, const std::string& data_json);
  /// The map is gone: every watcher gets a "deleted" event and its sink is ended; the history is dropped.
  void MapDeleted(int64_t map_id);

  /// What a new watcher gets before the live events.
  struct Start {
    std::optional<uint64_t> after;  ///< Last-Event-ID / ?after=: replay what came after it if still kept
    uint64_t current_version = 0;   ///< the map's published version, for the state event
    std::string sessions_json;      ///< data of the initial "sessions" event
  };
  /// Subscribes `sink` to the map's events. If `start.after` is kept in the history the events after
  /// it are replayed; otherwise (none given, too old, or from before a restart) the sink first gets a
  /// "version" event with the current version ("current": true) and a "sessions" event. Nothing
  /// published meanwhile is lost or duplicated: replay and subscription happen under one lock.
  [[nodiscard]] std::unique_ptr<EventSubscription> Subscribe(int64_t map_id, const Start& start,
                                                             std::shared_ptr<EventSink> sink);

  /// Number of watchers of a map (for tests and stats).
  [[nodiscard]] size_t Watchers(int64_t map_id);

  /// The SSE wire form of one event.
  [[nodiscard]] static std::string Format(uint64_t id, const std::string& type, const std::string& data_json);

  struct Core;  // shared with the subscriptions, which may outlive the feed

 private:
  std::shared_ptr<Core> core_;
};

}  // namespace mapfuse::api
