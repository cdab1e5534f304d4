// Issue 9: bearer tokens and scopes on every route, the stream upgrade and the event feed; the
// token CLI; the browser checks (Host allow-list, Origin, Content-Type, CORS) and the per-client
// limits (request rate, streaming sessions). Every case runs against a real mapfused.
#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <set>
#include <thread>

#include "stream_fixture.h"

namespace mapfuse::e2e {
namespace {

constexpr double kResolution = 0.1;
constexpr char kEvilOrigin[] = "http://evil.example.com";
constexpr char kAllowedOrigin[] = "https://ops.example.com";

struct CliResult {
  int exit_code = -1;
  std::string out;  // stdout only
};

/// Runs `mapfused token <args>` and captures its stdout.
CliResult TokenCli(const std::string& args) {
  const std::string command = std::string(MAPFUSE_MAPFUSED_PATH) + " token " + args + " 2>/dev/null";
  CliResult result;
  FILE* pipe = ::popen(command.c_str(), "r");
  if (pipe == nullptr) return result;
  char buffer[4096];
  size_t n;
  while ((n = std::fread(buffer, 1, sizeof buffer, pipe)) > 0) result.out.append(buffer, n);
  const int status = ::pclose(pipe);
  result.exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  return result;
}

std::string Trimmed(std::string s) {
  while (!s.empty() && (s.back() == '\n' || s.back() == '\r' || s.back() == ' ')) s.pop_back();
  return s;
}

/// Sends raw request bytes on a new connection and returns the status of the answer's first line
/// (for upgrades and event streams, whose answers do not end).
int RawStatus(uint16_t port, const std::string& request) {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_port = htons(port);
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  timeval timeout{20, 0};
  ::setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &timeout, sizeof timeout);
  if (::connect(fd, reinterpret_cast<sockaddr*>(&addr), sizeof addr) != 0) {
    ::close(fd);
    return -1;
  }
  (void)!::write(fd, request.data(), request.size());
  std::string head;
  char c;
  while (head.size() < 64 && head.find("\r\n") == std::string::npos && ::read(fd, &c, 1) == 1)
    head.push_back(c);
  ::close(fd);
  if (head.rfind("HTTP/1.1 ", 0) != 0 || head.size() < 12) return -1;
  return std::stoi(head.substr(9, 3));
}

std::string Lower(std::string s) {
  for (char& c : s) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return s;
}

std::string Bearer(const std::string& token) { return "Authorization: Bearer " + token + "\r\n"; }

std::string UpgradeRequest(uint16_t port, int64_t map_id, const std::string& extra_headers) {
  return "GET /v1/maps/" + std::to_string(map_id) +
         "/stream HTTP/1.1\r\nHost: 127.0.0.1:" + std::to_string(port) +
         "\r\nUpgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
         "Sec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: mapfuse.v1\r\n" +
         extra_headers + "\r\n";
}

std::string EventsRequest(uint16_t port, const std::string& target, const std::string& extra_headers) {
  return "GET " + target + " HTTP/1.1\r\nHost: 127.0.0.1:" + std::to_string(port) + "\r\n" + extra_headers +
         "\r\n";
}

testing::HttpHeaders Auth(const std::string& token) { return {{"Authorization", "Bearer " + token}}; }

std::string Hello(const std::string& robot) {
  return json{
      {"op", "hello"},
      {"protocol", 1},
      {"robot", robot},
      {"pose_source", "client"},
      {"sensors", json::array({{{"id", 0}, {"type", "cloud"}, {"T_base_sensor", {0, 0, 0, 0, 0, 0, 1}}}})}}
      .dump();
}

/// A server with --auth on and a token per role, made with the CLI while it runs.
class AuthTest : public MapfusedTest {
 public:
  void SetUp() override { StartWithAuth({}); }

  void StartWithAuth(std::vector<std::string> extra) {
    std::vector<std::string> args = {"--auth", "on"};
    args.insert(args.end(), extra.begin(), extra.end());
    Start(args);
    admin_ = Create("admin", "server:admin");
    ASSERT_FALSE(admin_.empty());
    // Maps A (scoped tokens' own), B (someone else's) and C (deleted by the admin pass).
    map_a_ = CreateMapAs(admin_, "a");
    map_b_ = CreateMapAs(admin_, "b");
    map_c_ = CreateMapAs(admin_, "c");
    reader_ = Create("reader", "map:read");
    writer_ = Create("writer", "map:write");
    map_admin_ = Create("map-admin", "map:admin");
    scoped_ = Create("scoped", "map:admin:" + std::to_string(map_a_));
    for (const std::string& token : {reader_, writer_, map_admin_, scoped_}) WaitKnown(token);
  }

