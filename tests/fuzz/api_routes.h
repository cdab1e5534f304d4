// The routes api_fuzz picks from by its first input byte; make_seeds writes seeds by the same index.
#pragma once

#include <cstddef>
#include <string_view>

namespace mapfuse::fuzz {

struct Route {
  const char* method;
  const char* path;  ///< "{map}" is replaced by the map id
  const char* content_type;
};

constexpr Route kRoutes[] = {
    {"GET", "/v1/info", ""},
    {"POST", "/v1/maps", "application/json"},
    {"GET", "/v1/maps", ""},
    {"GET", "/v1/maps/{map}", ""},
    {"PATCH", "/v1/maps/{map}", "application/json"},
    {"DELETE", "/v1/maps/{map}", ""},
    {"POST", "/v1/maps/{map}/scans", "application/json"},
    {"POST", "/v1/maps/{map}/scans", "application/octet-stream"},
    {"POST", "/v1/maps/{map}/scans", "application/x-pcd"},
    {"POST", "/v1/maps/{map}/scans", "application/x-ply"},
    {"POST", "/v1/maps/{map}/query/points", "application/json"},
    {"POST", "/v1/maps/{map}/query/points", "application/octet-stream"},
    {"POST", "/v1/maps/{map}/query/rays", "application/json"},
    {"POST", "/v1/maps/{map}/query/segments", "application/json"},
    {"GET", "/v1/maps/{map}/voxels", ""},
    {"GET", "/v1/maps/{map}/grid", ""},
    {"GET", "/v1/maps/{map}/octomap.bt", ""},
    {"GET", "/v1/maps/{map}/octomap.ot", ""},
    {"GET", "/v1/maps/{map}/cloud.pcd", ""},
    {"POST", "/v1/maps/{map}/octomap", "application/octet-stream"},
    {"GET", "/v1/maps/{map}/versions", ""},
    {"GET", "/v1/maps/{map}/diff", ""},
    {"POST", "/v1/maps/{map}/initial-guess", "application/octet-stream"},
    {"POST", "/v1/maps/{map}/initial-guess", "text/x-xyz"},
    {"GET", "/v1/maps/{map}/initial-guess", ""},
    {"GET", "/v1/maps/{map}/initial-guess/1", ""},
    {"DELETE", "/v1/maps/{map}/initial-guess/1", ""},
    {"POST", "/v1/maps/{map}/initial-guess/1/align", "application/json"},
    {"PUT", "/v1/maps/{map}/merge", "application/json"},
    {"GET", "/v1/maps/{map}/compare", ""},
    {"GET", "/v1/maps/{map}/sessions", ""},
    {"POST", "/v1/maps/{map}/query/points", ""},
    {"GET", "/v1/maps/{map}/sessions/s-000000000000/grid", ""},
};
constexpr size_t kRouteCount = sizeof(kRoutes) / sizeof(kRoutes[0]);

/// Index of the first route with this method, path and content type (make_seeds), or kRouteCount.
constexpr size_t RouteIndex(std::string_view method, std::string_view path, std::string_view content_type) {
  for (size_t i = 0; i < kRouteCount; ++i) {
    if (method == kRoutes[i].method && path == kRoutes[i].path && content_type == kRoutes[i].content_type)
      return i;
  }
  return kRouteCount;
}

}  // namespace mapfuse::fuzz
