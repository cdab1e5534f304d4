// SharedMap: one map read by many threads while one writer updates it. Left-right scheme: two copies;
// readers use the published one and never wait for a writer; the writer changes the other copy,
// publishes it, and replays the change on the old copy once its readers have left.
#pragma once

#include <atomic>
#include <memory>
#include <cstdint>
#include <mutex>
#include <utility>

#include "mapfuse/core/change_set.h"
#include "mapfuse/core/occupancy_map.h"

namespace mapfuse::core {

class SharedMap {
 public:
  /// Takes the map at `version`; makes the second copy.
  SharedMap(OccupancyMap map, uint64_t version);
  SharedMap(const SharedMap&) = delete;
  SharedMap& operator=(const SharedMap&) = delete;

  /// Thread safe, wait-free against writers. Runs f(const OccupancyMap&, uint64_t version) on the
  /// latest published version; the version cannot change under f.
  template <class F>
  decltype(auto) Read(F&& f) const {
    int index = 0;
    for (;;) {
      index = active_.load();
      readers_[index].fetch_add(1);
      if (active_.load() == index) break;
      readers_[index].fetch_sub(1);
    }
    struct Leave {
      std::atomic<int64_t>& count;
      ~Leave() { count.fetch_sub(1); }
    } leave{readers_[index]};
    return f(static_cast<const OccupancyMap&>(maps_[index]), versions_[index].load());
  }

  /// Latest published version. Thread safe.
  [[nodiscard]] uint64_t version() const { return versions_[active_.load()].load(); }

  /// A write in progress. Holds the writer lock; only one exists at a time (others wait in Begin).
  class Write {
   public:
    Write(Write&&) = delete;
    ~Write();  ///< Rolls back changes recorded with Track() unless Publish() ran.
    /// The unpublished copy, at the published version plus what this write did so far.
    [[nodiscard]] OccupancyMap& map() { return owner_.maps_[index_]; }
    [[nodiscard]] uint64_t base_version() const { return owner_.versions_[1 - index_].load(); }
    /// Records a change made to map() so it can be replayed on the other copy (or rolled back).
    /// Takes the set over when nothing was tracked before (no copy: a 10 M-leaf import's set is
    /// 320 MB); read it back through changes().
    void Track(ChangeSet changes);
    /// All changes tracked so far, composed.
    [[nodiscard]] const ChangeSet& changes() const { return changes_; }
    /// Throws away whatever was done to map(), tracked or not (after a failure half-way through
    /// an untracked change): map() becomes a copy of the published version.
    void Discard();
    /// Makes map() the published version. The old copy catches up at the next write.
    void Publish(uint64_t version);

   private:
    friend class SharedMap;
    Write(SharedMap& owner);
    SharedMap& owner_;
    std::unique_lock<std::mutex> lock_;
    int index_;
    ChangeSet changes_;
    bool published_ = false;
  };

  /// Starts a write: waits for other writers, and for readers still on the unpublished copy.
  [[nodiscard]] std::unique_ptr<Write> BeginWrite();

 private:
  OccupancyMap maps_[2];
  std::atomic<uint64_t> versions_[2];
  mutable std::atomic<int64_t> readers_[2];
  std::atomic<int> active_{0};
  std::mutex writer_mutex_;
  ChangeSet pending_;  ///< published changes not yet replayed on the inactive copy; writer lock
};

}  // namespace mapfuse::core
