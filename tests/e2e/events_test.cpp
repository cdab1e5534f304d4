// The viewer's server side, against a real mapfused: the event stream GET /v1/maps/{id}/events
// (Server-Sent Events: version, sessions, pose and deleted events, replay after Last-Event-ID) and
// the sessions endpoint GET /v1/maps/{id}/sessions (current pose and trajectory per session).
#include <arpa/inet.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <optional>
#include <stdexcept>

#include "stream_fixture.h"

namespace mapfuse::e2e {
namespace {

constexpr double kResolution = 0.1;

/// A blocking Server-Sent Events reader over a POSIX socket.
class SseClient {
 public:
  struct Event {
    std::string id, type;
    json data;
  };

  SseClient(uint16_t port, const std::string& target, const std::string& extra_headers = {}) {
    fd_ = ::socket(AF_INET, SOCK_STREAM, 0);
    sockaddr_in addr{};
    addr.sin_family = AF_INET;
    addr.sin_port = htons(port);
    addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    if (::connect(fd_, reinterpret_cast<sockaddr*>(&addr), sizeof addr) != 0)
      throw std::runtime_error("connect");
    const std::string request = "GET " + target +
                                " HTTP/1.1\r\nHost: 127.0.0.1\r\nAccept: text/event-stream\r\n" +
                                extra_headers + "\r\n";
    if (::send(fd_, request.data(), request.size(), MSG_NOSIGNAL) != static_cast<ssize_t>(request.size())) {
      throw std::runtime_error("send");
    }
    while (buffer_.find("\r\n\r\n") == std::string::npos) {
      if (!Fill()) throw std::runtime_error("closed before the response header: " + buffer_);
    }
    const size_t end = buffer_.find("\r\n\r\n");
    head_ = buffer_.substr(0, end);
    buffer_.erase(0, end + 4);
    status_ = std::stoi(head_.substr(9, 3));
  }
  ~SseClient() { ::close(fd_); }
  /// Half-closes: tells the server this client sends nothing more (it still reads).
  void ShutdownWrite() { ::shutdown(fd_, SHUT_WR); }

  int status() const { return status_; }
  const std::string& head() const { return head_; }
  /// The rest of a non-stream answer (an error body), read until the server closes or Content-Length.
  std::string Body() {
    const size_t at = head_.find("Content-Length: ");
    const size_t length = at == std::string::npos ? 0 : std::stoul(head_.substr(at + 16));
    while (buffer_.size() < length && Fill()) {
    }
    return buffer_;
  }

  /// The next block up to a blank line, raw (an event, a comment or the retry hint); nullopt once
  /// the server has closed.
  std::optional<std::string> NextBlock() {
    for (;;) {
      const size_t end = buffer_.find("\n\n");
      if (end == std::string::npos) {
        if (!Fill()) return std::nullopt;
        continue;
      }
      std::string block = buffer_.substr(0, end);
      buffer_.erase(0, end + 2);
      return block;
    }
  }

  /// The next event (comments and retry lines skipped); nullopt once the server has closed.
  std::optional<Event> Next() {
    for (;;) {
      const auto raw = NextBlock();
      if (!raw) return std::nullopt;
      const std::string& block = *raw;
      Event e;
      std::string data;
      size_t start = 0;
      while (start < block.size()) {
        size_t nl = block.find('\n', start);
        if (nl == std::string::npos) nl = block.size();
        const std::string line = block.substr(start, nl - start);
        start = nl + 1;
        if (line.rfind("id: ", 0) == 0) e.id = line.substr(4);
        if (line.rfind("event: ", 0) == 0) e.type = line.substr(7);
        if (line.rfind("data: ", 0) == 0) data += line.substr(6);
      }
      if (e.type.empty()) continue;  // a comment (heartbeat) or the retry hint
      e.data = json::parse(data);
      return e;
    }
  }

  /// The next event of `type`, skipping others.
  Event NextOf(const std::string& type) {
    for (;;) {
      auto e = Next();
      if (!e) throw std::runtime_error("stream closed waiting for a " + type + " event");
      if (e->type == type) return *e;
    }
  }

