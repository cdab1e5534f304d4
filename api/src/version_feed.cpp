#include "version_feed.h"

#include <chrono>
#include <nlohmann/json.hpp>
#include <set>
#include <vector>

namespace mapfuse::api {

using nlohmann::json;

struct VersionFeed::Core {
  struct MapFeed {
    uint64_t latest_version = 0;
    uint64_t horizon = 0;  // every event of this map with a larger id is in the history
    std::deque<std::pair<uint64_t, std::shared_ptr<const std::string>>> history;  // (id, event)
    size_t history_bytes = 0;  // of the events in history
    std::map<uint64_t, std::weak_ptr<EventSink>> watchers;                        // by subscription id
  };

  VersionFeedOptions options;
  std::mutex mutex;
  // Event ids grow across restarts too (they start at the start time in microseconds), so a
  // Last-Event-ID from before a restart is never mistaken for one of this run's events.
  uint64_t run_start_id = 0;
  uint64_t next_event_id = 0;
  uint64_t next_subscription = 1;
  std::map<int64_t, MapFeed> maps;
  // Deleted maps (ids are never reused): a session still committing or being reaped after its
  // map went away must not bring a feed back.
  std::set<int64_t> deleted;

  // mutex held. Appends to the history and hands the event to every watcher; the watchers still
  // alive are collected into `keep`, which the caller destroys after releasing the lock (a sink's
  // last reference may be the one taken here).
  void Deliver(int64_t map_id, const std::string& type, const std::string& data_json,
               std::vector<std::shared_ptr<EventSink>>& keep) {
    if (deleted.count(map_id)) return;
    MapFeed& feed = Feed(map_id);
    const uint64_t id = next_event_id++;
    auto text = std::make_shared<const std::string>(Format(id, type, data_json));
    feed.history.emplace_back(id, text);
    feed.history_bytes += text->size();
    // Bounded by count and by bytes: a replay must fit a watcher's queue.
    while (feed.history.size() > options.history_events ||
           (feed.history.size() > 1 && feed.history_bytes > options.history_bytes)) {
      feed.horizon = feed.history.front().first;
      feed.history_bytes -= feed.history.front().second->size();
      feed.history.pop_front();
    }
    for (auto it = feed.watchers.begin(); it != feed.watchers.end();) {
      if (auto sink = it->second.lock()) {
        sink->SendEvent(text);
        keep.push_back(std::move(sink));
        ++it;
      } else {
        it = feed.watchers.erase(it);
      }
    }
  }

  // mutex held.
  MapFeed& Feed(int64_t map_id) {
    auto [it, inserted] = maps.try_emplace(map_id);
    if (inserted) it->second.horizon = run_start_id - 1;
    return it->second;
  }

  void Unsubscribe(int64_t map_id, uint64_t subscription) {
    std::weak_ptr<EventSink> dropped;  // destroyed after the lock is released
    std::lock_guard lock(mutex);
    auto it = maps.find(map_id);
    if (it == maps.end()) return;
    auto w = it->second.watchers.find(subscription);
    if (w == it->second.watchers.end()) return;
    dropped = std::move(w->second);
    it->second.watchers.erase(w);
  }
};

namespace {

class Subscription final : public EventSubscription {
 public:
  Subscription(std::weak_ptr<VersionFeed::Core> core, int64_t map_id, uint64_t id)
      : core_(std::move(core)), map_id_(map_id), id_(id) {}
  ~Subscription() override {
    if (auto core = core_.lock()) core->Unsubscribe(map_id_, id_);
  }

