// Tokens, scopes and the browser checks (issue 9). A token is "mf_<id>_<secret>": the id finds the
// row, the SHA-256 of the secret is compared in constant time with the stored one (the id is not
// secret, so looking it up leaks nothing). Only hashes are stored; the text is shown once.
#include "auth.h"

#include <arpa/inet.h>
#include <openssl/crypto.h>
#include <openssl/evp.h>
#include <openssl/rand.h>

#include <algorithm>
#include <cctype>
#include <charconv>
#include <cmath>
#include <cstdio>

#include "json_io.h"
#include "mapfuse/core/error.h"
#include "mapfuse/storage/store.h"

namespace mapfuse::api {
namespace {

using core::Error;
using core::ErrorCode;

constexpr char kTokenPrefix[] = "mf_";
constexpr size_t kSecretBytes = 32;
constexpr char kViewerCookie[] = "mapfuse_token";
/// Unknown token ids force a re-read of the table at most this often (new tokens from the CLI
/// work at once; a client guessing ids cannot turn every request into a query).
constexpr auto kForcedRefreshGap = std::chrono::milliseconds(100);
/// last_used_ms is written at most this often per token (a write per request would cost an fsync).
constexpr int64_t kTouchEveryMs = 60'000;

int64_t NowMs() {
  using namespace std::chrono;
  return duration_cast<milliseconds>(system_clock::now().time_since_epoch()).count();
}

std::string Lower(std::string s) {
  for (char& c : s) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return s;
}

std::string Trim(const std::string& s) {
  const size_t begin = s.find_first_not_of(" \t");
  if (begin == std::string::npos) return {};
  return s.substr(begin, s.find_last_not_of(" \t") - begin + 1);
}

std::string Sha256(const std::string& data) {
  unsigned char digest[EVP_MAX_MD_SIZE];
  unsigned int size = 0;
  if (EVP_Digest(data.data(), data.size(), digest, &size, EVP_sha256(), nullptr) != 1 || size != 32) {
    throw Error(ErrorCode::kInternal, "internal", "SHA-256 failed");
  }
  return std::string(reinterpret_cast<const char*>(digest), size);
}

std::string Hex(const std::string& bytes) {
  static constexpr char kDigits[] = "0123456789abcdef";
  std::string out;
  out.reserve(bytes.size() * 2);
  for (unsigned char c : bytes) {
    out.push_back(kDigits[c >> 4]);
    out.push_back(kDigits[c & 15]);
  }
  return out;
}

std::optional<std::string> Unhex(const std::string& hex) {
  if (hex.size() % 2 != 0) return std::nullopt;
  std::string out(hex.size() / 2, '\0');
  for (size_t i = 0; i < out.size(); ++i) {
    unsigned value = 0;
    auto [ptr, ec] = std::from_chars(hex.data() + 2 * i, hex.data() + 2 * i + 2, value, 16);
    if (ec != std::errc() || ptr != hex.data() + 2 * i + 2) return std::nullopt;
    out[i] = static_cast<char>(value);
  }
  return out;
}

std::string Base64Url(const unsigned char* data, size_t size) {
  static constexpr char kAlphabet[] = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789-_";
  std::string out;
  uint32_t buffer = 0;
  int bits = 0;
  for (size_t i = 0; i < size; ++i) {
    buffer = (buffer << 8) | data[i];
    bits += 8;
    while (bits >= 6) {
      bits -= 6;
      out.push_back(kAlphabet[(buffer >> bits) & 63]);
    }
  }
  if (bits > 0) out.push_back(kAlphabet[(buffer << (6 - bits)) & 63]);
  return out;
}

bool IsBase64Url(const std::string& s) {
  return !s.empty() && std::all_of(s.begin(), s.end(), [](unsigned char c) {
    return std::isalnum(c) != 0 || c == '-' || c == '_';
  });
}

/// "mf_<id>_<secret>" -> (id, secret); nullopt when it is not of that form.
std::optional<std::pair<int64_t, std::string>> SplitToken(const std::string& text) {
  if (text.size() > 200 || text.rfind(kTokenPrefix, 0) != 0) return std::nullopt;
  const size_t underscore = text.find('_', 3);
  if (underscore == std::string::npos) return std::nullopt;
  int64_t id = 0;
  const char* begin = text.data() + 3;
  const char* end = text.data() + underscore;
  auto [ptr, ec] = std::from_chars(begin, end, id);
  if (begin == end || ec != std::errc() || ptr != end || id <= 0) return std::nullopt;
  std::string secret = text.substr(underscore + 1);
  if (!IsBase64Url(secret)) return std::nullopt;
  return std::make_pair(id, std::move(secret));
}

std::optional<int64_t> ParsePositive(const std::string& text) {
  int64_t value = 0;
  auto [ptr, ec] = std::from_chars(text.data(), text.data() + text.size(), value);
  if (text.empty() || ec != std::errc() || ptr != text.data() + text.size() || value <= 0)
    return std::nullopt;
  return value;
}

std::optional<Access> AccessOf(const std::string& level) {
  if (level == "read") return Access::kRead;
  if (level == "write") return Access::kWrite;
  if (level == "admin") return Access::kAdmin;
  return std::nullopt;
}

std::vector<Grant> GrantsOf(const std::string& scopes_json) {
  std::vector<Grant> grants;
  const json scopes = json::parse(scopes_json, nullptr, false);
  if (!scopes.is_array()) return grants;  // unreadable: grants nothing
  for (const json& scope : scopes) {
    if (!scope.is_string()) continue;
    if (auto grant = ParseGrant(scope.get<std::string>())) grants.push_back(*grant);
  }
  return grants;
}

Response Refusal(int status, const std::string& code, const std::string& message) {
  return JsonResponse(status, {{"error", {{"code", code}, {"message", message}}}});
}

Response Unauthorized(const std::string& message, bool invalid_token) {
  Response r = Refusal(401, "unauthorized", message);
  r.headers.emplace_back("WWW-Authenticate", invalid_token
                                                 ? "Bearer realm=\"mapfuse\", error=\"invalid_token\""
                                                 : "Bearer realm=\"mapfuse\"");
  return r;
}

/// The host part of a Host header or an origin's authority, lower-case, without port or final dot:
/// "LocalHost:8080" -> "localhost", "[::1]:80" -> "[::1]".
std::string HostName(const std::string& authority) {
  std::string host = Lower(Trim(authority));
  if (!host.empty() && host.front() == '[') {
    const size_t close = host.find(']');
    host = close == std::string::npos ? host : host.substr(0, close + 1);
  } else if (const size_t colon = host.find(':');
             colon != std::string::npos && host.find(':', colon + 1) == std::string::npos) {
    host.resize(colon);
  }
  while (!host.empty() && host.back() == '.') host.pop_back();
  return host;
}

bool IsIpLiteral(const std::string& host) {
  unsigned char scratch[16];
  if (inet_pton(AF_INET, host.c_str(), scratch) == 1) return true;
  if (host.size() > 2 && host.front() == '[' && host.back() == ']') {
    return inet_pton(AF_INET6, host.substr(1, host.size() - 2).c_str(), scratch) == 1;
  }
  return false;
}

/// "http://a:80" and "http://a" name the same origin; so do "https://a:443" and "https://a".
std::string NormalOrigin(const std::string& origin) {
  std::string o = Lower(Trim(origin));
  while (!o.empty() && o.back() == '/') o.pop_back();
  if (o.rfind("http://", 0) == 0 && o.size() > 3 && o.ends_with(":80")) o.resize(o.size() - 3);
  if (o.rfind("https://", 0) == 0 && o.size() > 4 && o.ends_with(":443")) o.resize(o.size() - 4);
  return o;
}

/// Same origin: the Origin's authority is the Host the browser sent (with default ports dropped).
bool SameOrigin(const std::string& origin, const std::string& host_header) {
  const std::string o = NormalOrigin(origin);
  const size_t scheme = o.find("://");
  if (scheme == std::string::npos || host_header.empty()) return false;
  std::string host = Lower(Trim(host_header));
  const std::string authority = o.substr(scheme + 3);
  if (authority == host) return true;
  // Host may carry the default port the Origin leaves out.
  const bool https = o.rfind("https://", 0) == 0;
  return host == authority + (https ? ":443" : ":80");
}

bool IsUnsafeMethod(const std::string& method) {
  return method == "POST" || method == "PUT" || method == "PATCH" || method == "DELETE";
}

std::string CookieValue(const std::string& header, const std::string& name) {
  size_t start = 0;
  while (start < header.size()) {
    size_t end = header.find(';', start);
    if (end == std::string::npos) end = header.size();
    const std::string part = Trim(header.substr(start, end - start));
    if (part.size() > name.size() && part.compare(0, name.size(), name) == 0 && part[name.size()] == '=') {
      return part.substr(name.size() + 1);
    }
    start = end + 1;
  }
  return {};
}

std::string QueryToken(const Request& request) {
  if (auto it = request.query.find("access_token"); it != request.query.end()) return it->second;
  return {};
}

std::string ViewerQueryToken(const Request& request) {
  std::string text = QueryToken(request);
  if (text.empty()) {
    if (auto it = request.query.find("token"); it != request.query.end()) text = it->second;
  }
  return text;
}

json TokenJson(const storage::TokenRecord& record) {
  json scopes = json::parse(record.scopes_json, nullptr, false);
  if (scopes.is_discarded()) scopes = json::array();
  return {{"id", record.id},
          {"name", record.name},
          {"scopes", scopes},
          {"created_ms", record.created_ms},
          {"last_used_ms", record.last_used_ms ? json(*record.last_used_ms) : json(nullptr)},
          {"revoked", record.revoked}};
}

}  // namespace

std::optional<Grant> ParseGrant(const std::string& scope) {
  Grant grant;
  if (scope == "server:admin") {
    grant.server_admin = true;
    return grant;
  }
  if (scope.rfind("map:", 0) != 0) return std::nullopt;
  const std::string rest = scope.substr(4);
  const size_t colon = rest.find(':');
  const auto level = AccessOf(rest.substr(0, colon));
  if (!level) return std::nullopt;
  grant.level = *level;
  if (colon != std::string::npos) {
    const auto id = ParsePositive(rest.substr(colon + 1));
    if (!id) return std::nullopt;
    grant.map_id = *id;
  }
  return grant;
}

bool Principal::Allows(const std::string& scope, int64_t map_id) const {
  if (auth_off || scope == "public" || scope == "authenticated") return true;
  for (const Grant& g : grants) {
    if (g.server_admin) return true;
  }
  if (scope.rfind("map:", 0) != 0) return false;  // server:admin, or unknown: only server:admin
  const auto needed = AccessOf(scope.substr(4));
  if (!needed) return false;
  for (const Grant& g : grants) {
    if (g.level >= *needed && (g.map_id == 0 || (map_id != 0 && g.map_id == map_id))) return true;
  }
  return false;
}

std::vector<std::string> ParseScopeList(const std::string& comma_separated) {
  std::vector<std::string> scopes;
  size_t start = 0;
  while (start <= comma_separated.size()) {
    size_t comma = comma_separated.find(',', start);
    if (comma == std::string::npos) comma = comma_separated.size();
    const std::string scope = Trim(comma_separated.substr(start, comma - start));
    if (!ParseGrant(scope)) {
      core::ThrowInvalid("invalid_scope", "'" + scope +
                                              "' is not a scope: use map:read, map:write, map:admin (each "
                                              "optionally :<map id>) or server:admin");
    }
    if (std::find(scopes.begin(), scopes.end(), scope) == scopes.end()) scopes.push_back(scope);
    start = comma + 1;
  }
  return scopes;
}

CreatedToken CreateToken(storage::Store& store, const std::string& name,
                         const std::vector<std::string>& scopes) {
  if (name.empty() || name.size() > 200)
    core::ThrowInvalid("invalid_name", "a token name must have 1 to 200 bytes");
  for (unsigned char c : name) {
    if (c < 0x20 || c == 0x7f)
      core::ThrowInvalid("invalid_name", "a token name must not contain control characters");
  }
  if (scopes.empty()) core::ThrowInvalid("invalid_scope", "a token needs at least one scope");
  for (const std::string& scope : scopes) {
    if (!ParseGrant(scope)) core::ThrowInvalid("invalid_scope", "'" + scope + "' is not a scope");
  }
  unsigned char secret_bytes[kSecretBytes];
  if (RAND_bytes(secret_bytes, sizeof secret_bytes) != 1) {
    throw Error(ErrorCode::kInternal, "internal", "no random bytes for a token secret");
  }
  const std::string secret = Base64Url(secret_bytes, sizeof secret_bytes);
  OPENSSL_cleanse(secret_bytes, sizeof secret_bytes);
  const storage::TokenRecord record = store.AddToken(name, Hex(Sha256(secret)), json(scopes).dump());
  return {record.id, record.name, kTokenPrefix + std::to_string(record.id) + "_" + secret, scopes};
}

Guard::Guard(storage::Store& store, SecurityOptions options) : store_(store), options_(std::move(options)) {
  if (options_.require_tokens) {
    std::lock_guard lock(refresh_mutex_);
    Reload();  // a database that cannot be read fails the start, not the first request
  }
}

void Guard::Reload() {
  std::vector<std::pair<int64_t, int64_t>> touches;
  {
    std::lock_guard lock(rate_mutex_);
    touches.assign(pending_touch_.begin(), pending_touch_.end());
    pending_touch_.clear();
  }
  try {
    store_.TouchTokens(touches);
  } catch (const std::exception&) {
    // last_used_ms is informational: a full or locked disk must not refuse requests
  }
  std::map<int64_t, CachedToken> fresh;
  for (const storage::TokenRecord& record : store_.ListTokens()) {
    auto hash = Unhex(record.hash_hex);
    if (!hash || hash->size() != 32) continue;  // a damaged row admits nobody
    fresh[record.id] = {std::move(*hash), GrantsOf(record.scopes_json), record.revoked};
  }
  std::unique_lock lock(cache_mutex_);
  tokens_.swap(fresh);
  refreshed_at_ = std::chrono::steady_clock::now();
}

void Guard::Refresh(bool force) {
  const auto now = std::chrono::steady_clock::now();
  {
    std::shared_lock lock(cache_mutex_);
    const auto age = now - refreshed_at_;
    if (force ? age < kForcedRefreshGap : age < std::chrono::duration<double>(options_.token_refresh_s))
      return;
  }
  std::unique_lock refresh(refresh_mutex_, std::try_to_lock);
  if (!refresh.owns_lock()) return;  // another request is refreshing: use the cache as it is
  try {
    Reload();
  } catch (const std::exception& e) {
    // Keep the cache (revocations already applied stay applied); try again on the next request.
    std::fprintf(stderr, "mapfused: cannot re-read tokens: %s\n", e.what());
  }
}

Guard::Verdict Guard::Authorize(const Request& request, const std::string& scope, int64_t map_id,
                                TokenSources sources) {
  Verdict verdict;
  Principal& p = verdict.principal;
  p.key = "addr:" + request.remote;
  if (scope == "public" || !options_.require_tokens) return verdict;

  std::string text;
  const std::string authorization = Trim(request.Header("authorization"));
  if (!authorization.empty()) {
    if (authorization.size() < 7 || Lower(authorization.substr(0, 7)) != "bearer ") {
      verdict.rejection = Unauthorized("the Authorization header must be 'Bearer <token>'", true);
      return verdict;
    }
    text = Trim(authorization.substr(7));
  } else if (sources == TokenSources::kHeaderOrQuery) {
    text = QueryToken(request);
  } else if (sources == TokenSources::kStaticFile) {
    text = ViewerQueryToken(request);
    if (text.empty()) text = CookieValue(request.Header("cookie"), kViewerCookie);
  }
  if (text.empty()) {
    verdict.rejection = Unauthorized("a bearer token is required (Authorization: Bearer <token>)", false);
    return verdict;
  }
  const auto parts = SplitToken(text);
  if (!parts) {
    verdict.rejection = Unauthorized("the token is malformed", true);
    return verdict;
  }
  const auto& [id, secret] = *parts;
  const std::string hash = Sha256(secret);
  Refresh(false);
  bool found = false;
  for (int attempt = 0; attempt < 2 && !found; ++attempt) {
    if (attempt == 1) Refresh(true);  // perhaps created a moment ago by `mapfused token create`
    std::shared_lock lock(cache_mutex_);
    auto it = tokens_.find(id);
    if (it == tokens_.end()) continue;
    found = true;
    const CachedToken& token = it->second;
    if (CRYPTO_memcmp(token.hash.data(), hash.data(), hash.size()) != 0 || token.revoked) {
      verdict.rejection = Unauthorized("the token is unknown or revoked", true);
      return verdict;
    }
    p.grants = token.grants;
  }
  if (!found) {
    verdict.rejection = Unauthorized("the token is unknown or revoked", true);
    return verdict;
  }
  p.key = "token:" + std::to_string(id);
  p.token_id = id;
  p.auth_off = false;
  if (!p.Allows(scope, map_id)) {
    verdict.rejection =
        Refusal(403, "forbidden",
                "the token lacks the scope " + scope +
                    (map_id > 0 ? " on map " + std::to_string(map_id) : std::string(" on all maps")));
    return verdict;
  }
  verdict.rejection = TakeRate(p.key);
  if (!verdict.rejection) {
    const int64_t now = NowMs();
    std::lock_guard lock(rate_mutex_);
    int64_t& touched = touched_ms_[id];
    if (now - touched >= kTouchEveryMs) {
      touched = now;
      pending_touch_[id] = now;
    }
  }
  return verdict;
}

std::optional<Response> Guard::TakeRate(const std::string& key) {
  if (!(options_.rate_limit_rps > 0)) return std::nullopt;
  const auto now = std::chrono::steady_clock::now();
  const double burst = std::max(1.0, options_.rate_limit_burst);
  std::lock_guard lock(rate_mutex_);
  auto [it, inserted] = buckets_.try_emplace(key, Bucket{burst, now});
  Bucket& b = it->second;
  const double elapsed_s = std::chrono::duration<double>(now - b.updated).count();
  b.tokens = std::min(burst, b.tokens + elapsed_s * options_.rate_limit_rps);
  b.updated = now;
  if (b.tokens >= 1.0) {
    b.tokens -= 1.0;
    return std::nullopt;
  }
  const double wait_s = (1.0 - b.tokens) / options_.rate_limit_rps;
  Response r = Refusal(429, "rate_limited",
                       "more than " + std::to_string(static_cast<int64_t>(options_.rate_limit_rps)) +
                           " requests per second (burst " + std::to_string(static_cast<int64_t>(burst)) +
                           ") with this token; retry later");
  r.headers.emplace_back("Retry-After",
                         std::to_string(std::max<int64_t>(1, static_cast<int64_t>(std::ceil(wait_s)))));
  return r;
}

bool Guard::HostAllowed(const std::string& host_header) const {
  if (host_header.empty()) return true;                          // HTTP/1.0 clients; every browser sends Host
  if (host_header.find(',') != std::string::npos) return false;  // two Host fields (RFC 7230 5.4: 400)
  const std::string host = HostName(host_header);
  if (host == "localhost" || host == "127.0.0.1" || host == "[::1]" || IsIpLiteral(host)) return true;
  // A rebinding page needs a name its author controls in public DNS, so with a dot: single-label
  // names ("mapserver", resolved by /etc/hosts or the search domain) and *.localhost pass.
  if (host.find('.') == std::string::npos || host.ends_with(".localhost")) return true;
  for (const std::string& allowed : options_.allowed_hosts) {
    if (allowed == "*" || HostName(allowed) == host) return true;
  }
  return false;
}

bool Guard::OriginAllowed(const std::string& origin) const {
  const std::string o = NormalOrigin(origin);
  for (const std::string& allowed : options_.allowed_origins) {
    if (allowed == "*" || NormalOrigin(allowed) == o) return true;
  }
  return false;
}

std::optional<Response> Guard::CheckBrowser(const Request& request, bool upgrade) const {
  const std::string host = request.Header("host");
  if (!HostAllowed(host)) {
    return Refusal(
        403, "host_not_allowed",
        "Host '" + HostName(host) + "' is not allowed (DNS rebinding guard); add it with --allowed-host");
  }
  const std::string origin = request.Header("origin");
  if (request.method == "OPTIONS" && !origin.empty()) {
    if (!OriginAllowed(origin) && !SameOrigin(origin, host)) {
      return Refusal(403, "origin_not_allowed",
                     "cross-origin requests from '" + origin + "' are not allowed");
    }
    Response r;
    r.status = 204;
    r.content_type.clear();
    r.headers.emplace_back("Access-Control-Allow-Origin", origin);
    r.headers.emplace_back("Access-Control-Allow-Methods", "GET, HEAD, POST, PUT, PATCH, DELETE");
    r.headers.emplace_back("Access-Control-Allow-Headers", "Authorization, Content-Type, Last-Event-ID");
    r.headers.emplace_back("Access-Control-Max-Age", "600");
    r.headers.emplace_back("Vary", "Origin");
    return r;
  }
  if ((upgrade || IsUnsafeMethod(request.method)) && !origin.empty() && !SameOrigin(origin, host) &&
      !OriginAllowed(origin)) {
    return Refusal(403, "origin_not_allowed",
                   "Origin '" + origin + "' may not " + (upgrade ? "open a stream" : "change maps") +
                       " here; add it with --allowed-origin");
  }
  if (!request.body.empty() && Trim(request.Header("content-type")).empty()) {
    return Refusal(415, "content_type_required", "a request with a body must say its Content-Type");
  }
  return std::nullopt;
}

void Guard::AddCorsHeaders(const Request& request, Response& response) const {
  const std::string origin = request.Header("origin");
  if (origin.empty() || !OriginAllowed(origin)) return;
  for (const auto& [name, value] : response.headers) {
    if (name == "Access-Control-Allow-Origin") return;  // a preflight answer has them already
  }
  response.headers.emplace_back("Access-Control-Allow-Origin", origin);
  response.headers.emplace_back("Vary", "Origin");
  response.headers.emplace_back(
      "Access-Control-Expose-Headers",
      "X-Mapfuse-Version, X-Mapfuse-From, X-Mapfuse-To, X-Mapfuse-Changes, Location, "
      "Retry-After, WWW-Authenticate");
}

std::optional<std::string> Guard::ViewerCookie(const Request& request) const {
  if (!options_.require_tokens) return std::nullopt;
  const std::string text = ViewerQueryToken(request);
  if (text.empty() || !SplitToken(text)) return std::nullopt;
  return std::string(kViewerCookie) + "=" + text + "; Path=/; HttpOnly; SameSite=Strict";
}

Response Guard::CreateTokenRoute(const Request& request) {
  const json body = ParseJsonObject(request);
  RejectUnknownKeys(body, {"name", "scopes"}, "token");
  const json* name = Member(body, "name");
  if (name == nullptr || !name->is_string()) core::ThrowInvalid("invalid_name", "name must be a string");
  const json* scopes = Member(body, "scopes");
  if (scopes == nullptr || !scopes->is_array())
    core::ThrowInvalid("invalid_scope", "scopes must be an array of strings");
  std::vector<std::string> list;
  for (const json& s : *scopes) {
    if (!s.is_string()) core::ThrowInvalid("invalid_scope", "scopes must be an array of strings");
    list.push_back(s.get<std::string>());
  }
  const CreatedToken created = CreateToken(store_, name->get<std::string>(), list);
  {
    // Usable at once, without waiting for the next re-read of the table.
    std::vector<Grant> grants;
    for (const std::string& scope : created.scopes) grants.push_back(*ParseGrant(scope));
    const std::string secret = created.text.substr(created.text.find('_', 3) + 1);
    std::unique_lock lock(cache_mutex_);
    tokens_[created.id] = {Sha256(secret), std::move(grants), false};
  }
  Response r = JsonResponse(
      201, {{"id", created.id}, {"name", created.name}, {"scopes", created.scopes}, {"token", created.text}});
  r.headers.emplace_back("Cache-Control", "no-store");
  return r;
}

Response Guard::ListTokensRoute() {
  json list = json::array();
  for (const auto& record : store_.ListTokens()) list.push_back(TokenJson(record));
  return JsonResponse(200, {{"tokens", list}});
}

Response Guard::RevokeTokenRoute(const Request& request) {
  const std::vector<std::string> segments = SplitPath(request.path);
  const auto id = segments.size() == 3 ? ParsePositive(segments[2]) : std::nullopt;
  if (!id) throw Error(ErrorCode::kNotFound, "token_not_found", "token '" + segments.back() + "' not found");
  const storage::TokenRecord record = store_.RevokeToken(*id);
  {
    std::unique_lock lock(cache_mutex_);
    if (auto it = tokens_.find(*id); it != tokens_.end())
      it->second.revoked = true;  // at once, not at the next refresh
  }
  return JsonResponse(200, TokenJson(record));
}

}  // namespace mapfuse::api
