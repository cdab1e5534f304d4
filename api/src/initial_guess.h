// Private: the initial-guess and merge routes (issue 4, docs/merging.md): upload, list, get and
// delete IG models, align one to the measured cloud, merge by a strategy, compare two maps.
#pragma once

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
  Response Merge(const Request& r, int64_t map_id);
  Response Compare(const Request& r, int64_t map_id);

 private:
  MapService& service_;
  const Limits& limits_;
};

}  // namespace mapfuse::api