  /// Waits until the server has picked up a token made by the CLI (one request once it has).
  void WaitKnown(const std::string& token) {
    for (int attempt = 0; attempt < 100; ++attempt) {
      if (http().Get("/v1/info", Auth(token)).status != 401) return;
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
    }
    ADD_FAILURE() << "the server never accepted " << token;
  }

  /// `mapfused token create` on the running server's database; returns the token text.
  std::string Create(const std::string& name, const std::string& scopes) {
    const CliResult r =
        TokenCli("create --name " + name + " --scope " + scopes + " --db " + server().db_path().string());
    EXPECT_EQ(r.exit_code, 0) << r.out;
    const std::string text = Trimmed(r.out);
    EXPECT_EQ(text.rfind("mf_", 0), 0u) << text;
    return text;
  }

  int64_t CreateMapAs(const std::string& token, const std::string& name) {
    // A new token is picked up by the server within its refresh period: retry until it is.
    for (int attempt = 0; attempt < 100; ++attempt) {
      auto r = http().Post("/v1/maps", json{{"name", name}, {"resolution_m", kResolution}}.dump(),
                           "application/json", Auth(token));
      if (r.status == 201) return Json(r).value("id", int64_t{0});
      if (r.status != 401) {
        ADD_FAILURE() << r.status << " " << r.body;
        return 0;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
    }
    ADD_FAILURE() << "the token never worked";
    return 0;
  }

  std::string admin_, reader_, writer_, map_admin_, scoped_;
  int64_t map_a_ = 0, map_b_ = 0, map_c_ = 0;
};

/// A route of api.cpp's table, with the least scope it needs.
struct RouteCase {
  std::string method;
  std::string target;  // {id} is replaced by a map id
  enum Need { kAnyToken, kRead, kWrite, kAdmin, kServerAdmin } need;
};

// Every route of api/src/api.cpp (AddRoutes, AddViewerRoutes) but /healthz and /readyz, which are
// public.
const std::vector<RouteCase> kRoutes = {
    {"GET", "/metrics", RouteCase::kServerAdmin},
    {"GET", "/v1/info", RouteCase::kAnyToken},
    {"POST", "/v1/maps", RouteCase::kWrite},
    {"GET", "/v1/maps", RouteCase::kAnyToken},
    {"POST", "/v1/tokens", RouteCase::kServerAdmin},
    {"GET", "/v1/tokens", RouteCase::kServerAdmin},
    {"DELETE", "/v1/tokens/999999", RouteCase::kServerAdmin},
    {"GET", "/v1/maps/{id}", RouteCase::kRead},
    {"PATCH", "/v1/maps/{id}", RouteCase::kWrite},
    {"DELETE", "/v1/maps/{id}", RouteCase::kAdmin},
    {"POST", "/v1/maps/{id}/scans", RouteCase::kWrite},
    {"POST", "/v1/maps/{id}/query/points", RouteCase::kRead},
    {"POST", "/v1/maps/{id}/query/rays", RouteCase::kRead},
    {"POST", "/v1/maps/{id}/query/segments", RouteCase::kRead},
    {"GET", "/v1/maps/{id}/voxels", RouteCase::kRead},
    {"GET", "/v1/maps/{id}/grid", RouteCase::kRead},
    {"GET", "/v1/maps/{id}/octomap.bt", RouteCase::kRead},
    {"GET", "/v1/maps/{id}/octomap.ot", RouteCase::kRead},
    {"GET", "/v1/maps/{id}/cloud.pcd", RouteCase::kRead},
    {"POST", "/v1/maps/{id}/octomap", RouteCase::kWrite},
    {"GET", "/v1/maps/{id}/versions", RouteCase::kRead},
    {"GET", "/v1/maps/{id}/diff?to=0", RouteCase::kRead},
    {"POST", "/v1/maps/{id}/initial-guess", RouteCase::kWrite},
    {"GET", "/v1/maps/{id}/initial-guess", RouteCase::kRead},
    {"GET", "/v1/maps/{id}/initial-guess/999", RouteCase::kRead},
    {"DELETE", "/v1/maps/{id}/initial-guess/999", RouteCase::kWrite},
    {"POST", "/v1/maps/{id}/initial-guess/999/align", RouteCase::kWrite},
    {"PUT", "/v1/maps/{id}/merge", RouteCase::kAdmin},
    {"GET", "/v1/maps/{id}/compare", RouteCase::kRead},
    {"GET", "/v1/maps/{id}/sessions", RouteCase::kRead},
    {"HEAD", "/v1/maps/{id}/events", RouteCase::kRead},  // GET streams: AuthTest.EventFeed*
    {"GET", "/v1/no-such-route", RouteCase::kAnyToken},
};

std::string Target(const RouteCase& route, int64_t map_id) {
  std::string t = route.target;
  if (const size_t p = t.find("{id}"); p != std::string::npos) t.replace(p, 4, std::to_string(map_id));
  return t;
}

bool IsMapRoute(const RouteCase& route) { return route.target.find("{id}") != std::string::npos; }

testing::HttpResponse Send(testing::HttpClient& http, const RouteCase& route, int64_t map_id,
                           const testing::HttpHeaders& headers) {
  const bool body = route.method == "POST" || route.method == "PUT" || route.method == "PATCH";
  return http.Request(route.method, Target(route, map_id), body ? "{}" : "", body ? "application/json" : "",
                      headers);
}

TEST_F(AuthTest, EveryRouteWithoutTokenIsUnauthorized) {
  int accepted = 0;
  for (const RouteCase& route : kRoutes) {
    auto r = Send(http(), route, map_a_, {});
    EXPECT_EQ(r.status, 401) << route.method << " " << route.target << ": " << r.body;
    EXPECT_EQ(r.Header("www-authenticate").rfind("Bearer", 0), 0u) << route.target;
    if (route.method != "HEAD") ExpectError(r, 401, "unauthorized");
    accepted += r.status < 400 ? 1 : 0;
    // A malformed, an unknown and a wrong-secret token fare no better.
    for (const std::string& bad :
         {std::string("nonsense"), std::string("mf_999_AAAA"), admin_.substr(0, admin_.size() - 2) + "xx"}) {
      auto b = Send(http(), route, map_a_, Auth(bad));
      EXPECT_EQ(b.status, 401) << route.target << " with " << bad;
      accepted += b.status < 400 ? 1 : 0;
    }
    auto basic = Send(http(), route, map_a_, {{"Authorization", "Basic YWRtaW46YWRtaW4="}});
    EXPECT_EQ(basic.status, 401) << route.target;
  }
  EXPECT_EQ(accepted, 0);
  EXPECT_EQ(http().Get("/healthz").status, 200);  // the two public routes
  EXPECT_EQ(http().Get("/readyz").status, 200);
}

TEST_F(AuthTest, EveryRouteWithTooSmallScopeIsForbidden) {
  int accepted = 0;
  const std::string nothing = Create("nothing", "map:read:999999");  // a map that does not exist
  WaitKnown(nothing);
  for (const RouteCase& route : kRoutes) {
    std::vector<std::string> lacking;
    switch (route.need) {
      case RouteCase::kAnyToken:
        break;
      case RouteCase::kRead:
        lacking = {nothing};
        break;
      case RouteCase::kWrite:
        lacking = {nothing, reader_};
        break;
      case RouteCase::kAdmin:
        lacking = {nothing, reader_, writer_};
        break;
      case RouteCase::kServerAdmin:
        lacking = {nothing, reader_, writer_, map_admin_, scoped_};
        break;
    }
    if (route.need != RouteCase::kServerAdmin && !IsMapRoute(route) && route.need != RouteCase::kAnyToken) {
      lacking.push_back(scoped_);  // a map-scoped token has no all-maps scope
    }
    for (const std::string& token : lacking) {
      auto r = Send(http(), route, map_a_, Auth(token));
      EXPECT_EQ(r.status, 403) << route.method << " " << route.target << ": " << r.body;
      if (route.method != "HEAD") ExpectError(r, 403, "forbidden");
      accepted += r.status < 400 ? 1 : 0;
    }
  }
  EXPECT_EQ(accepted, 0);
  // Nothing was changed by all that: the three maps are as created.
  auto list = Json(http().Get("/v1/maps", Auth(admin_)));
  EXPECT_EQ(list["maps"].size(), 3u);
  for (const auto& m : list["maps"]) EXPECT_EQ(m["version"], 0) << m.dump();
}

TEST_F(AuthTest, MapScopedTokenIsForbiddenOnAnotherMap) {
  int accepted = 0;
  for (const RouteCase& route : kRoutes) {
    if (!IsMapRoute(route)) continue;
    auto r = Send(http(), route, map_b_, Auth(scoped_));
    EXPECT_EQ(r.status, 403) << route.method << " " << route.target << ": " << r.body;
    accepted += r.status < 400 ? 1 : 0;
  }
  EXPECT_EQ(accepted, 0);
  // The map list shows a scoped token only its map.
  auto list = Json(http().Get("/v1/maps", Auth(scoped_)));
  ASSERT_EQ(list["maps"].size(), 1u) << list.dump();
  EXPECT_EQ(list["maps"][0]["id"], map_a_);
  EXPECT_EQ(Json(http().Get("/v1/maps", Auth(reader_)))["maps"].size(), 3u);
}

TEST_F(AuthTest, EveryRouteWithTheRightScopeIsAllowed) {
  for (const RouteCase& route : kRoutes) {
    std::vector<std::string> enough;
    switch (route.need) {
      case RouteCase::kAnyToken:
      case RouteCase::kRead:
        enough = {reader_, writer_, map_admin_, admin_};
        break;
      case RouteCase::kWrite:
        enough = {writer_, map_admin_, admin_};
        break;
      case RouteCase::kAdmin:
        enough = {map_admin_, admin_};
        break;
      case RouteCase::kServerAdmin:
        enough = {admin_};
        break;
    }
    if (IsMapRoute(route)) enough.push_back(scoped_);
    for (const std::string& token : enough) {
      // Deletes go to map C (deleted once; later passes find it gone, 404, which is not a refusal).
      const int64_t map = route.method == "DELETE" && route.target == "/v1/maps/{id}" ? map_c_ : map_a_;
      if (token == scoped_ && map != map_a_) continue;
      auto r = Send(http(), route, map, Auth(token));
      EXPECT_NE(r.status, 401) << route.method << " " << route.target << ": " << r.body;
      EXPECT_NE(r.status, 403) << route.method << " " << route.target << ": " << r.body;
      EXPECT_NE(r.status, 429) << route.target;
    }
  }
  auto r = http().Get(MapPath(map_c_), Auth(admin_));
  ExpectError(r, 404, "map_not_found");  // map:admin deleted it
}

TEST_F(AuthTest, StreamUpgradeNeedsMapWriteOnThatMap) {
  const uint16_t port = server().port();
  EXPECT_EQ(RawStatus(port, UpgradeRequest(port, map_a_, "")), 401);
  EXPECT_EQ(RawStatus(port, UpgradeRequest(port, map_a_, Bearer("mf_1_bogus"))), 401);
  EXPECT_EQ(RawStatus(port, UpgradeRequest(port, map_a_, Bearer(reader_))), 403);
  EXPECT_EQ(RawStatus(port, UpgradeRequest(port, map_b_, Bearer(scoped_))), 403);
  EXPECT_EQ(RawStatus(port, UpgradeRequest(port, map_a_, Bearer(writer_))), 101);
  EXPECT_EQ(RawStatus(port, UpgradeRequest(port, map_a_, Bearer(scoped_))), 101);
  // ?access_token= is for event streams only: a robot can send headers.
  std::string with_query = UpgradeRequest(port, map_a_, "");
  const std::string path = MapPath(map_a_, "/stream");
  with_query.replace(4, path.size(), path + "?access_token=" + writer_);
  EXPECT_EQ(RawStatus(port, with_query), 401);
  testing::WsClient ws(port, MapPath(map_a_, "/stream"), "mapfuse.v1", 30, Bearer(writer_));
  ws.SendText(Hello("r1"));
  EXPECT_EQ(ReceiveOp(ws, "welcome")["map_id"], map_a_);
}

TEST_F(AuthTest, EventFeedTakesHeaderOrAccessToken) {
  const uint16_t port = server().port();
  const std::string target = MapPath(map_a_, "/events");
  EXPECT_EQ(RawStatus(port, EventsRequest(port, target, "")), 401);
  EXPECT_EQ(RawStatus(port, EventsRequest(port, target + "?access_token=mf_5_nope", "")), 401);
  EXPECT_EQ(RawStatus(port, EventsRequest(port, MapPath(map_b_, "/events?access_token=" + scoped_), "")),
            403);
  EXPECT_EQ(RawStatus(port, EventsRequest(port, target, Bearer(reader_))), 200);
  EXPECT_EQ(RawStatus(port, EventsRequest(port, target + "?access_token=" + reader_, "")), 200);
  EXPECT_EQ(RawStatus(port, EventsRequest(port, target + "?access_token=" + scoped_, "")), 200);
  // Other routes do not take the query token (it would end up in logs and browser history).
  auto r = http().Get(MapPath(map_a_, "?access_token=" + reader_));
  ExpectError(r, 401, "unauthorized");
}

// The log held every event feed's ?access_token= in its request lines.
TEST_F(AuthTest, AccessTokenInTheQueryIsNotLogged) {
  const uint16_t port = server().port();
  const std::string secret = reader_.substr(reader_.find('_', 3) + 1);  // mf_<id>_<secret>
  ASSERT_GE(secret.size(), 20u);
  EXPECT_EQ(RawStatus(port, EventsRequest(port, MapPath(map_a_, "/events?after=0&access_token=" + reader_), "")), 200);
  EXPECT_EQ(RawStatus(port, EventsRequest(port, MapPath(map_a_, "/events?access_token=" + reader_ + "x"), "")), 401);
  std::string log;
  for (int i = 0; i < 50 && log.find("access_token=REDACTED") == std::string::npos; ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
    log = server().stderr_text();
  }
  EXPECT_NE(log.find("access_token=REDACTED"), std::string::npos) << log.substr(log.size() > 2000 ? log.size() - 2000 : 0);
  EXPECT_EQ(log.find(secret), std::string::npos) << "a token secret is in the log";
}

TEST_F(AuthTest, RevokedTokenStopsAtOnce) {
  const std::string robot = Create("robot", "map:write:" + std::to_string(map_a_));
  // Known once the server has re-read its tokens.
  int status = 0;
  for (int i = 0; i < 100 && status != 200; ++i) {
    status = http().Get(MapPath(map_a_), Auth(robot)).status;
    if (status != 200) std::this_thread::sleep_for(std::chrono::milliseconds(100));
  }
  ASSERT_EQ(status, 200);
  const int64_t id = std::stoll(robot.substr(3, robot.find('_', 3) - 3));
  auto revoked = http().Delete("/v1/tokens/" + std::to_string(id), Auth(admin_));
  ASSERT_EQ(revoked.status, 200) << revoked.body;
  EXPECT_TRUE(Json(revoked)["revoked"].get<bool>());
  ExpectError(http().Get(MapPath(map_a_), Auth(robot)), 401, "unauthorized");  // the very next request
  const uint16_t port = server().port();
  EXPECT_EQ(RawStatus(port, UpgradeRequest(port, map_a_, Bearer(robot))), 401);

  // Revoked by the CLI while the server runs: refused within the refresh period, no restart.
  const std::string other = Create("other", "map:read");
  for (int i = 0; i < 100 && http().Get(MapPath(map_a_), Auth(other)).status != 200; ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
  }
  ASSERT_EQ(http().Get(MapPath(map_a_), Auth(other)).status, 200);
  const std::string other_id = other.substr(3, other.find('_', 3) - 3);
  ASSERT_EQ(TokenCli("revoke " + other_id + " --db " + server().db_path().string()).exit_code, 0);
  int last = 200;
  for (int i = 0; i < 100 && last != 401; ++i) {
    last = http().Get(MapPath(map_a_), Auth(other)).status;
    if (last != 401) std::this_thread::sleep_for(std::chrono::milliseconds(100));
  }
  EXPECT_EQ(last, 401);
}

TEST_F(AuthTest, TokensCreatedOverHttpWorkAndListWithoutSecrets) {
  auto created = http().Post("/v1/tokens", json{{"name", "viewer"}, {"scopes", {"map:read"}}}.dump(),
                             "application/json", Auth(admin_));
  ASSERT_EQ(created.status, 201) << created.body;
  const std::string text = Json(created)["token"];
  EXPECT_EQ(http().Get("/v1/maps", Auth(text)).status, 200);
  ExpectError(http().Post("/v1/tokens", json{{"name", "x"}, {"scopes", {"map:fly"}}}.dump(),
                          "application/json", Auth(admin_)),
              400, "invalid_scope");
  auto list = http().Get("/v1/tokens", Auth(admin_));
  ASSERT_EQ(list.status, 200);
  EXPECT_EQ(list.body.find(text.substr(text.find('_', 3) + 1)), std::string::npos);  // no secret listed
  std::set<std::string> names;
  const json tokens = Json(list)["tokens"];
  for (const auto& t : tokens) names.insert(t["name"].get<std::string>());
  EXPECT_TRUE(names.count("viewer") && names.count("admin")) << list.body;
  ExpectError(http().Delete("/v1/tokens/424242", Auth(admin_)), 404, "token_not_found");
}

TEST_F(AuthTest, DatabaseHoldsOnlyHashes) {
  http().Get("/v1/maps", Auth(reader_));
  for (const auto& suffix : {"", "-wal"}) {
    const std::string bytes = ReadFile(server().db_path().string() + suffix);
    for (const std::string& token : {admin_, reader_, writer_}) {
      const std::string secret = token.substr(token.find('_', 3) + 1);
      EXPECT_EQ(bytes.find(secret), std::string::npos) << suffix;
    }
  }
}

TEST_F(AuthTest, RequestRateIsLimitedPerToken) {
  StartWithAuth({"--rate-limit-rps", "1", "--rate-limit-burst", "5"});
  int ok = 0;
  testing::HttpResponse limited;
  for (int i = 0; i < 20; ++i) {
    auto r = http().Get(MapPath(map_a_), Auth(reader_));
    if (r.status == 200) ++ok;
    if (r.status == 429) {
      limited = r;
      break;
    }
  }
  ASSERT_EQ(limited.status, 429);
  ExpectError(limited, 429, "rate_limited");
  EXPECT_GE(std::stoi(limited.Header("retry-after")), 1);
  EXPECT_GE(ok, 4);   // the burst, less the request of WaitKnown
  EXPECT_LE(ok, 10);  // plus at most what refilled meanwhile
  // Another token has its own bucket; /healthz is not counted.
  EXPECT_EQ(http().Get(MapPath(map_a_), Auth(writer_)).status, 200);
  EXPECT_EQ(http().Get("/healthz").status, 200);
}

TEST_F(AuthTest, StreamingSessionsArePerTokenCapped) {
  StartWithAuth({"--max-sessions-per-client", "2"});
  const uint16_t port = server().port();
  std::vector<std::unique_ptr<testing::WsClient>> held;
  for (int i = 0; i < 2; ++i) {
    held.push_back(std::make_unique<testing::WsClient>(port, MapPath(map_a_, "/stream"), "mapfuse.v1", 30,
                                                       Bearer(writer_)));
    held.back()->SendText(Hello("r" + std::to_string(i)));
    ASSERT_EQ(ReceiveOp(*held.back(), "welcome").value("op", ""), "welcome");
  }
  testing::WsClient third(port, MapPath(map_a_, "/stream"), "mapfuse.v1", 30, Bearer(writer_));
  third.SendText(Hello("r2"));
  json error = ReceiveOp(third, "error");
  EXPECT_EQ(error.value("code", ""), "too_many_sessions");
  EXPECT_FALSE(third.Receive().has_value());
  EXPECT_EQ(third.close_code(), 1013);
  // Another token still gets a session.
  testing::WsClient other(port, MapPath(map_a_, "/stream"), "mapfuse.v1", 30, Bearer(map_admin_));
  other.SendText(Hello("r3"));
  EXPECT_EQ(ReceiveOp(other, "welcome").value("op", ""), "welcome");
}

TEST_F(AuthTest, ViewerPageSetsACookieForItsOwnFilesOnly) {
  const std::filesystem::path root = server().dir() / "web";
  std::filesystem::create_directories(root / "src");
  std::ofstream(root / "index.html") << "<html>viewer</html>";
  std::ofstream(root / "src" / "viewer.js") << "export {};";
  server().Restart({"--auth", "on", "--web-root", root.string()});
  Reconnect();
  ExpectError(http().Get("/"), 401, "unauthorized");
  ExpectError(http().Get("/src/viewer.js"), 401, "unauthorized");
  auto page = http().Get("/?token=" + reader_);
  ASSERT_EQ(page.status, 200) << page.body;
  const std::string cookie = page.Header("set-cookie");
  EXPECT_NE(cookie.find("HttpOnly"), std::string::npos);
  EXPECT_NE(cookie.find("SameSite=Strict"), std::string::npos);
  const std::string pair = cookie.substr(0, cookie.find(';'));
  EXPECT_EQ(http().Get("/src/viewer.js", {{"Cookie", pair}}).status, 200);
  // The cookie opens the viewer's files, not the API (no cross-site request can ride on it).
  ExpectError(http().Get("/v1/maps", {{"Cookie", pair}}), 401, "unauthorized");
  ExpectError(http().Get("/src/viewer.js", {{"Cookie", "mapfuse_token=mf_1_forged"}}), 401, "unauthorized");
}

TEST(AuthCliTest, CreateListRevoke) {
  testing::ServerProcess server({"--auth", "on"});
  const std::string db = " --db " + server.db_path().string();
  const CliResult created = TokenCli("create --name robot-7 --scope map:write:3,map:read" + db);
  ASSERT_EQ(created.exit_code, 0);
  const std::string text = Trimmed(created.out);
  ASSERT_EQ(text.rfind("mf_", 0), 0u);
  EXPECT_EQ(text.size(), text.find('_', 3) + 1 + 43);  // 32 random bytes, base64url
  const std::string id = text.substr(3, text.find('_', 3) - 3);

  CliResult list = TokenCli("list" + db);
  ASSERT_EQ(list.exit_code, 0);
  EXPECT_NE(list.out.find("robot-7"), std::string::npos);
  EXPECT_NE(list.out.find("map:write:3,map:read"), std::string::npos);
  EXPECT_NE(list.out.find("active"), std::string::npos);
  EXPECT_EQ(list.out.find(text.substr(text.find('_', 3) + 1)), std::string::npos);

  EXPECT_EQ(TokenCli("revoke " + id + db).exit_code, 0);
  list = TokenCli("list" + db);
  EXPECT_NE(list.out.find("revoked"), std::string::npos);
  EXPECT_EQ(TokenCli("revoke 4242" + db).exit_code, 1);                      // unknown id
  EXPECT_EQ(TokenCli("create --name x --scope map:fly" + db).exit_code, 2);  // bad scope
  EXPECT_EQ(TokenCli("create --scope map:read" + db).exit_code, 2);          // no name
  EXPECT_EQ(TokenCli("frobnicate" + db).exit_code, 2);
}

TEST(AuthModeTest, AutoRequiresTokensBeyondLoopback) {
  testing::ServerProcess server({"--host", "0.0.0.0"});
  testing::HttpClient http(server.port());
  EXPECT_EQ(http.Get("/v1/maps").status, 401);
  EXPECT_EQ(http.Get("/healthz").status, 200);
}

TEST(AuthModeTest, OffBeyondLoopbackWarnsLoudly) {
  testing::ServerProcess server({"--host", "0.0.0.0", "--auth", "off"});
  testing::HttpClient http(server.port());
  EXPECT_EQ(http.Get("/v1/maps").status, 200);
  EXPECT_NE(server.stderr_text().find("WARNING: --auth off"), std::string::npos) << server.stderr_text();
}

TEST(AuthModeTest, BadAuthValueIsAConfigError) {
  const int status =
      std::system((std::string(MAPFUSE_MAPFUSED_PATH) + " --auth maybe >/dev/null 2>&1").c_str());
  EXPECT_EQ(WEXITSTATUS(status), 2);
}

// ---- browser checks (on by default, also with auth off on loopback) ----------------------------

class BrowserSafetyTest : public MapfusedTest {};

TEST_F(BrowserSafetyTest, ForeignHostIsRefusedAndNothingDeleted) {
  const int64_t id = CreateMap("kept", kResolution);
  // A second Host header (joined "127.0.0.1:port, attacker.example") is refused too.
  ExpectError(http().Delete(MapPath(id), {{"Host", "attacker.example"}}), 403, "host_not_allowed");
  testing::HttpClient raw(server().port());
  auto refused = raw.SendRaw(
      "DELETE " + MapPath(id) + " HTTP/1.1\r\nHost: attacker.example\r\nContent-Length: 0\r\n\r\n", "DELETE");
  ExpectError(refused, 403, "host_not_allowed");
  auto rebinding = raw.SendRaw("GET /v1/maps HTTP/1.1\r\nHost: attacker.example:8080\r\n\r\n");
  ExpectError(rebinding, 403, "host_not_allowed");
  EXPECT_EQ(http().Get(MapPath(id)).status, 200);  // still there
  // Names the operator allows, localhost and IP literals pass.
  for (const std::string host : {"localhost:1", "127.0.0.1", "[::1]:8080", "192.168.1.20:8080"}) {
    testing::HttpClient c(server().port());
    auto ok = c.SendRaw("GET /v1/maps HTTP/1.1\r\nHost: " + host + "\r\n\r\n");
    EXPECT_EQ(ok.status, 200) << host;
  }
}

TEST_F(BrowserSafetyTest, AllowedHostIsAccepted) {
  Start({"--allowed-host", "robot-server.lan,maps.example.org"});
  testing::HttpClient c(server().port());
  EXPECT_EQ(c.SendRaw("GET /v1/maps HTTP/1.1\r\nHost: maps.example.org:8080\r\n\r\n").status, 200);
  testing::HttpClient d(server().port());
  EXPECT_EQ(d.SendRaw("GET /v1/maps HTTP/1.1\r\nHost: other.example.org\r\n\r\n").status, 403);
}

TEST_F(BrowserSafetyTest, CrossOriginUnsafeRequestsAreRefused) {
  const int64_t id = CreateMap("kept", kResolution);
  ExpectError(http().Delete(MapPath(id), {{"Origin", kEvilOrigin}}), 403, "origin_not_allowed");
  ExpectError(http().Post("/v1/maps", R"({"name":"x","resolution_m":0.1})", "application/json",
                          {{"Origin", kEvilOrigin}}),
              403, "origin_not_allowed");
  ExpectError(http().Post(MapPath(id, "/scans"), R"({"origin":[0,0,0],"points":[[1,0,0]]})", "text/plain",
                          {{"Origin", kEvilOrigin}}),
              403, "origin_not_allowed");
  EXPECT_EQ(Json(http().Get("/v1/maps"))["maps"].size(), 1u);
  EXPECT_EQ(Json(http().Get(MapPath(id)))["version"], 0);
  // A cross-origin GET is answered (the browser hides it from the page: no CORS header).
  auto read = http().Get(MapPath(id), {{"Origin", kEvilOrigin}});
  EXPECT_EQ(read.status, 200);
  EXPECT_EQ(read.Header("access-control-allow-origin"), "");
  // Same origin (the page the server itself served) may write.
  const std::string self = "http://127.0.0.1:" + std::to_string(server().port());
  EXPECT_EQ(http().Patch(MapPath(id), R"({"name":"renamed"})", "application/json", {{"Origin", self}}).status,
            200);
}

TEST_F(BrowserSafetyTest, WebSocketFromForeignOriginIsRefused) {
  const int64_t id = CreateMap("m", kResolution);
  const uint16_t port = server().port();
  EXPECT_EQ(RawStatus(port, UpgradeRequest(port, id, std::string("Origin: ") + kEvilOrigin + "\r\n")), 403);
  EXPECT_EQ(
      RawStatus(port, UpgradeRequest(port, id, "Origin: http://127.0.0.1:" + std::to_string(port) + "\r\n")),
      101);
  EXPECT_EQ(RawStatus(port, UpgradeRequest(port, id, "")), 101);  // a robot sends no Origin
}

TEST_F(BrowserSafetyTest, BodyWithoutContentTypeIsRefused) {
  const int64_t id = CreateMap("m", kResolution);
  ExpectError(http().Request("POST", MapPath(id, "/scans"), R"({"origin":[0,0,0],"points":[[1,0,0]]})", ""),
              415, "content_type_required");
  ExpectError(http().Request("POST", "/v1/maps", R"({"name":"x","resolution_m":0.1})", ""), 415,
              "content_type_required");
  ExpectError(http().Request("POST", MapPath(id, "/scans"), "", ""), 415, "content_type_required");
  EXPECT_EQ(Json(http().Get(MapPath(id)))["version"], 0);
  EXPECT_EQ(Json(http().Get("/v1/maps"))["maps"].size(), 1u);
}

TEST_F(BrowserSafetyTest, CorsOnlyForAllowedOrigins) {
  Start({"--allowed-origin", kAllowedOrigin});
  const int64_t id = CreateMap("m", kResolution);
  const testing::HttpHeaders preflight_allowed = {{"Origin", kAllowedOrigin},
                                                  {"Access-Control-Request-Method", "DELETE"},
                                                  {"Access-Control-Request-Headers", "authorization"}};
  auto ok = http().Request("OPTIONS", MapPath(id), "", "", preflight_allowed);
  EXPECT_EQ(ok.status, 204);
  EXPECT_EQ(ok.Header("access-control-allow-origin"), kAllowedOrigin);
  EXPECT_NE(ok.Header("access-control-allow-methods").find("DELETE"), std::string::npos);
  EXPECT_NE(Lower(ok.Header("access-control-allow-headers")).find("authorization"), std::string::npos);
  auto denied = http().Request("OPTIONS", MapPath(id), "", "",
                               {{"Origin", kEvilOrigin}, {"Access-Control-Request-Method", "DELETE"}});
  ExpectError(denied, 403, "origin_not_allowed");
  EXPECT_EQ(denied.Header("access-control-allow-origin"), "");
  // Actual requests: the allowed origin gets its echo; others none.
  auto get = http().Get(MapPath(id), {{"Origin", kAllowedOrigin}});
  EXPECT_EQ(get.Header("access-control-allow-origin"), kAllowedOrigin);
  EXPECT_NE(get.Header("vary").find("Origin"), std::string::npos);
  EXPECT_EQ(
      http().Patch(MapPath(id), R"({"name":"n"})", "application/json", {{"Origin", kAllowedOrigin}}).status,
      200);
  EXPECT_EQ(http().Get(MapPath(id), {{"Origin", kEvilOrigin}}).Header("access-control-allow-origin"), "");
}

TEST_F(BrowserSafetyTest, SessionsPerClientAddressWithAuthOff) {
  Start({"--max-sessions-per-client", "1"});
  const int64_t id = CreateMap("m", kResolution);
  testing::WsClient first(server().port(), MapPath(id, "/stream"));
  first.SendText(Hello("a"));
  ASSERT_EQ(ReceiveOp(first, "welcome").value("op", ""), "welcome");
  testing::WsClient second(server().port(), MapPath(id, "/stream"));
  second.SendText(Hello("b"));
  EXPECT_EQ(ReceiveOp(second, "error").value("code", ""), "too_many_sessions");
  EXPECT_FALSE(second.Receive().has_value());
  EXPECT_EQ(second.close_code(), 1013);
}

}  // namespace
}  // namespace mapfuse::e2e
