// The HTTP transport of mapfused (server/): keep-alive, framing, limits, errors it answers itself,
// logging, configuration and graceful shutdown. Runs the real binary; the routes used are the API's
// simplest (/healthz, /v1/maps).
#include <gtest/gtest.h>

#include <chrono>
#include <cmath>
#include <cstring>
#include <fstream>
#include <future>
#include <nlohmann/json.hpp>
#include <regex>
#include <string>
#include <thread>
#include <vector>

#include "testing/http_client.h"
#include "testing/server_process.h"

namespace mapfuse::e2e {
namespace {

using nlohmann::json;
using testing::HttpClient;
using testing::HttpResponse;
using testing::ServerProcess;
using Clock = std::chrono::steady_clock;

constexpr int kKeepAliveRequests = 20;
constexpr const char* kMapJson = R"({"name":"transport","resolution_m":0.1})";

std::string ErrorCode(const HttpResponse& r) {
  const json j = json::parse(r.body, nullptr, false);
  if (!j.is_object() || !j.contains("error")) return "<not an error body: " + r.body.substr(0, 200) + ">";
  return j["error"].value("code", "") + (j["error"].value("message", "").empty() ? " <no message>" : "");
}

/// The exception ServerProcess throws when mapfused does not come up, or empty if it did.
std::string StartupFailure(std::vector<std::string> args) {
  try {
    ServerProcess server(std::move(args));
  } catch (const std::runtime_error& e) {
    return e.what();
  }
  return {};
}

/// A scan body (float32 xyz, little endian) of `n` points on a sphere of `radius_m` around 0.
std::string SphereScan(int n, float radius_m) {
  std::string body(static_cast<size_t>(n) * 12, '\0');
  for (int i = 0; i < n; ++i) {
    const double theta = std::acos(1 - 2 * (i + 0.5) / n);
    const double phi = M_PI * (1 + std::sqrt(5.0)) * i;
    const float p[3] = {static_cast<float>(radius_m * std::sin(theta) * std::cos(phi)),
                        static_cast<float>(radius_m * std::sin(theta) * std::sin(phi)),
                        static_cast<float>(radius_m * std::cos(theta))};
    std::memcpy(body.data() + 12 * static_cast<size_t>(i), p, 12);
  }
  return body;
}

// ---- keep-alive and framing ----

TEST(ServerTest, KeepAliveServesManyRequestsOnOneConnection) {
  ServerProcess server;
  HttpClient client = server.Client();
  for (int i = 0; i < kKeepAliveRequests; ++i) {
    const HttpResponse r = client.Get("/healthz");
    ASSERT_EQ(r.status, 200);
    EXPECT_EQ(r.Header("server").rfind("mapfused/", 0), 0u) << r.Header("server");
    EXPECT_EQ(r.Header("content-type"), "application/json");
    EXPECT_EQ(r.Header("content-length"), std::to_string(r.body.size()));
    EXPECT_EQ(r.Header("connection"), "");  // HTTP/1.1 default: kept alive
  }
  EXPECT_EQ(client.connections_opened(), 1);
}

TEST(ServerTest, IdleConnectionIsClosedAfterKeepAliveTimeout) {
  ServerProcess server({"--keep-alive-timeout-s", "0.3"});
  HttpClient client = server.Client();
  ASSERT_EQ(client.Get("/healthz").status, 200);
  EXPECT_FALSE(client.ServerClosed());
  std::this_thread::sleep_for(std::chrono::milliseconds(800));
  EXPECT_TRUE(client.ServerClosed());
  EXPECT_EQ(client.Get("/healthz").status, 200);  // the client reconnects
  EXPECT_EQ(client.connections_opened(), 2);
}

TEST(ServerTest, PipelinedRequestsAreAnsweredInOrder) {
  ServerProcess server;
  HttpClient client = server.Client();
  const HttpResponse first = client.SendRaw(
      "GET /healthz HTTP/1.1\r\nHost: t\r\n\r\n"
      "GET /v1/maps HTTP/1.1\r\nHost: t\r\n\r\n");
  EXPECT_EQ(first.status, 200);
  EXPECT_EQ(json::parse(first.body, nullptr, false).value("status", ""), "ok");
  const HttpResponse second = client.SendRaw("");  // already on its way
  EXPECT_EQ(second.status, 200);
  EXPECT_TRUE(json::parse(second.body, nullptr, false).contains("maps")) << second.body;
  EXPECT_EQ(client.connections_opened(), 1);
}

TEST(ServerTest, ChunkedAndExpectContinueBodiesAreRead) {
  ServerProcess server;
  HttpClient client = server.Client();
  const std::string body = kMapJson;
  const std::string half = body.substr(0, body.size() / 2);
  const std::string rest = body.substr(body.size() / 2);
  auto hex = [](size_t n) {
    char text[16];
    std::snprintf(text, sizeof text, "%zx", n);
    return std::string(text);
  };
  HttpResponse r = client.SendRaw(
      "POST /v1/maps HTTP/1.1\r\nHost: t\r\nContent-Type: application/json\r\nTransfer-Encoding: "
      "chunked\r\n\r\n" +
      hex(half.size()) + "\r\n" + half + "\r\n" + hex(rest.size()) + "\r\n" + rest + "\r\n0\r\n\r\n");
  EXPECT_EQ(r.status, 201) << r.body;
  r = client.SendRaw(
      "POST /v1/maps HTTP/1.1\r\nHost: t\r\nContent-Type: application/json\r\nExpect: 100-continue\r\n"
      "Content-Length: " +
      std::to_string(body.size()) + "\r\n\r\n" + body);
  EXPECT_EQ(r.status, 201) << r.body;  // the client skipped the interim 100 Continue
  EXPECT_EQ(client.connections_opened(), 1);
}

TEST(ServerTest, Http10ConnectionClosesUnlessKeptAlive) {
  ServerProcess server;
  HttpClient client = server.Client();
  HttpResponse r = client.SendRaw("GET /healthz HTTP/1.0\r\n\r\n");
  EXPECT_EQ(r.status, 200);
  EXPECT_TRUE(client.ServerClosed());
  r = client.SendRaw("GET /healthz HTTP/1.0\r\nConnection: keep-alive\r\n\r\n");
  EXPECT_EQ(r.status, 200);
  EXPECT_EQ(r.Header("connection"), "keep-alive");
  EXPECT_FALSE(client.ServerClosed());
}

TEST(ServerTest, HeadAnswersTheGetHeaderWithoutBody) {
  ServerProcess server;
  HttpClient client = server.Client();
  const HttpResponse get = client.Get("/healthz");
  const HttpResponse head = client.Request("HEAD", "/healthz");
  EXPECT_EQ(head.status, 200);
  EXPECT_TRUE(head.body.empty());
  EXPECT_EQ(head.Header("content-length"), std::to_string(get.body.size()));
  EXPECT_EQ(client.Get("/healthz").status, 200);  // the connection is still in step
  EXPECT_EQ(client.connections_opened(), 1);
}

// ---- limits ----

TEST(ServerTest, BodyOverTheLimitGets413AndTheConnectionCloses) {
  ServerProcess server({"--max-body-bytes", "1KiB"});
  HttpClient client = server.Client();
  HttpResponse r = client.Post("/v1/maps", std::string(1025, ' '));
  EXPECT_EQ(r.status, 413);
  EXPECT_EQ(ErrorCode(r), "payload_too_large");
  EXPECT_EQ(r.Header("connection"), "close");
  // Large: answered from the Content-Length before the body is read; the client reads it mid-send.
  r = client.Post("/v1/maps", std::string(32 << 20, ' '));
  EXPECT_EQ(r.status, 413);
  EXPECT_EQ(ErrorCode(r), "payload_too_large");
  // Chunked: found while reading the body.
  r = client.SendRaw("POST /v1/maps HTTP/1.1\r\nHost: t\r\nTransfer-Encoding: chunked\r\n\r\n800\r\n" +
                     std::string(2048, ' ') + "\r\n0\r\n\r\n");
  EXPECT_EQ(r.status, 413);
  // At the limit is fine.
  std::string at_limit = kMapJson;
  at_limit.resize(1024, ' ');
  EXPECT_EQ(client.Post("/v1/maps", at_limit).status, 201);
}

// ---- malformed input ----

TEST(ServerTest, MalformedRequestLineGets400AndClose) {
  ServerProcess server;
  HttpClient client = server.Client();
  const HttpResponse r = client.SendRaw("NOT HTTP AT ALL\r\n\r\n");
  EXPECT_EQ(r.status, 400);
  EXPECT_EQ(ErrorCode(r), "bad_request");
  EXPECT_EQ(r.Header("connection"), "close");
  EXPECT_TRUE(client.ServerClosed());
}

TEST(ServerTest, MalformedHeadersGet400) {
  ServerProcess server;
  HttpClient client = server.Client();
  const std::vector<std::string> requests = {
      "GET /healthz HTTP/1.1\r\nHost: t\r\nContent-Length: abc\r\n\r\n",
      "GET /healthz HTTP/1.1\r\nHost: t\r\nContent-Length: 1\r\nContent-Length: 2\r\n\r\n",
      "GET /healthz HTTP/1.1\r\nno colon here\r\n\r\n",
      "POST /v1/maps HTTP/1.1\r\nHost: t\r\nTransfer-Encoding: chunked\r\n\r\nzz\r\n\r\n",
  };
  for (const std::string& request : requests) {
    const HttpResponse r = client.SendRaw(request);
    EXPECT_EQ(r.status, 400) << request;
    EXPECT_EQ(ErrorCode(r), "bad_request") << request;
  }
}

TEST(ServerTest, UnsupportedHttpVersionGets505) {
  ServerProcess server;
  HttpClient client = server.Client();
  const HttpResponse r = client.SendRaw("GET /healthz HTTP/2.0\r\nHost: t\r\n\r\n");
  EXPECT_EQ(r.status, 505);
  EXPECT_EQ(ErrorCode(r), "http_version_not_supported");
}

TEST(ServerTest, OversizedHeaderGets431) {
  ServerProcess server({"--max-header-bytes", "4KiB"});
  HttpClient client = server.Client();
  const HttpResponse r = client.Get("/healthz", {{"X-Padding", std::string(8192, 'p')}});
  EXPECT_EQ(r.status, 431);
  EXPECT_EQ(ErrorCode(r), "headers_too_large");
  EXPECT_EQ(client.Get("/healthz").status, 200);
}

TEST(ServerTest, BadPercentEncodingGets400AndKeepsTheConnection) {
  ServerProcess server;
  HttpClient client = server.Client();
  HttpResponse r = client.Get("/v1/maps/%zz");
  EXPECT_EQ(r.status, 400);
  EXPECT_EQ(ErrorCode(r), "bad_request");
  r = client.Get("/v1/maps?x=%4");
  EXPECT_EQ(r.status, 400);
  EXPECT_EQ(ErrorCode(r), "bad_request");
  EXPECT_EQ(client.Get("/healthz").status, 200);
  EXPECT_EQ(client.connections_opened(), 1);
}

TEST(ServerTest, PercentEncodedPathIsDecoded) {
  ServerProcess server;
  HttpClient client = server.Client();
  EXPECT_EQ(client.Get("/health%7A").status, 200);
}

// ---- logging ----

TEST(ServerTest, LogsOneLinePerRequest) {
  ServerProcess server;
  HttpClient client = server.Client();
  ASSERT_EQ(client.Get("/v1/nothing?probe=1").status, 404);
  ASSERT_EQ(server.Terminate(), 0);
  const std::string log = server.stderr_text();
  // time, level, remote, method, target, status, latency (ms, 3 decimals), response body bytes,
  // request id
  const std::regex line(
      R"(\n\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d{3}Z INFO 127\.0\.0\.1:\d+ GET /v1/nothing\?probe=1 404 \d+\.\d{3}ms \d+B rid=[0-9a-f]{8}-[0-9a-f]{8}\n)");
  EXPECT_TRUE(std::regex_search(log, line)) << log;
  EXPECT_NE(log.find("listening on http://127.0.0.1:" + std::to_string(server.port())), std::string::npos)
      << log;
}

// ---- configuration ----

TEST(ServerTest, BadConfigurationExitsWith2NamingTheKey) {
  std::string failure = StartupFailure({"--no-such-flag", "1"});
  EXPECT_NE(failure.find("exited with status 2"), std::string::npos) << failure;
  EXPECT_NE(failure.find("no-such-flag"), std::string::npos) << failure;
  failure = StartupFailure({"--io-threads", "0"});
  EXPECT_NE(failure.find("exited with status 2"), std::string::npos) << failure;
  EXPECT_NE(failure.find("'io-threads'"), std::string::npos) << failure;
  failure = StartupFailure({"--sync", "sometimes"});
  EXPECT_NE(failure.find("'sync'"), std::string::npos) << failure;
  failure = StartupFailure({"--max-body-bytes", "-5"});
  EXPECT_NE(failure.find("'max-body-bytes'"), std::string::npos) << failure;
}

TEST(ServerTest, ConfigFileIsReadAndFlagsWinOverIt) {
  ServerProcess server;
  const std::filesystem::path config = server.dir() / "mapfused.ini";
  std::ofstream(config) << "# transport limits\nmax-body-bytes = 1KiB\nlog-level = error\n";
  server.Restart({"--config", config.string(), "--log-level", "info"});
  HttpClient client = server.Client();
  EXPECT_EQ(client.Post("/v1/maps", std::string(2048, ' ')).status, 413);  // from the file
  ASSERT_EQ(server.Terminate(), 0);
  EXPECT_NE(server.stderr_text().find(" INFO 127.0.0.1:"), std::string::npos);  // the flag won

  std::ofstream(config) << "max-body-bytes = 1KiB\nmax-body-bytez = 2KiB\n";
  try {
    server.Restart({"--config", config.string()});
    FAIL() << "started with an unknown key";
  } catch (const std::runtime_error& e) {
    const std::string failure = e.what();
    EXPECT_NE(failure.find("exited with status 2"), std::string::npos) << failure;
    EXPECT_NE(failure.find("max-body-bytez"), std::string::npos) << failure;
  }
}

TEST(ServerTest, StartupFailuresExitWith1) {
  ServerProcess first;
  std::string failure = StartupFailure({"--port", std::to_string(first.port())});
  EXPECT_NE(failure.find("exited with status 1"), std::string::npos) << failure;
  EXPECT_NE(failure.find("Address already in use"), std::string::npos) << failure;
  failure = StartupFailure({"--db", (first.dir() / "no-such-dir" / "mapfuse.db").string()});
  EXPECT_NE(failure.find("exited with status 1"), std::string::npos) << failure;
  EXPECT_NE(failure.find("cannot open the database"), std::string::npos) << failure;
}

// ---- shutdown ----

TEST(ServerTest, SigtermClosesIdleConnectionsAndExitsZero) {
  ServerProcess server;
  HttpClient idle = server.Client();
  ASSERT_EQ(idle.Get("/healthz").status, 200);
  const auto start = Clock::now();
  EXPECT_EQ(server.Terminate(), 0);
  EXPECT_LT(Clock::now() - start, std::chrono::seconds(5));  // idle connections do not hold it up
  EXPECT_TRUE(idle.ServerClosed());
  const std::string log = server.stderr_text();
  EXPECT_NE(log.find("received SIGTERM"), std::string::npos) << log;
  EXPECT_NE(log.find("INFO stopped"), std::string::npos) << log;
}

TEST(ServerTest, SigtermLetsAnInFlightInsertionFinishAndKeepsIt) {
  // An insertion that takes a second or more here: 400k rays of up to 6 m at 5 cm.
  constexpr int kPoints = 400'000;
  constexpr float kRadiusM = 6.0f;
  ServerProcess server({"--shutdown-timeout-s", "120"});
  HttpClient client = server.Client();
  HttpResponse created = client.Post("/v1/maps", R"({"name":"busy","resolution_m":0.05})");
  ASSERT_EQ(created.status, 201) << created.body;
  const int64_t id = json::parse(created.body).value("id", int64_t{0});
  const std::string scan = SphereScan(kPoints, kRadiusM);
  auto insertion = std::async(std::launch::async, [&] {
    HttpClient writer = server.Client(300);
    return writer.Post("/v1/maps/" + std::to_string(id) + "/scans?origin=0,0,0", scan,
                       "application/octet-stream");
  });
  std::this_thread::sleep_for(std::chrono::milliseconds(300));
  EXPECT_EQ(server.Terminate(), 0);
  const HttpResponse inserted = insertion.get();
  EXPECT_EQ(inserted.status, 200) << inserted.body;
  EXPECT_EQ(inserted.Header("connection"), "close");  // answered during the shutdown
  const std::string log = server.stderr_text();
  const size_t sigterm = log.find("received SIGTERM");
  const size_t answered = log.find(" POST /v1/maps/" + std::to_string(id) + "/scans");
  EXPECT_LT(sigterm, answered) << "the insertion finished before SIGTERM; make it larger\n" << log;

  server.Restart();
  HttpClient after = server.Client();
  const json map = json::parse(after.Get("/v1/maps/" + std::to_string(id)).body, nullptr, false);
  EXPECT_EQ(map.value("version", 0), 1) << map.dump();
}

}  // namespace
}  // namespace mapfuse::e2e
