// Strict parsing of the text the tools read: log lines, command-line values. Thread safe.
#pragma once

#include <array>
#include <cstdint>
#include <optional>
#include <stdexcept>
#include <string>
#include <string_view>
#include <vector>

namespace mapfuse::tools {

/// Bad input (a malformed log line, a missing file, a bad command-line value). The message names the
/// file and line where there is one: "intel.log:17: FLASER has 180 ranges but 12 fields follow".
class InputError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

/// The whitespace-separated fields of a line.
[[nodiscard]] std::vector<std::string_view> SplitFields(std::string_view line);

/// A finite decimal number (plain or exponent notation); nullopt otherwise (also for "nan", "inf",
/// trailing characters).
[[nodiscard]] std::optional<double> ParseDouble(std::string_view text);
/// A base-10 integer without trailing characters; nullopt otherwise.
[[nodiscard]] std::optional<int64_t> ParseInt(std::string_view text);

/// Seconds as written in logs ("1305031102.175304", "32.9068", "1.13486e+09") to integer nanoseconds.
/// Plain decimals are converted exactly (digits past the ninth decimal are truncated); exponent
/// notation goes through double. nullopt if not a finite number or out of the int64 range.
[[nodiscard]] std::optional<int64_t> ParseSecondsToNs(std::string_view text);

/// A point "x,y,z" (three finite numbers, no spaces). Throws InputError naming `what`.
[[nodiscard]] std::array<double, 3> ParseVec3(std::string_view text, std::string_view what = "point");

/// Where the server is: from "http://host:port[/prefix]" (also "ws://", or "host:port"). Port default 80.
struct ServerAddress {
  std::string host;
  std::string port;
  std::string base_path;  ///< "" or "/prefix", prepended to every request target
  /// Bearer token sent as `Authorization: Bearer <token>` (--token / MAPFUSE_TOKEN); empty: none.
  std::string token;
};
/// Throws InputError for another scheme (https is not supported) or a malformed URL.
[[nodiscard]] ServerAddress ParseServerUrl(std::string_view url);

}  // namespace mapfuse::tools
