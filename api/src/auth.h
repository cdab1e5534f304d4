// Private: the API's gate (issue 9). One Guard per Api checks, for every request, the browser rules
// (Host allow-list, Origin, explicit Content-Type, CORS preflight), then the bearer token and its
// scopes, then the per-token request rate. Tokens are cached in memory (hash, scopes, revoked) and
// re-read from the store every SecurityOptions::token_refresh_s, so a check costs no SQL.
#pragma once

#include <chrono>
#include <cstdint>
#include <map>
#include <mutex>
#include <optional>
#include <shared_mutex>
#include <string>
#include <vector>

#include "mapfuse/api/http.h"
#include "mapfuse/api/security.h"

namespace mapfuse::storage {
class Store;
}

namespace mapfuse::api {

/// Levels of map access; each includes the ones below it.
enum class Access { kRead = 1, kWrite = 2, kAdmin = 3 };

/// One parsed scope: "map:<level>[:<map id>]" or "server:admin" (which includes every map scope).
struct Grant {
  bool server_admin = false;
  Access level = Access::kRead;
  int64_t map_id = 0;  ///< 0: every map
};

/// Parses one scope string; nullopt if it is not one.
[[nodiscard]] std::optional<Grant> ParseGrant(const std::string& scope);

/// Who made a request, as the limits and logs see it.
struct Principal {
  std::string key;       ///< "token:<id>", or "addr:<ip>" when auth is off: what limits count by
  int64_t token_id = 0;  ///< 0 when auth is off
  std::vector<Grant> grants;
  bool auth_off = true;  ///< no token needed: everything is allowed

  /// True if the principal holds `scope` ("map:read"...) on `map_id` (0: on every map).
  [[nodiscard]] bool Allows(const std::string& scope, int64_t map_id) const;
  /// The label for logs and metrics: "token:3" or "-" with auth off.
  [[nodiscard]] std::string Label() const { return auth_off ? "-" : key; }
};

/// Where a request may carry its token. Headers always; `?access_token=` only where a browser
/// cannot send headers (EventSource, the viewer's page); the viewer cookie only for static files.
enum class TokenSources { kHeader, kHeaderOrQuery, kStaticFile };

/// Thread safe: every method may be called from any thread at once.
class Guard {
 public:
  Guard(storage::Store& store, SecurityOptions options);

  [[nodiscard]] const SecurityOptions& options() const { return options_; }

  /// The browser rules: the Host allow-list (403 host_not_allowed), the Origin of unsafe methods
  /// and upgrades (403 origin_not_allowed), a Content-Type on every body (415
  /// content_type_required), and CORS preflights (OPTIONS with Origin), answered here. nullopt:
  /// the request may go on.
  [[nodiscard]] std::optional<Response> CheckBrowser(const Request& request, bool upgrade) const;

  struct Verdict {
    std::optional<Response> rejection;  ///< 401 / 403 / 429 to send instead
    Principal principal;
  };
  /// Authenticates and authorises a request for `scope` ("public", "authenticated", "map:read",
  /// "map:write", "map:admin", "server:admin") on `map_id` (0: not a map's route), then takes one
  /// unit of the token's request rate.
  [[nodiscard]] Verdict Authorize(const Request& request, const std::string& scope, int64_t map_id,
                                  TokenSources sources);

  /// Adds Access-Control-Allow-Origin (and Vary, Expose-Headers) for an allowed Origin.
  void AddCorsHeaders(const Request& request, Response& response) const;

  /// A cookie carrying the token for the viewer's own files, set when its page was opened with
  /// `?token=` (or `?access_token=`) and auth is on: the browser sends no header for <script>.
  [[nodiscard]] std::optional<std::string> ViewerCookie(const Request& request) const;

  /// The token admin routes (server:admin): POST /v1/tokens, GET /v1/tokens, DELETE /v1/tokens/{id}.
  Response CreateTokenRoute(const Request& request);
  Response ListTokensRoute();
  Response RevokeTokenRoute(const Request& request);

 private:
  struct CachedToken {
    std::string hash;  // 32 raw bytes
    std::vector<Grant> grants;
    bool revoked = false;
  };
  struct Bucket {
    double tokens = 0;
    std::chrono::steady_clock::time_point updated;
  };

  void Refresh(bool force);
  void Reload();  // cache_mutex_ not held; refresh_mutex_ held
  std::optional<Response> TakeRate(const std::string& key);
  bool HostAllowed(const std::string& host_header) const;
  bool OriginAllowed(const std::string& origin) const;

  storage::Store& store_;
  const SecurityOptions options_;

  std::mutex refresh_mutex_;  // one refresh at a time; held while reading the store
  std::shared_mutex cache_mutex_;
  std::map<int64_t, CachedToken> tokens_;
  std::chrono::steady_clock::time_point refreshed_at_{};

  std::mutex rate_mutex_;  // guards the three below
  std::map<std::string, Bucket> buckets_;
  std::map<int64_t, int64_t> touched_ms_;     // token id -> last use recorded for the store (ms)
  std::map<int64_t, int64_t> pending_touch_;  // token id -> last use not yet written (ms)
};

}  // namespace mapfuse::api
