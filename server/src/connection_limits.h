// Caps on what clients may hold open at once: TCP connections and event-stream watchers, in total and
// per client address, so that one client (or a few) cannot take every slot and leave /healthz and the
// other robots unanswered. Also the process's open-file limit, which bounds them all.
#pragma once

#include <cstddef>
#include <mutex>
#include <string>
#include <unordered_map>

namespace mapfuse::server {

class SlotCounter;

/// One held slot of a SlotCounter, released when destroyed. Move-only; empty when default-made or
/// refused. Not thread safe itself (one owner), but may be destroyed on any thread.
class Slot {
 public:
  Slot() = default;
  ~Slot();
  Slot(Slot&& other) noexcept;
  Slot& operator=(Slot&& other) noexcept;
  Slot(const Slot&) = delete;
  Slot& operator=(const Slot&) = delete;

  /// Whether a slot is held.
  [[nodiscard]] explicit operator bool() const { return counter_ != nullptr; }

 private:
  friend class SlotCounter;
  Slot(SlotCounter* counter, std::string client) : counter_(counter), client_(std::move(client)) {}
  void Release();

  SlotCounter* counter_ = nullptr;
  std::string client_;
};

/// Counts slots in total and per client. Thread safe: every method may be called from any thread. Must
/// outlive every Slot it handed out.
class SlotCounter {
 public:
  /// `max_total` and `max_per_client` of 0 mean no cap.
  SlotCounter(size_t max_total, size_t max_per_client)
      : max_total_(max_total), max_per_client_(max_per_client) {}

  /// Why TryAcquire() refused.
  enum class Refusal { kNone, kTotal, kPerClient };

  /// A slot for `client` (a ClientKey()), or an empty Slot and the reason in `*refusal` when a cap is
  /// reached.
  [[nodiscard]] Slot TryAcquire(const std::string& client, Refusal* refusal);

  [[nodiscard]] size_t total() const;
  [[nodiscard]] size_t max_total() const { return max_total_; }
  [[nodiscard]] size_t max_per_client() const { return max_per_client_; }

 private:
  friend class Slot;
  void Release(const std::string& client);

  const size_t max_total_;
  const size_t max_per_client_;
  mutable std::mutex mutex_;
  size_t total_ = 0;
  std::unordered_map<std::string, size_t> per_client_;
};

/// The key under which a peer address is counted: the address itself for IPv4 (also IPv4-mapped
/// IPv6), its /64 prefix for IPv6, since one host commonly holds a whole /64. `address` is numeric
/// text as Asio prints it; anything unparsable counts as itself.
[[nodiscard]] std::string ClientKey(const std::string& address);

/// Raises the soft RLIMIT_NOFILE to the hard limit when it is lower; returns the soft limit in effect
/// afterwards (0 if it cannot be read). `note` receives a line for the log when something changed
/// or failed. Call once at start, from the main thread.
[[nodiscard]] size_t RaiseOpenFileLimit(std::string* note);

}  // namespace mapfuse::server
