#include "shared_state.h"

#include <vector>

namespace mapfuse::server {

bool ConnectionRegistry::Add(const Connection* key, std::weak_ptr<Connection> connection) {
  std::lock_guard lock(mutex_);
  if (shutting_down_) return false;
  connections_.emplace(key, std::move(connection));
  return true;
}

void ConnectionRegistry::Remove(const Connection* key) {
  std::lock_guard lock(mutex_);
  connections_.erase(key);
  if (connections_.empty()) emptied_.notify_all();
}

template <typename F>
void ConnectionRegistry::ForEach(F&& f) {
  // Lock the weak pointers under the mutex but call out (and drop the last reference, which runs a
  // destructor that calls Remove) without it.
  std::vector<std::shared_ptr<Connection>> live;
  {
    std::lock_guard lock(mutex_);
    live.reserve(connections_.size());
    for (auto& [key, weak] : connections_) {
      if (auto connection = weak.lock()) live.push_back(std::move(connection));
    }
  }
  for (auto& connection : live) f(*connection);
}

void ConnectionRegistry::ShutdownAll() {
  {
    std::lock_guard lock(mutex_);
    shutting_down_ = true;
  }
  ForEach([](Connection& c) { c.Shutdown(); });
}

void ConnectionRegistry::CloseAll() {
  ForEach([](Connection& c) { c.Close(); });
}

bool ConnectionRegistry::WaitUntilEmpty(std::chrono::steady_clock::time_point deadline) {
  std::unique_lock lock(mutex_);
  return emptied_.wait_until(lock, deadline, [this] { return connections_.empty(); });
}

size_t ConnectionRegistry::size() const {
  std::lock_guard lock(mutex_);
  return connections_.size();
}

}  // namespace mapfuse::server
