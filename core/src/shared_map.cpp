#include "mapfuse/core/shared_map.h"

#include <chrono>
#include <thread>

namespace mapfuse::core {

SharedMap::SharedMap(OccupancyMap map, uint64_t version)
    : maps_{map.Clone(), std::move(map)}, versions_{version, version}, readers_{0, 0} {}

std::unique_ptr<SharedMap::Write> SharedMap::BeginWrite() { return std::unique_ptr<Write>(new Write(*this)); }

SharedMap::Write::Write(SharedMap& owner) : owner_(owner), lock_(owner.writer_mutex_), index_(1 - owner.active_.load()) {
  // Readers that entered the inactive copy before the last publish may still be there.
  auto pause = std::chrono::microseconds(20);
  while (owner_.readers_[index_].load() != 0) {
    std::this_thread::sleep_for(pause);
    pause = std::min(pause * 2, std::chrono::microseconds(2000));
  }
  if (!owner_.pending_.empty()) {
    OccupancyMap& target = owner_.maps_[index_];
    const OccupancyMap& published = owner_.maps_[1 - index_];
    if (owner_.pending_.size() >= published.NumNodes() / 2) {
      // A change as big as the map (an import) is lighter to copy than to replay: the replay holds
      // the change set (32 B a leaf), the old tree and the published one at once. The old tree goes
      // before the copy is made.
      owner_.pending_ = {};
      target = OccupancyMap(target.options());
      target = published.Clone();
    } else {
      target.Apply(owner_.pending_);
      owner_.pending_ = {};
    }
  }
  owner_.versions_[index_].store(owner_.versions_[1 - index_].load());
}

void SharedMap::Write::Track(ChangeSet changes) {
  changes_ = changes_.empty() ? std::move(changes) : Compose(changes_, changes);
}

void SharedMap::Write::Publish(uint64_t version) {
  owner_.versions_[index_] = version;
  owner_.active_.store(index_);
  owner_.pending_ = std::move(changes_);
  changes_ = {};
  published_ = true;
}

void SharedMap::Write::Discard() {
  // No reader uses the unpublished copy (BeginWrite waited for them), and the writer lock is ours.
  owner_.maps_[index_] = owner_.maps_[1 - index_].Clone();
  changes_ = {};
}

SharedMap::Write::~Write() {
  if (!published_ && !changes_.empty()) owner_.maps_[index_].Apply(Inverse(changes_));
}

}  // namespace mapfuse::core
