// GET /metrics (Prometheus text format) and the request ids of the logs, against a real mapfused:
// counters move by exactly the requests made, label sets stay bounded whatever paths clients try,
// streaming sessions have series only while they live, JSON log lines parse and carry the id the
// response echoes in X-Request-Id.
#include <cmath>
#include <map>
#include <optional>
#include <regex>
#include <set>
#include <sstream>

#include "stream_fixture.h"

namespace mapfuse::e2e {
namespace {

constexpr double kResolution = 0.1;
constexpr int kRequests = 7;
constexpr int kUnknownPaths = 1000;
constexpr int kFrames = 5;

/// One sample line of the exposition: name{labels} value.
struct Sample {
  std::string name;
  std::map<std::string, std::string> labels;
  double value = 0;
};

/// Parses the text format (comments skipped). A line that does not parse fails the test.
std::vector<Sample> ParseExposition(const std::string& text) {
  static const std::regex kLine(R"(^([a-zA-Z_:][a-zA-Z0-9_:]*)(\{(.*)\})? (\S+)$)");
  static const std::regex kLabel(R"re(([a-zA-Z_][a-zA-Z0-9_]*)="((?:[^"\\]|\\.)*)",?)re");
  std::vector<Sample> samples;
  std::istringstream in(text);
  std::string line;
  while (std::getline(in, line)) {
    if (line.empty() || line[0] == '#') continue;
    std::smatch m;
    if (!std::regex_match(line, m, kLine)) {
      ADD_FAILURE() << "not an exposition line: " << line;
      continue;
    }
    Sample s;
    s.name = m[1];
    const std::string labels = m[3];
    for (auto it = std::sregex_iterator(labels.begin(), labels.end(), kLabel); it != std::sregex_iterator();
         ++it) {
      s.labels[(*it)[1]] = (*it)[2];
    }
    const std::string value = m[4];
    s.value = value == "+Inf" ? HUGE_VAL : value == "-Inf" ? -HUGE_VAL : std::stod(value);
    samples.push_back(std::move(s));
  }
  return samples;
}

/// The value of the series `name` with exactly `labels`, if present.
std::optional<double> Find(const std::vector<Sample>& samples, const std::string& name,
                           const std::map<std::string, std::string>& labels = {}) {
  for (const Sample& s : samples) {
    if (s.name == name && s.labels == labels) return s.value;
  }
  return std::nullopt;
}

double ValueOr0(const std::vector<Sample>& samples, const std::string& name,
                const std::map<std::string, std::string>& labels = {}) {
  return Find(samples, name, labels).value_or(0.0);
}

/// Series whose name starts with `prefix` and whose labels include `subset`.
size_t CountSeries(const std::vector<Sample>& samples, const std::string& prefix,
                   const std::map<std::string, std::string>& subset = {}) {
  size_t n = 0;
  for (const Sample& s : samples) {
    if (s.name.rfind(prefix, 0) != 0) continue;
    bool match = true;
    for (const auto& [k, v] : subset) match = match && s.labels.count(k) && s.labels.at(k) == v;
    n += match;
  }
  return n;
}

std::string Hello(const std::string& robot) {
  return json{
      {"op", "hello"},
      {"protocol", 1},
      {"robot", robot},
      {"pose_source", "client"},
      {"sensors", json::array({{{"id", 0}, {"type", "cloud"}, {"T_base_sensor", {0, 0, 0, 0, 0, 0, 1}}}})},
      {"commit", {{"every_frames", 1}}}}
      .dump();
}

class MetricsTest : public MapfusedTest {
 public:
  std::vector<Sample> Scrape() {
    const testing::HttpResponse r = http().Get("/metrics");
    EXPECT_EQ(r.status, 200) << r.body.substr(0, 300);
    EXPECT_EQ(r.Header("content-type").rfind("text/plain; version=0.0.4", 0), 0u) << r.Header("content-type");
    return ParseExposition(r.body);
  }
};

// ---- HTTP exchanges ----

TEST_F(MetricsTest, RequestCounterGrowsByExactlyTheRequestsMade) {
  const int64_t id = CreateMap("counted", kResolution);
  const std::map<std::string, std::string> ok = {
      {"method", "GET"}, {"route", "/v1/maps/{id}"}, {"status", "200"}};
  const std::map<std::string, std::string> missing = {
      {"method", "GET"}, {"route", "/v1/maps/{id}"}, {"status", "404"}};
  const std::map<std::string, std::string> route = {{"method", "GET"}, {"route", "/v1/maps/{id}"}};
  const auto before = Scrape();
  for (int i = 0; i < kRequests; ++i) ASSERT_EQ(http().Get(MapPath(id)).status, 200);
  ASSERT_EQ(http().Get(MapPath(id + 100)).status, 404);  // another id: the same route pattern
  const auto after = Scrape();

  EXPECT_EQ(ValueOr0(after, "mapfuse_http_requests_total", ok) -
                ValueOr0(before, "mapfuse_http_requests_total", ok),
            kRequests);
  EXPECT_EQ(ValueOr0(after, "mapfuse_http_requests_total", missing) -
                ValueOr0(before, "mapfuse_http_requests_total", missing),
            1);
  // The histogram counts every exchange of the route, whatever its status; +Inf holds them all.
  EXPECT_EQ(ValueOr0(after, "mapfuse_http_request_duration_seconds_count", route) -
                ValueOr0(before, "mapfuse_http_request_duration_seconds_count", route),
            kRequests + 1);
  auto inf = route;
  inf["le"] = "+Inf";
  EXPECT_EQ(ValueOr0(after, "mapfuse_http_request_duration_seconds_bucket", inf),
            ValueOr0(after, "mapfuse_http_request_duration_seconds_count", route));
  EXPECT_GE(ValueOr0(after, "mapfuse_http_request_duration_seconds_sum", route), 0.0);
  // No series names a raw path (a number as a path segment).
  const std::regex raw_id(R"(/\d+(/|$))");
  for (const Sample& s : after) {
    if (s.labels.count("route"))
      EXPECT_FALSE(std::regex_search(s.labels.at("route"), raw_id)) << s.labels.at("route");
  }
}

TEST_F(MetricsTest, BytesInAndOutAreCountedPerRoute) {
  const int64_t id = CreateMap("bytes", kResolution);
  const std::string body = Floats(RoomScan(3, Eigen::Vector3f::Zero(), 500));
  const std::map<std::string, std::string> scans = {{"route", "/v1/maps/{id}/scans"}};
  const std::map<std::string, std::string> info = {{"route", "/v1/info"}};
  const auto before = Scrape();
  uint64_t answered = 0;
  for (int i = 0; i < 3; ++i) {
    const auto r = http().Post(MapPath(id, "/scans?origin=0,0,0"), body, "application/octet-stream");
    ASSERT_EQ(r.status, 200) << r.body;
  }
  const auto r = http().Get("/v1/info");
  ASSERT_EQ(r.status, 200);
  answered += r.body.size();
  const auto after = Scrape();
  EXPECT_EQ(ValueOr0(after, "mapfuse_http_request_bytes_total", scans) -
                ValueOr0(before, "mapfuse_http_request_bytes_total", scans),
            3.0 * body.size());
  EXPECT_EQ(ValueOr0(after, "mapfuse_http_response_bytes_total", info) -
                ValueOr0(before, "mapfuse_http_response_bytes_total", info),
            static_cast<double>(answered));
  // Three versions committed to the map.
  EXPECT_EQ(ValueOr0(after, "mapfuse_map_versions_total", {{"map", std::to_string(id)}}), 3);
}

TEST_F(MetricsTest, UnknownPathsAndMethodsDoNotAddSeries) {
  const std::map<std::string, std::string> unmatched = {
      {"method", "GET"}, {"route", "unmatched"}, {"status", "404"}};
  ASSERT_EQ(http().Get("/no/such/path").status, 404);
  ASSERT_EQ(http().Request("FROBNICATE", "/no/such/path").status, 404);
  (void)Scrape();  // the scrape's own series exist from here on
  const auto before = Scrape();
  for (int i = 0; i < kUnknownPaths; ++i) {
    const std::string path = "/no/such/path/" + std::to_string(i) + "?q=" + std::to_string(i);
    ASSERT_EQ(http().Get(path).status, 404);
    ASSERT_EQ(http().Request("FROB" + std::to_string(i % 10), path).status, 404);
  }
  const auto after = Scrape();
  EXPECT_EQ(after.size(), before.size()) << "series were added by unknown paths or methods";
  EXPECT_EQ(CountSeries(after, "mapfuse_http_"), CountSeries(before, "mapfuse_http_"));
  EXPECT_EQ(ValueOr0(after, "mapfuse_http_requests_total", unmatched) -
                ValueOr0(before, "mapfuse_http_requests_total", unmatched),
            kUnknownPaths);
  const std::map<std::string, std::string> other = {
      {"method", "other"}, {"route", "unmatched"}, {"status", "404"}};
  EXPECT_EQ(ValueOr0(after, "mapfuse_http_requests_total", other) -
                ValueOr0(before, "mapfuse_http_requests_total", other),
            kUnknownPaths);
}

// ---- what is read at a scrape ----

TEST_F(MetricsTest, ProcessDatabaseAndConnectionGaugesAreReported) {
  const int64_t id = CreateMap("gauges", kResolution);
  InsertBinary(id, RoomScan(1, Eigen::Vector3f::Zero(), 200), Eigen::Vector3f::Zero());
  const auto samples = Scrape();
  EXPECT_GT(ValueOr0(samples, "process_resident_memory_bytes"), 1e6);
  EXPECT_GT(ValueOr0(samples, "process_virtual_memory_bytes"),
            ValueOr0(samples, "process_resident_memory_bytes"));
  EXPECT_GE(ValueOr0(samples, "process_open_fds"), 4);  // stdio, the listener, the database, this client
  EXPECT_GT(ValueOr0(samples, "mapfuse_database_bytes", {{"file", "main"}}), 0);
  EXPECT_TRUE(Find(samples, "mapfuse_database_bytes", {{"file", "wal"}}));
  EXPECT_GE(ValueOr0(samples, "mapfuse_connections_open"), 1);  // this client's
  EXPECT_EQ(ValueOr0(samples, "mapfuse_maps"), 1);
  EXPECT_EQ(ValueOr0(samples, "mapfuse_map_versions_total", {{"map", std::to_string(id)}}), 1);
  EXPECT_GT(ValueOr0(samples, "mapfuse_map_leaves", {{"map", std::to_string(id)}}), 0);

  // A second connection is counted while it is open.
  testing::HttpClient second = server().Client();
  ASSERT_EQ(second.Get("/healthz").status, 200);
  EXPECT_GE(ValueOr0(Scrape(), "mapfuse_connections_open"), 2);

  // A deleted map's series go with it.
  ASSERT_EQ(http().Delete(MapPath(id)).status, 204);
  const auto gone = Scrape();
  EXPECT_EQ(CountSeries(gone, "mapfuse_map_", {{"map", std::to_string(id)}}), 0u);
  EXPECT_EQ(ValueOr0(gone, "mapfuse_maps"), 0);
}

TEST_F(MetricsTest, StreamingSessionSeriesExistWhileTheSessionLives) {
  const int64_t id = CreateMap("streamed", kResolution);
  testing::WsClient ws(server().port(), "/v1/maps/" + std::to_string(id) + "/stream");
  ws.SendText(Hello("metered"));
  const std::string session = ReceiveOp(ws, "welcome")["session"].get<std::string>();
  ASSERT_FALSE(session.empty());
  const core::Pose3 I = core::Pose3::Identity();
  const std::string payload = CloudPayload(RoomScan(2, Eigen::Vector3f::Zero(), 300));
  uint64_t version = 0;
  for (int i = 1; i <= kFrames; ++i) {
    ws.SendBinary(Frame(kCloud, i, i, 0, payload, &I));
    version = ReceiveOp(ws, "ack")["version"].get<uint64_t>();
  }
  const std::map<std::string, std::string> labels = {{"map", std::to_string(id)}, {"session", session}};
  const auto live = Scrape();
  EXPECT_EQ(ValueOr0(live, "mapfuse_stream_sessions"), 1);
  EXPECT_EQ(Find(live, "mapfuse_stream_frames_received_total", labels), kFrames);
  EXPECT_EQ(Find(live, "mapfuse_stream_frames_fused_total", labels), kFrames);
  EXPECT_EQ(Find(live, "mapfuse_stream_queue_depth", labels), 0);  // every frame acknowledged
  EXPECT_EQ(Find(live, "mapfuse_stream_session_connected", labels), 1);
  auto queue_full = labels;
  queue_full["reason"] = "queue_full";
  EXPECT_EQ(Find(live, "mapfuse_stream_frames_rejected_total", queue_full), 0);
  EXPECT_EQ(ValueOr0(live, "mapfuse_map_versions_total", {{"map", std::to_string(id)}}), version);
  EXPECT_GE(ValueOr0(live, "mapfuse_connections_open"), 2);  // this client and the stream

  ws.SendText(R"({"op":"bye"})");
  ReceiveOp(ws, "bye");
  const auto ended = Scrape();
  EXPECT_EQ(CountSeries(ended, "mapfuse_stream_", {{"session", session}}), 0u);
  EXPECT_EQ(ValueOr0(ended, "mapfuse_stream_sessions"), 0);
  EXPECT_EQ(ValueOr0(ended, "mapfuse_map_versions_total", {{"map", std::to_string(id)}}), version);
}

// ---- request ids and JSON logs ----

TEST_F(MetricsTest, ResponsesEchoAValidRequestIdOrGetANewOne) {
  EXPECT_EQ(http().Get("/healthz", {{"X-Request-Id", "robot-7.req:42"}}).Header("x-request-id"),
            "robot-7.req:42");
  const std::string bad = http().Get("/healthz", {{"X-Request-Id", "has space"}}).Header("x-request-id");
  EXPECT_NE(bad, "has space");
  EXPECT_FALSE(bad.empty());
  const std::string too_long(200, 'a');
  EXPECT_NE(http().Get("/healthz", {{"X-Request-Id", too_long}}).Header("x-request-id"), too_long);
  std::set<std::string> ids;
  for (int i = 0; i < 20; ++i) ids.insert(http().Get("/no/such/path").Header("x-request-id"));
  EXPECT_EQ(ids.size(), 20u) << "generated ids repeat";
  EXPECT_EQ(ids.count(""), 0u);
}

TEST_F(MetricsTest, JsonLogLinesParseAndCarryTheEchoedRequestId) {
  Start({"--log-format", "json"});
  const testing::HttpResponse given = http().Get("/v1/maps?probe=1", {{"X-Request-Id", "soak-0001"}});
  ASSERT_EQ(given.status, 200);
  ASSERT_EQ(given.Header("x-request-id"), "soak-0001");
  const testing::HttpResponse generated = http().Get("/no/such/\xff\xfe/path");  // not UTF-8
  ASSERT_EQ(generated.status, 404);
  const std::string generated_id = generated.Header("x-request-id");
  ASSERT_FALSE(generated_id.empty());
  ASSERT_EQ(server().Terminate(), 0);

  std::istringstream log(server().stderr_text());
  std::string line;
  int lines = 0;
  json given_line, generated_line;
  while (std::getline(log, line)) {
    if (line.empty()) continue;
    ++lines;
    const json j = json::parse(line, nullptr, false);
    ASSERT_TRUE(j.is_object()) << "not a JSON object: " << line;
    EXPECT_TRUE(j.contains("time") && j.contains("level") && j.contains("msg")) << line;
    if (j.value("request_id", "") == "soak-0001") given_line = j;
    if (j.value("request_id", "") == generated_id) generated_line = j;
  }
  EXPECT_GE(lines, 4);  // listening, two requests, stopped
  EXPECT_EQ(given_line.value("msg", ""), "request") << given_line.dump();
  EXPECT_EQ(given_line.value("method", ""), "GET");
  EXPECT_EQ(given_line.value("target", ""), "/v1/maps?probe=1");
  EXPECT_EQ(given_line.value("route", ""), "/v1/maps");
  EXPECT_EQ(given_line.value("status", 0), 200);
  EXPECT_TRUE(given_line.contains("latency_ms"));
  EXPECT_EQ(generated_line.value("status", 0), 404) << generated_line.dump();
  EXPECT_EQ(generated_line.value("route", ""), "unmatched");
}

TEST_F(MetricsTest, TextLogLinesCarryTheRequestId) {
  ASSERT_EQ(http().Get("/healthz", {{"X-Request-Id", "text-id-1"}}).status, 200);
  ASSERT_EQ(server().Terminate(), 0);
  const std::regex line(R"(\n\S+ INFO 127\.0\.0\.1:\d+ GET /healthz 200 \d+\.\d{3}ms \d+B rid=text-id-1\n)");
  EXPECT_TRUE(std::regex_search(server().stderr_text(), line)) << server().stderr_text();
}

TEST(MetricsConfigTest, BadLogFormatExitsWith2NamingTheKey) {
  try {
    testing::ServerProcess server({"--log-format", "yaml"});
    FAIL() << "started with --log-format yaml";
  } catch (const std::runtime_error& e) {
    const std::string failure = e.what();
    EXPECT_NE(failure.find("exited with status 2"), std::string::npos) << failure;
    EXPECT_NE(failure.find("'log-format'"), std::string::npos) << failure;
  }
}

}  // namespace
}  // namespace mapfuse::e2e
