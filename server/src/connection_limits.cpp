#include "connection_limits.h"

#include <arpa/inet.h>
#include <sys/resource.h>

#include <cerrno>
#include <cstring>
#include <utility>

namespace mapfuse::server {

Slot::~Slot() { Release(); }

Slot::Slot(Slot&& other) noexcept
    : counter_(std::exchange(other.counter_, nullptr)), client_(std::move(other.client_)) {}

Slot& Slot::operator=(Slot&& other) noexcept {
  if (this != &other) {
    Release();
    counter_ = std::exchange(other.counter_, nullptr);
    client_ = std::move(other.client_);
  }
  return *this;
}

void Slot::Release() {
  if (counter_ != nullptr) std::exchange(counter_, nullptr)->Release(client_);
}

Slot SlotCounter::TryAcquire(const std::string& client, Refusal* refusal) {
  std::lock_guard lock(mutex_);
  size_t& mine = per_client_[client];
  *refusal = Refusal::kNone;
  if (max_per_client_ != 0 && mine >= max_per_client_) {
    *refusal = Refusal::kPerClient;
  } else if (max_total_ != 0 && total_ >= max_total_) {
    *refusal = Refusal::kTotal;
  }
  if (*refusal != Refusal::kNone) {
    if (mine == 0) per_client_.erase(client);
    return {};
  }
  ++mine;
  ++total_;
  return Slot(this, client);
}

void SlotCounter::Release(const std::string& client) {
  std::lock_guard lock(mutex_);
  --total_;
  auto it = per_client_.find(client);
  if (it != per_client_.end() && --it->second == 0) per_client_.erase(it);
}

size_t SlotCounter::total() const {
  std::lock_guard lock(mutex_);
  return total_;
}

std::string ClientKey(const std::string& address) {
  in6_addr v6{};
  if (address.find(':') == std::string::npos || inet_pton(AF_INET6, address.c_str(), &v6) != 1)
    return address;
  if (IN6_IS_ADDR_V4MAPPED(&v6)) {
    char v4[INET_ADDRSTRLEN];
    if (inet_ntop(AF_INET, &v6.s6_addr[12], v4, sizeof v4) != nullptr) return v4;
    return address;
  }
  std::memset(&v6.s6_addr[8], 0, 8);
  char text[INET6_ADDRSTRLEN];
  if (inet_ntop(AF_INET6, &v6, text, sizeof text) == nullptr) return address;
  return std::string(text) + "/64";
}

size_t RaiseOpenFileLimit(std::string* note) {
  rlimit limit{};
  if (getrlimit(RLIMIT_NOFILE, &limit) != 0) {
    *note = std::string("cannot read the open-file limit: ") + std::strerror(errno);
    return 0;
  }
  if (limit.rlim_cur >= limit.rlim_max) return static_cast<size_t>(limit.rlim_cur);
  const rlim_t before = limit.rlim_cur;
  // An unlimited hard limit is not a valid soft one for open files (the kernel's nr_open caps it).
  constexpr rlim_t kUnlimitedTarget = 1 << 20;
  limit.rlim_cur = limit.rlim_max == RLIM_INFINITY ? kUnlimitedTarget : limit.rlim_max;
  if (limit.rlim_cur <= before) return static_cast<size_t>(before);
  if (setrlimit(RLIMIT_NOFILE, &limit) != 0) {
    *note = "cannot raise the open-file limit from " + std::to_string(before) + " to " +
            std::to_string(limit.rlim_cur) + ": " + std::strerror(errno);
    return static_cast<size_t>(before);
  }
  *note =
      "raised the open-file limit from " + std::to_string(before) + " to " + std::to_string(limit.rlim_cur);
  return static_cast<size_t>(limit.rlim_cur);
}

}  // namespace mapfuse::server
