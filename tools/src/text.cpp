#include "mapfuse/tools/text.h"

#include <charconv>
#include <cmath>
#include <limits>

namespace mapfuse::tools {

std::vector<std::string_view> SplitFields(std::string_view line) {
  std::vector<std::string_view> fields;
  size_t i = 0;
  while (i < line.size()) {
    while (i < line.size() && (line[i] == ' ' || line[i] == '\t' || line[i] == '\r' || line[i] == '\n')) ++i;
    const size_t start = i;
    while (i < line.size() && !(line[i] == ' ' || line[i] == '\t' || line[i] == '\r' || line[i] == '\n')) ++i;
    if (i > start) fields.push_back(line.substr(start, i - start));
  }
  return fields;
}

std::optional<double> ParseDouble(std::string_view text) {
  if (!text.empty() && text.front() == '+') text.remove_prefix(1);
  if (text.empty()) return std::nullopt;
  double value = 0;
  const auto [end, ec] = std::from_chars(text.data(), text.data() + text.size(), value);
  if (ec != std::errc() || end != text.data() + text.size() || !std::isfinite(value)) return std::nullopt;
  return value;
}

std::optional<int64_t> ParseInt(std::string_view text) {
  if (!text.empty() && text.front() == '+') text.remove_prefix(1);
  if (text.empty()) return std::nullopt;
  int64_t value = 0;
  const auto [end, ec] = std::from_chars(text.data(), text.data() + text.size(), value);
  if (ec != std::errc() || end != text.data() + text.size()) return std::nullopt;
  return value;
}

std::optional<int64_t> ParseSecondsToNs(std::string_view text) {
  const bool exponent = text.find_first_of("eE") != std::string_view::npos;
  if (exponent) {
    const std::optional<double> s = ParseDouble(text);
    if (!s || std::fabs(*s) > 9.2e9) return std::nullopt;
    return static_cast<int64_t>(std::llround(*s * 1e9));
  }
  // Exact: integer part and up to nine decimals.
  bool negative = false;
  if (!text.empty() && (text.front() == '-' || text.front() == '+')) {
    negative = text.front() == '-';
    text.remove_prefix(1);
  }
  const size_t dot = text.find('.');
  const std::string_view whole = text.substr(0, dot);
  std::string_view fraction = dot == std::string_view::npos ? std::string_view() : text.substr(dot + 1);
  if (whole.empty() && fraction.empty()) return std::nullopt;
  for (char c : whole) {
    if (c < '0' || c > '9') return std::nullopt;
  }
  for (char c : fraction) {
    if (c < '0' || c > '9') return std::nullopt;
  }
  int64_t seconds = 0;
  for (char c : whole) {
    if (seconds > (std::numeric_limits<int64_t>::max() / 1'000'000'000 - 9) / 10) return std::nullopt;
    seconds = seconds * 10 + (c - '0');
  }
  int64_t nanos = 0;
  for (size_t i = 0; i < 9; ++i) nanos = nanos * 10 + (i < fraction.size() ? fraction[i] - '0' : 0);
  const int64_t total = seconds * 1'000'000'000 + nanos;
  return negative ? -total : total;
}

std::array<double, 3> ParseVec3(std::string_view text, std::string_view what) {
  std::array<double, 3> v{};
  size_t start = 0;
  for (size_t i = 0; i < 3; ++i) {
    const size_t comma = text.find(',', start);
    if ((i < 2) == (comma == std::string_view::npos)) {
      throw InputError(std::string(what) + " '" + std::string(text) + "' is not x,y,z");
    }
    const std::string_view part = text.substr(start, i < 2 ? comma - start : std::string_view::npos);
    const std::optional<double> value = ParseDouble(part);
    if (!value)
      throw InputError(std::string(what) + " '" + std::string(text) + "' has a bad number '" +
                       std::string(part) + "'");
    v[i] = *value;
    start = comma + 1;
  }
  return v;
}

ServerAddress ParseServerUrl(std::string_view url) {
  std::string_view rest = url;
  const size_t scheme_end = rest.find("://");
  if (scheme_end != std::string_view::npos) {
    const std::string_view scheme = rest.substr(0, scheme_end);
    if (scheme != "http" && scheme != "ws") {
      throw InputError("server URL '" + std::string(url) + "': only http:// (and ws://) are supported");
    }
    rest.remove_prefix(scheme_end + 3);
  }
  const size_t slash = rest.find('/');
  std::string_view authority = rest.substr(0, slash);
  ServerAddress address;
  if (slash != std::string_view::npos) {
    address.base_path = std::string(rest.substr(slash));
    while (!address.base_path.empty() && address.base_path.back() == '/') address.base_path.pop_back();
  }
  std::string_view port = "80";
  if (!authority.empty() && authority.front() == '[') {  // [IPv6]:port
    const size_t close = authority.find(']');
    if (close == std::string_view::npos)
      throw InputError("server URL '" + std::string(url) + "': unclosed '['");
    address.host = std::string(authority.substr(1, close - 1));
    if (close + 1 < authority.size()) {
      if (authority[close + 1] != ':') throw InputError("server URL '" + std::string(url) + "': bad port");
      port = authority.substr(close + 2);
    }
  } else {
    const size_t colon = authority.rfind(':');
    address.host = std::string(authority.substr(0, colon));
    if (colon != std::string_view::npos) port = authority.substr(colon + 1);
  }
  const std::optional<int64_t> port_number = ParseInt(port);
  if (address.host.empty() || !port_number || *port_number < 1 || *port_number > 65535) {
    throw InputError("server URL '" + std::string(url) + "' is not http://host:port");
  }
  address.port = std::to_string(*port_number);
  return address;
}

}  // namespace mapfuse::tools
