// Protocol-neutral errors. The API maps ErrorCode to HTTP status / WebSocket close codes at the edge.
#pragma once

#include <stdexcept>
#include <string>
#include <string_view>

namespace mapfuse::core {

/// Category of a failure; decides the transport status, never shown to clients as a number.
enum class ErrorCode {
  kInvalidArgument,       ///< malformed or out-of-range input (HTTP 400)
  kNotFound,              ///< unknown map, version, route (HTTP 404)
  kMethodNotAllowed,      ///< known route, wrong method (HTTP 405)
  kConflict,              ///< state conflict, e.g. a stale version precondition (HTTP 409)
  kPayloadTooLarge,       ///< body or batch over a configured limit (HTTP 413)
  kUnsupportedMediaType,  ///< unknown content type (HTTP 415)
  kUnprocessable,         ///< well-formed but over a per-map budget or semantically refused (HTTP 422)
  kTooManyRequests,       ///< a rate or concurrency limit of the client (HTTP 429)
  kUnavailable,           ///< the resource cannot serve now: quarantined map, shutting down (HTTP 503)
  kInsufficientStorage,   ///< the disk is full; nothing was changed (HTTP 507)
  kUnauthorized,          ///< missing or bad credentials (HTTP 401)
  kForbidden,             ///< credentials lack the scope (HTTP 403)
  kStorage,               ///< the store failed; nothing was acknowledged (HTTP 500)
  kInternal,              ///< a bug (HTTP 500)
};

/// A typed failure with a stable machine-readable reason (e.g. "map_not_found") for clients and a
/// human message. `detail` is for logs only and never sent to clients.
class Error : public std::runtime_error {
 public:
  Error(ErrorCode code, std::string reason, std::string message, std::string detail = {})
      : std::runtime_error(message), code_(code), reason_(std::move(reason)), detail_(std::move(detail)) {}

  [[nodiscard]] ErrorCode code() const noexcept { return code_; }
  /// Stable snake_case reason, part of the public API contract.
  [[nodiscard]] const std::string& reason() const noexcept { return reason_; }
  /// Internal detail for logs (may include SQLite extended codes, paths...).
  [[nodiscard]] const std::string& detail() const noexcept { return detail_; }

 private:
  ErrorCode code_;
  std::string reason_;
  std::string detail_;
};

/// Shorthand for the most common failure: bad input.
[[noreturn]] inline void ThrowInvalid(std::string reason, std::string message) {
  throw Error(ErrorCode::kInvalidArgument, std::move(reason), std::move(message));
}

}  // namespace mapfuse::core