 private:
  bool Fill() {
    pollfd p{fd_, POLLIN, 0};
    if (::poll(&p, 1, 60'000) <= 0) throw std::runtime_error("no event within 60 s");
    char chunk[8192];
    const ssize_t n = ::recv(fd_, chunk, sizeof chunk, 0);
    if (n <= 0) return false;
    buffer_.append(chunk, static_cast<size_t>(n));
    return true;
  }

  int fd_ = -1;
  int status_ = 0;
  std::string head_;
  std::string buffer_;
};

core::Points3f Wall(float x) {
  core::Points3f points;
  for (float y = -1.0f; y <= 1.0f; y += 0.05f)
    for (float z = 0.0f; z <= 1.0f; z += 0.05f) points.emplace_back(x, y, z);
  return points;
}

std::string EventsPath(int64_t id, const std::string& query = {}) {
  return "/v1/maps/" + std::to_string(id) + "/events" + query;
}

TEST_F(MapfusedTest, EventStreamStartsWithTheStateAndAnnouncesEachNewVersion) {
  const int64_t id = CreateMap("events", kResolution);
  InsertBinary(id, Wall(2.0f), Eigen::Vector3f(0, 0, 0.5f));
  SseClient sse(server().port(), EventsPath(id));
  ASSERT_EQ(sse.status(), 200) << sse.head();
  EXPECT_NE(sse.head().find("Content-Type: text/event-stream"), std::string::npos) << sse.head();
  const auto state = sse.Next();
  ASSERT_TRUE(state);
  EXPECT_EQ(state->type, "version");
  EXPECT_EQ(state->data["version"], 1);
  EXPECT_EQ(state->data["current"], true);
  const auto sessions = sse.Next();
  ASSERT_TRUE(sessions);
  EXPECT_EQ(sessions->type, "sessions");
  EXPECT_EQ(sessions->data["live_sessions"], 0);
  EXPECT_EQ(sessions->data["sessions"], json::array());

  for (uint64_t expected = 2; expected <= 3; ++expected) {
    const json answer = PostJson(
        MapPath(id, "/scans"),
        {{"origin", {0, 0, 0.5}}, {"points", {{1.0 + expected, 0.3, 0.2}, {1.0 + expected, -0.3, 0.4}}}});
    ASSERT_EQ(answer["version"], expected);
    const auto e = sse.Next();
    ASSERT_TRUE(e);
    EXPECT_EQ(e->type, "version");
    EXPECT_EQ(e->data["version"], expected);
    EXPECT_EQ(e->data["map_id"], id);
    EXPECT_EQ(e->data["changed_leaves"], answer["changed_leaves"]);
    EXPECT_EQ(e->data["source"]["kind"], "scan");
    EXPECT_FALSE(e->data.contains("current"));
    EXPECT_GT(std::stoull(e->id), std::stoull(state->id));
  }
  // A change that changes nothing makes no version and no event; the next real one comes next.
  EXPECT_EQ(PostJson(MapPath(id, "/scans"), {{"origin", {0, 0, 0.5}}, {"points", json::array()}})["version"], 3);
  PostJson(MapPath(id, "/scans"), {{"origin", {0, 0, 0.5}}, {"points", {{-2.0, 0.0, 0.0}}}});
  const auto next = sse.Next();  // the very next event, not the next of its type
  ASSERT_TRUE(next);
  EXPECT_EQ(next->type, "version");
  EXPECT_EQ(next->data["version"], 4);
}

TEST_F(MapfusedTest, EventStreamReplaysWhatAReconnectingWatcherMissed) {
  const int64_t id = CreateMap("replay", kResolution);
  std::string last_id;
  {
    SseClient sse(server().port(), EventsPath(id));
    last_id = sse.NextOf("sessions").id;
  }
  InsertBinary(id, Wall(2.0f), Eigen::Vector3f(0, 0, 0.5f));
  InsertBinary(id, Wall(3.0f), Eigen::Vector3f(0, 0, 0.5f));
  for (const bool header : {true, false}) {
    SseClient sse(server().port(), header ? EventsPath(id) : EventsPath(id, "?after=" + last_id),
                  header ? "Last-Event-ID: " + last_id + "\r\n" : "");
    ASSERT_EQ(sse.status(), 200);
    const auto first = sse.Next();
    const auto second = sse.Next();
    ASSERT_TRUE(first && second);
    EXPECT_EQ(first->type, "version");
    EXPECT_EQ(first->data["version"], 1);
    EXPECT_FALSE(first->data.contains("current"));  // replayed, not the state
    EXPECT_EQ(second->data["version"], 2);
  }
  // An id from before this server ran (or long gone from the history): the state instead.
  SseClient old(server().port(), EventsPath(id, "?after=5"));
  const auto state = old.Next();
  ASSERT_TRUE(state);
  EXPECT_EQ(state->data["version"], 2);
  EXPECT_EQ(state->data["current"], true);
}

TEST_F(MapfusedTest, DeletingTheMapEndsItsEventStream) {
  const int64_t id = CreateMap("doomed", kResolution);
  SseClient sse(server().port(), EventsPath(id));
  sse.NextOf("sessions");
  ASSERT_EQ(http().Delete(MapPath(id)).status, 204);
  const auto e = sse.Next();
  ASSERT_TRUE(e);
  EXPECT_EQ(e->type, "deleted");
  EXPECT_EQ(e->data["map_id"], id);
  EXPECT_FALSE(sse.Next()) << "the server closes the stream after the deleted event";
}

TEST_F(MapfusedTest, EventStreamRejectsBadRequestsWithJsonErrors) {
  const int64_t id = CreateMap("bad", kResolution);
  {
    SseClient sse(server().port(), EventsPath(id + 100));
    EXPECT_EQ(sse.status(), 404);
    EXPECT_EQ(json::parse(sse.Body())["error"]["code"], "map_not_found");
  }
  {
    SseClient sse(server().port(), EventsPath(id, "?after=abc"));
    EXPECT_EQ(sse.status(), 400);
    EXPECT_EQ(json::parse(sse.Body())["error"]["code"], "invalid_parameter");
  }
  {
    SseClient sse(server().port(), EventsPath(id), "Last-Event-ID: -3\r\n");
    EXPECT_EQ(sse.status(), 400);
    EXPECT_EQ(json::parse(sse.Body())["error"]["code"], "invalid_parameter");
  }
  ExpectError(http().Get("/v1/maps/x/events"), 404, "map_not_found");
  ExpectError(http().Post(EventsPath(id), "{}"), 405, "method_not_allowed");
  // HEAD (or a client that cannot stream) gets the state events and the end of the body.
  auto head = http().Request("HEAD", EventsPath(id));
  EXPECT_EQ(head.status, 200);
  EXPECT_EQ(head.Header("content-type"), "text/event-stream");
  ExpectError(http().Get(MapPath(id + 100, "/sessions")), 404, "map_not_found");
  ExpectError(http().Get(MapPath(id, "/sessions?trajectory=maybe")), 400, "invalid_parameter");
}

TEST_F(MapfusedTest, SessionsReportPosesAndTrajectoriesAlsoAsEvents) {
  const int64_t id = CreateMap("robots", kResolution);
  SseClient sse(server().port(), EventsPath(id));
  sse.NextOf("sessions");
  constexpr int kFrames = 12;
  testing::WsClient ws(server().port(), "/v1/maps/" + std::to_string(id) + "/stream");
  ws.SendText(json{
      {"op", "hello"},
      {"protocol", 1},
      {"robot", "scout"},
      {"pose_source", "client"},
      {"sensors", json::array({{{"id", 0}, {"type", "cloud"}, {"T_base_sensor", {0, 0, 0, 0, 0, 0, 1}}}})},
      {"commit", {{"every_frames", 4}, {"every_s", 3600}}}}
                  .dump());
  const std::string session = ReceiveOp(ws, "welcome").value("session", "");
  const json created = sse.NextOf("sessions").data;
  EXPECT_EQ(created["live_sessions"], 1);
  ASSERT_EQ(created["sessions"].size(), 1u);
  EXPECT_EQ(created["sessions"][0]["id"], session);
  EXPECT_EQ(created["sessions"][0]["robot"], "scout");

  std::vector<core::Pose3> poses;
  for (int i = 0; i < kFrames; ++i) {
    core::Pose3 T = core::Pose3::Identity();
    T.translation() = Eigen::Vector3d(0.25 * i, 0.1, 0.5);  // 0.25 m apart: every pose is kept
    poses.push_back(T);
    core::Points3f points;
    for (float y = -0.5f; y <= 0.5f; y += 0.1f) points.emplace_back(2.0f, y, 0.0f);
    ws.SendBinary(Frame(kCloud, i + 1, 1000 * (i + 1), 0, CloudPayload(points), &T));
  }
  for (int i = 0; i < kFrames; ++i) ReceiveOp(ws, "ack");

  // Three commits of four frames: three pose events, each with the trail points since the last.
  json trail = json::array();
  for (int commit = 0; commit < 3; ++commit) {
    const json pose = sse.NextOf("pose").data;
    EXPECT_EQ(pose["session"], session);
    EXPECT_EQ(pose["robot"], "scout");
    EXPECT_EQ(pose["trajectory_from"], trail.size());
    for (const auto& p : pose["trajectory"]) trail.push_back(p);
    EXPECT_EQ(pose["trajectory_points"], trail.size());
    EXPECT_EQ(pose["pose"]["stamp_ns"], 1000 * 4 * (commit + 1));
  }
  ASSERT_EQ(trail.size(), static_cast<size_t>(kFrames));
  EXPECT_NEAR(trail[5][0].get<double>(), 1.25, 1e-9);

  const json all = Json(http().Get(MapPath(id, "/sessions")));
  EXPECT_EQ(all["live_sessions"], 1);
  ASSERT_EQ(all["sessions"].size(), 1u);
  const json& s = all["sessions"][0];
  EXPECT_EQ(s["id"], session);
  EXPECT_EQ(s["connected"], true);
  EXPECT_EQ(s["frames_fused"], kFrames);
  EXPECT_EQ(s["poses_seen"], kFrames);
  EXPECT_EQ(s["trajectory"], trail);
  const auto last = core::PoseToArray(poses.back());
  for (int k = 0; k < 7; ++k) EXPECT_NEAR(s["pose"]["T_map_base"][k].get<double>(), last[k], 1e-9) << k;
  EXPECT_EQ(s["pose"]["stamp_ns"], 1000 * kFrames);
  const json brief = Json(http().Get(MapPath(id, "/sessions?trajectory=false")));
  EXPECT_FALSE(brief["sessions"][0].contains("trajectory"));
  EXPECT_EQ(brief["sessions"][0]["trajectory_points"], kFrames);

  // The map listing counts it; after bye the session ends and a sessions event says so.
  EXPECT_EQ(Json(http().Get(MapPath(id)))["live_sessions"], 1);
  ws.SendText(R"({"op":"bye"})");
  ReceiveOp(ws, "bye");
  for (;;) {
    const json update = sse.NextOf("sessions").data;
    if (update["live_sessions"] == 0) break;
  }
}

TEST_F(MapfusedTest, ASessionThatLosesItsConnectionIsAnnouncedAtOnce) {
  const int64_t id = CreateMap("flaky link", kResolution);
  SseClient sse(server().port(), EventsPath(id));
  sse.NextOf("sessions");
  {
    testing::WsClient ws(server().port(), "/v1/maps/" + std::to_string(id) + "/stream");
    ws.SendText(json{{"op", "hello"},
                     {"protocol", 1},
                     {"robot", "scout"},
                     {"pose_source", "client"},
                     {"sensors", json::array({{{"id", 0}, {"type", "cloud"}, {"T_base_sensor", {0, 0, 0, 0, 0, 0, 1}}}})}}
                    .dump());
    ReceiveOp(ws, "welcome");
    const json started = sse.NextOf("sessions").data;
    EXPECT_EQ(started["live_sessions"], 1);
    EXPECT_EQ(started["sessions"][0]["connected"], true);
  }  // the TCP connection drops without a bye
  // Announced when the connection goes, not when the session is reaped after its resume grace.
  const json dropped = sse.NextOf("sessions").data;
  EXPECT_EQ(dropped["live_sessions"], 1);  // still resumable
  EXPECT_EQ(dropped["sessions"][0]["connected"], false);
}

TEST_F(MapfusedTest, LongSessionsKeepABoundedEvenlyThinnedTrajectory) {
  const int64_t id = CreateMap("long run", kResolution);
  constexpr int kFrames = 5000;  // more poses than a trail keeps (2048)
  testing::WsClient ws(server().port(), "/v1/maps/" + std::to_string(id) + "/stream");
  ws.SendText(json{
      {"op", "hello"},
      {"protocol", 1},
      {"robot", "marathon"},
      {"pose_source", "client"},
      {"sensors", json::array({{{"id", 0}, {"type", "cloud"}, {"T_base_sensor", {0, 0, 0, 0, 0, 0, 1}}}})},
      {"commit", {{"every_frames", 500}}},
      {"queue", {{"max_frames", 1000}}}}
                  .dump());
  ReceiveOp(ws, "welcome");
  const core::Points3f point = {Eigen::Vector3f(0.0f, 2.0f, 0.0f)};
  int acked = 0;
  for (int i = 0; i < kFrames; ++i) {
    core::Pose3 T = core::Pose3::Identity();
    T.translation() = Eigen::Vector3d(0.1 * (i % 100), 0.001 * i, 0.0);  // 0.1 m steps, back and forth
    ws.SendBinary(Frame(kCloud, i + 1, i + 1, 0, CloudPayload(point), &T));
    if (i % 500 == 499) {  // stay inside the session's queue
      for (; acked <= i; ++acked) ReceiveOp(ws, "ack");
    }
  }
  for (; acked < kFrames; ++acked) ReceiveOp(ws, "ack");
  const json s = Json(http().Get(MapPath(id, "/sessions")))["sessions"][0];
  EXPECT_EQ(s["poses_seen"], kFrames);
  const size_t kept = s["trajectory"].size();
  EXPECT_EQ(s["trajectory_points"], kept);
  EXPECT_LE(kept, 2048u);
  EXPECT_GE(kept, 1024u);  // thinned by halves, never below half the bound
  EXPECT_GT(s["trajectory_step_m"].get<double>(), 0.05);
  EXPECT_NEAR(s["trajectory"][0][0].get<double>(), 0.0, 1e-9);  // the start is kept
  EXPECT_NEAR(s["pose"]["T_map_base"][1].get<double>(), 0.001 * (kFrames - 1), 1e-9);
}

TEST_F(MapfusedTest, LargeSourcesAreCutFromEventsAndAHalfClosedWatcherKeepsItsStream) {
  const int64_t id = CreateMap("big source", kResolution);
  SseClient sse(server().port(), EventsPath(id));
  sse.NextOf("sessions");
  sse.ShutdownWrite();  // as some HTTP/1.0 clients and proxies do after the request
  // A scan's "source" is the client's; events carry at most 4 KiB of it.
  json body = {{"origin", {0, 0, 0.5}}, {"points", {{2.0, 0.0, 0.0}}}, {"source", {{"note", std::string(100000, 'x')}}}};
  PostJson(MapPath(id, "/scans"), body);
  const auto e = sse.NextOf("version");
  EXPECT_EQ(e.data["version"], 1);
  EXPECT_EQ(e.data["source"]["truncated"], true);
  EXPECT_EQ(e.data["source"]["kind"], "scan");
  EXPECT_GT(e.data["source"]["bytes"].get<uint64_t>(), 100000u);
  // The stored version keeps all of it.
  const json versions = Json(http().Get(MapPath(id, "/versions")));
  EXPECT_EQ(versions["versions"][1]["source"]["client"]["note"].get<std::string>().size(), 100000u);
  // Deeply nested request bodies are refused, not recursed into.
  std::string deep = R"({"origin":[0,0,0.5],"points":[],"source":)";
  for (int i = 0; i < 100000; ++i) deep += "[";
  ExpectError(http().Post(MapPath(id, "/scans"), deep), 400, "invalid_json");
  EXPECT_EQ(http().Get("/healthz").status, 200);
}

TEST_F(MapfusedTest, IdleEventStreamsGetHeartbeatComments) {
  const int64_t id = CreateMap("quiet", kResolution);
  SseClient sse(server().port(), EventsPath(id));
  EXPECT_EQ(sse.NextBlock(), "retry: 1000");
  sse.NextOf("sessions");
  // Nothing happens on the map: the next thing on the wire is a comment (after 15 s).
  EXPECT_EQ(sse.NextBlock(), ": heartbeat");
  InsertBinary(id, Wall(2.0f), Eigen::Vector3f(0, 0, 0.5f));
  EXPECT_EQ(sse.NextOf("version").data["version"], 1);
}

TEST_F(MapfusedTest, ServerStopsCleanlyWithOpenEventStreams) {
  // A shutdown that waited for the streams to end by themselves would take the full 60 s, longer
  // than Terminate() waits before it kills (and fails).
  server().Restart({"--shutdown-timeout-s", "60"});
  Reconnect();
  const int64_t id = CreateMap("watched", kResolution);
  SseClient first(server().port(), EventsPath(id));
  SseClient second(server().port(), EventsPath(id));
  first.NextOf("sessions");
  second.NextOf("sessions");
  EXPECT_EQ(server().Terminate(), 0);
  EXPECT_FALSE(first.Next());
  EXPECT_FALSE(second.Next());
}

}  // namespace
}  // namespace mapfuse::e2e