 private:
  std::weak_ptr<VersionFeed::Core> core_;
  int64_t map_id_;
  uint64_t id_;
};

uint64_t StartEventId() {
  return static_cast<uint64_t>(std::chrono::duration_cast<std::chrono::microseconds>(
                                   std::chrono::system_clock::now().time_since_epoch())
                                   .count());
}

}  // namespace

VersionFeed::VersionFeed(VersionFeedOptions options) : core_(std::make_shared<Core>()) {
  core_->options = options;
  core_->run_start_id = core_->next_event_id = StartEventId();
}

VersionFeed::~VersionFeed() = default;

std::string VersionFeed::Format(uint64_t id, const std::string& type, const std::string& data_json) {
  // data_json is one line (json::dump without indent escapes newlines inside strings).
  return "id: " + std::to_string(id) + "\nevent: " + type + "\ndata: " + data_json + "\n\n";
}

void VersionFeed::PublishVersion(int64_t map_id, uint64_t version, uint64_t changed_leaves,
                                 const std::string& source_json) {
  // The source is the client's record of the request (a scan's "source" object can be large):
  // events carry it only when small, else its kind, so an event stays small to send and to keep.
  constexpr size_t kMaxSourceBytes = 4096;
  json source = json::parse(source_json, nullptr, false);
  if (source.is_discarded()) source = source_json;
  if (source_json.size() > kMaxSourceBytes) {
    json kept = {{"truncated", true}, {"bytes", source_json.size()}};
    if (source.is_object() && source.contains("kind") && source["kind"].is_string()) kept["kind"] = source["kind"];
    source = std::move(kept);
  }
  const std::string data = json{
      {"map_id", map_id},
      {"version", version},
      {"changed_leaves", changed_leaves},
      {"source", source}}.dump();
  std::vector<std::shared_ptr<EventSink>> keep;
  std::lock_guard lock(core_->mutex);
  if (core_->deleted.count(map_id)) return;
  auto& feed = core_->Feed(map_id);
  feed.latest_version = std::max(feed.latest_version, version);
  core_->Deliver(map_id, "version", data, keep);
}

void VersionFeed::Publish(int64_t map_id, const std::string& type, const std::string& data_json) {
  std::vector<std::shared_ptr<EventSink>> keep;
  std::lock_guard lock(core_->mutex);
  core_->Deliver(map_id, type, data_json, keep);
}

void VersionFeed::MapDeleted(int64_t map_id) {
  std::vector<std::shared_ptr<EventSink>> keep;
  std::lock_guard lock(core_->mutex);
  core_->Deliver(map_id, "deleted", json{{"map_id", map_id}}.dump(), keep);
  for (auto& sink : keep) sink->End();
  core_->maps.erase(map_id);
  core_->deleted.insert(map_id);
}

std::unique_ptr<EventSubscription> VersionFeed::Subscribe(int64_t map_id, const Start& start,
                                                          std::shared_ptr<EventSink> sink) {
  std::lock_guard lock(core_->mutex);
  if (core_->deleted.count(map_id)) {  // deleted since the caller checked
    sink->SendEvent(std::make_shared<const std::string>(
        Format(core_->next_event_id - 1, "deleted", json{{"map_id", map_id}}.dump())));
    sink->End();
    return std::make_unique<Subscription>(core_, map_id, 0);
  }
  Core::MapFeed& feed = core_->Feed(map_id);
  feed.latest_version = std::max(feed.latest_version, start.current_version);
  const uint64_t last_id = core_->next_event_id - 1;
  // Replayable: the watcher's last event is this run's, and nothing after it fell out of the history.
  const bool replay = start.after && *start.after >= feed.horizon && *start.after <= last_id;
  if (replay) {
    for (const auto& [id, text] : feed.history) {
      if (id > *start.after) sink->SendEvent(text);
    }
  } else {
    const std::string state =
        json{{"map_id", map_id}, {"version", feed.latest_version}, {"current", true}}.dump();
    sink->SendEvent(std::make_shared<const std::string>(Format(last_id, "version", state)));
    sink->SendEvent(std::make_shared<const std::string>(Format(last_id, "sessions", start.sessions_json)));
  }
  const uint64_t subscription = core_->next_subscription++;
  feed.watchers.emplace(subscription, sink);
  return std::make_unique<Subscription>(core_, map_id, subscription);
}

size_t VersionFeed::Watchers(int64_t map_id) {
  std::lock_guard lock(core_->mutex);
  auto it = core_->maps.find(map_id);
  if (it == core_->maps.end()) return 0;
  size_t n = 0;
  for (const auto& [id, w] : it->second.watchers) n += !w.expired();
  return n;
}

}  // namespace mapfuse::api
