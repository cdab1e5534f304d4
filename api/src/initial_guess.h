// Private: the initial-guess and merge routes (issue 4, docs/merging.md): upload, list, get and
// delete IG models, align one to the measured cloud, merge by a strategy, compare two maps.
#pragma once

#include <atomic>
#include <cstdint>

#include "mapfuse/api/api.h"
#include "mapfuse/api/http.h"

namespace mapfuse::api {

class MapService;

class InitialGuessRoutes {
 public:
  InitialGuessRoutes(MapService& service, const Limits& limits) : service_(service), limits_(limits) {}

  Response Upload(const Request& r, int64_t map_id);
  Response List(const Request& r, int64_t map_id);
  Response Get(const Request& r, int64_t map_id);     ///< .../initial-guess/{ig}
  Response Delete(const Request& r, int64_t map_id);  ///< .../initial-guess/{ig}
  Response Align(const Request& r, int64_t map_id);   ///< .../initial-guess/{ig}/align
  /// Refused before any work when estimated over limits.max_merge_voxel_visits (422
  /// "merge_too_expensive"); cancelled by CancelAll (503 "shutting_down"). The merged map is built
  /// outside the map's commit from the log as read, and committed if the map did not change
  /// meanwhile (else rebuilt inside the commit), so scans keep landing while a merge runs.
  Response Merge(const Request& r, int64_t map_id);
  Response Compare(const Request& r, int64_t map_id);

  /// Thread safe. Cancels running merges and refuses new ones (the server is shutting down).
  void CancelAll() { shutting_down_.store(true); }

 private:
  MapService& service_;
  const Limits& limits_;
  std::atomic<bool> shutting_down_{false};
};

}  // namespace mapfuse::api
