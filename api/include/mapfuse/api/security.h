// Who may call the API and from where (issue 9): bearer tokens with scopes, the browser checks
// (Host allow-list, Origin, explicit Content-Type, CORS by allow-list) and per-client limits. The
// checks run inside api::Api (Handle, OpenStream, OpenEvents), so every transport gets them.
// docs/security.md describes the model; api/src/auth.cpp implements it.
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

namespace mapfuse::storage {
class Store;
}

namespace mapfuse::api {

struct SecurityOptions {
  /// Every route but GET /healthz needs `Authorization: Bearer <token>` (401 otherwise). The
  /// server turns it on when it listens beyond loopback (--auth auto) or when asked (--auth on).
  bool require_tokens = false;
  /// Host names accepted in the Host header besides localhost, *.localhost, 127.0.0.1, [::1], IP
  /// literals and single-label names (a DNS-rebinding page sends its own public, dotted name).
  /// "*" accepts every host.
  std::vector<std::string> allowed_hosts;
  /// Origins ("https://ops.example.com") allowed to make cross-origin unsafe requests, WebSocket
  /// upgrades and CORS requests. Same-origin requests and requests without Origin always pass.
  std::vector<std::string> allowed_origins;
  /// Request rate per token (token bucket): refill per second and bucket size; 0 rps = no limit.
  /// Applies to authenticated requests only (with auth off there is no token to count by).
  double rate_limit_rps = 200;
  double rate_limit_burst = 400;
  /// Streaming sessions one client may hold at once: per token, or per client address when auth
  /// is off. The server-wide cap (256) still applies. 0 = only the server-wide cap.
  size_t max_sessions_per_client = 32;
  /// How often tokens are re-read from the database, so a token created or revoked by another
  /// process (`mapfused token ...`) takes effect while serving. Revocations through the API take
  /// effect at once.
  double token_refresh_s = 1.0;
};

/// A token as created: `text` is the only copy of the secret and is shown once.
struct CreatedToken {
  int64_t id = 0;
  std::string name;
  std::string text;  ///< "mf_<id>_<43 base64url characters>"
  std::vector<std::string> scopes;
};

/// Checks scope strings ("map:read", "map:write:3", "map:admin", "server:admin"); throws
/// core::Error(kInvalidArgument, "invalid_scope") naming the first bad one. Thread safe.
[[nodiscard]] std::vector<std::string> ParseScopeList(const std::string& comma_separated);

/// Creates a token with a fresh 32-byte secret (RAND_bytes) and stores its SHA-256 only.
/// Throws core::Error "invalid_scope" / "invalid_name". Thread safe (the store serialises).
[[nodiscard]] CreatedToken CreateToken(storage::Store& store, const std::string& name,
                                       const std::vector<std::string>& scopes);

}  // namespace mapfuse::api
