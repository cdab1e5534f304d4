// Pose corrections re-fuse the map (issue 10, docs/refusion.md), end to end: robots stream with
// drifting or noisy poses, a correction (REST JSON, TUM text, or the stream's pose_correction op)
// sets their true poses, and the map must then equal, byte for byte in its .ot export (every leaf,
// state and log-odds), a map fused with the true poses from the start.
#include <signal.h>

#include <atomic>
#include <cmath>
#include <random>
#include <sstream>
#include <thread>

#include "mapfuse/tools/carmen.h"
#include "stream_fixture.h"

namespace mapfuse::e2e {
namespace {

constexpr double kRes = 0.1;

core::CameraIntrinsics SmallCamera() {
  core::CameraIntrinsics k;
  k.width = 64;
  k.height = 48;
  k.fx = k.fy = 50.0;
  k.cx = 31.5;
  k.cy = 23.5;
  return k;
}

// A drift that grows with the frame index: 2 cm and 0.6 degrees of yaw per frame.
core::Pose3 Drifted(const core::Pose3& truth, int i) {
  core::Pose3 drift = core::Pose3::Identity();
  drift.translation() = Eigen::Vector3d(0.02 * i, -0.01 * i, 0.0);
  drift.linear() = Eigen::AngleAxisd(0.0105 * i, Eigen::Vector3d::UnitZ()).toRotationMatrix();
  return drift * truth;
}

json DepthHello(const core::CameraIntrinsics& k, const std::string& robot) {
  return {{"op", "hello"},
          {"protocol", 1},
          {"robot", robot},
          {"sensors",
           {{{"id", 0},
             {"type", "depth"},
             {"intrinsics", {{"fx", k.fx}, {"fy", k.fy}, {"cx", k.cx}, {"cy", k.cy}, {"width", k.width}, {"height", k.height}}},
             {"max_range_m", 6.0}}}},
          {"commit", {{"every_frames", 3}}}};
}

json PoseJson(const core::Pose3& T) { return core::PoseToArray(T); }

class RefusionTest : public MapfusedTest {
 protected:
  // Streams `frames` depth frames of the simulated room, frame i at poses(i); returns the session id.
  std::string StreamDepth(int64_t map, int frames, const std::function<core::Pose3(int)>& poses,
                          const std::string& robot = "r") {
    const core::CameraIntrinsics k = SmallCamera();
    testing::WsClient ws(server().port(), MapPath(map, "/stream"));
    ws.SendText(DepthHello(k, robot).dump());
    const json welcome = ReceiveOp(ws, "welcome");
    for (int i = 0; i < frames; ++i) {
      const core::Pose3 truth = CameraPose(i);
      const core::Pose3 sent = poses(i);
      ws.SendBinary(Frame(kDepth, i + 1, 1'000'000'000LL + i * 100'000'000LL, 0,
                          DepthPayload(RenderDepth(k, truth), k.width, k.height, 5000.0f), &sent));
    }
    ws.SendText(R"({"op":"flush"})");
    for (int i = 0; i < frames; ++i) EXPECT_EQ(ReceiveOp(ws, "ack").value("seq", 0), i + 1);
    ws.SendText(R"({"op":"bye"})");
    return welcome.value("session", "");
  }

  std::string Ot(int64_t map, std::optional<uint64_t> version = std::nullopt) {
    std::string target = MapPath(map, "/octomap.ot");
    if (version) target += "?version=" + std::to_string(*version);
    const auto r = http().Get(target);
    EXPECT_EQ(r.status, 200) << r.body.substr(0, 200);
    return r.body;
  }

  // Byte-equal .ot exports (every leaf, state and log-odds); prints sizes, not the bytes.
  void ExpectSameMap(int64_t a, int64_t b, std::optional<uint64_t> b_version = std::nullopt) {
    const std::string x = Ot(a), y = Ot(b, b_version);
    EXPECT_TRUE(x == y) << "map " << a << " (" << x.size() << " bytes) differs from map " << b << " ("
                        << y.size() << " bytes)";
  }
  void ExpectDifferentMaps(int64_t a, int64_t b) {
    ASSERT_FALSE(Ot(a) == Ot(b)) << "the drift must change the map, or the test proves nothing";
  }

  uint64_t Version(int64_t map) { return Json(http().Get(MapPath(map))).value("version", uint64_t{0}); }

  testing::HttpResponse PutTrajectory(int64_t map, const std::string& session, const std::string& body,
                                      const std::string& type = "application/json", const std::string& query = "") {
    return http().Put(MapPath(map, "/sessions/" + session + "/trajectory" + query), body, type);
  }

  static json NodesOf(int frames, const std::function<core::Pose3(int)>& poses) {
    json nodes = json::array();
    for (int i = 0; i < frames; ++i) nodes.push_back({{"node", i + 1}, {"T_map_base", PoseJson(poses(i))}});
    return nodes;
  }
};

constexpr int kFrames = 12;

TEST_F(RefusionTest, DriftThenLoopClosureGivesTheMapOfTheTruePosesExactly) {
  const int64_t drifting = CreateMap("drifting", kRes);
  const int64_t truth = CreateMap("truth", kRes);
  const std::string session = StreamDepth(drifting, kFrames, [](int i) { return Drifted(CameraPose(i), i); });
  StreamDepth(truth, kFrames, [](int i) { return CameraPose(i); });
  ASSERT_FALSE(session.empty());
  const uint64_t before = Version(drifting);
  ExpectDifferentMaps(drifting, truth);

  // The trajectory as stored: one node per frame (its seq), at the drifted poses.
  json stored = Json(http().Get(MapPath(drifting, "/sessions/" + session + "/trajectory")));
  ASSERT_EQ(stored["trajectory"].size(), static_cast<size_t>(kFrames)) << stored.dump().substr(0, 300);
  EXPECT_EQ(stored["trajectory"][3].value("node", 0), 4);
  EXPECT_EQ(stored["trajectory"][3].value("stamp_ns", int64_t{0}), 1'300'000'000LL);
  EXPECT_NEAR(stored["trajectory"][3]["T_map_base"][0].get<double>(),
              Drifted(CameraPose(3), 3).translation().x(), 1e-9);

  // The loop closes: the true poses of every node.
  const auto r = PutTrajectory(drifting, session, json{{"nodes", NodesOf(kFrames, CameraPose)}}.dump());
  ASSERT_EQ(r.status, 200) << r.body;
  const json outcome = Json(r);
  EXPECT_EQ(outcome.value("version", uint64_t{0}), before + 1);
  EXPECT_EQ(outcome.value("nodes_given", 0), kFrames);
  EXPECT_EQ(outcome.value("nodes_moved", 0), kFrames - 1);  // frame 0 had no drift
  EXPECT_EQ(outcome.value("frames_moved", 0), kFrames - 1);
  EXPECT_GT(outcome.value("changed_leaves", 0), 0);
  ExpectSameMap(drifting, truth);

  // One version, kind refusion, with what moved.
  const json versions = Json(http().Get(MapPath(drifting, "/versions")));
  const json last = versions["versions"].back();
  const json source = last["source"].is_string() ? json::parse(last["source"].get<std::string>()) : last["source"];
  EXPECT_EQ(source.value("kind", ""), "refusion") << last.dump();
  EXPECT_EQ(source.value("nodes_moved", 0), kFrames - 1);
  double max_translation = 0;
  for (int i = 0; i < kFrames; ++i) {
    max_translation = std::max(max_translation, (Drifted(CameraPose(i), i).translation() - CameraPose(i).translation()).norm());
  }
  EXPECT_NEAR(source.value("max_translation_m", 0.0), max_translation, 1e-9);
  EXPECT_NEAR(source.value("max_rotation_deg", 0.0), 0.0105 * 11 * 180 / M_PI, 1e-6);

  // Viewers get an ordinary diff from the version before: applied to it, it gives the new map.
  const core::ChangeSet diff = FetchDiff(drifting, before, before + 1);
  EXPECT_EQ(diff.size(), outcome.value("changed_leaves", uint64_t{0}));

  // The stored trajectory follows, also as TUM text.
  stored = Json(http().Get(MapPath(drifting, "/sessions/" + session + "/trajectory")));
  EXPECT_NEAR(stored["trajectory"][3]["T_map_base"][0].get<double>(), CameraPose(3).translation().x(), 1e-9);
  const auto tum = http().Get(MapPath(drifting, "/sessions/" + session + "/trajectory?format=tum"));
  ASSERT_EQ(tum.status, 200);
  EXPECT_NE(tum.body.find("\n1.300000000 "), std::string::npos) << tum.body.substr(0, 400);

  // Corrections by stamp, as TUM text: back to the drifted poses gives the map of before, exactly.
  std::ostringstream text;
  text.precision(17);
  for (int i = 0; i < kFrames; ++i) {
    const auto p = core::PoseToArray(Drifted(CameraPose(i), i));
    text << (1.0 + 0.1 * i);
    for (double v : p) text << ' ' << v;
    text << '\n';
  }
  const auto back = PutTrajectory(drifting, session, text.str(), "text/plain", "?stamp_tolerance_s=0.0005");
  ASSERT_EQ(back.status, 200) << back.body;
  EXPECT_EQ(Json(back).value("nodes_moved", 0), kFrames - 1);
  ExpectSameMap(drifting, drifting, before);

  // The same correction twice: nothing moves, no new version.
  const uint64_t now = Version(drifting);
  const auto again = PutTrajectory(drifting, session, text.str(), "text/plain", "?stamp_tolerance_s=0.0005");
  ASSERT_EQ(again.status, 200) << again.body;
  EXPECT_EQ(Json(again).value("nodes_moved", -1), 0);
  EXPECT_EQ(Version(drifting), now);

  // Everything survives a restart: the trajectory, the sessions list (ended), the map.
  const std::string final_map = Ot(drifting);
  server().Restart();
  Reconnect();
  EXPECT_TRUE(Ot(drifting) == final_map);
  const json sessions = Json(http().Get(MapPath(drifting, "/sessions")));
  ASSERT_EQ(sessions["sessions"].size(), 1u) << sessions.dump();
  EXPECT_EQ(sessions["sessions"][0].value("id", ""), session);
  EXPECT_FALSE(sessions["sessions"][0].value("live", true));
  EXPECT_FALSE(sessions["sessions"][0]["ended_ms"].is_null());
  EXPECT_EQ(sessions["sessions"][0].value("nodes", 0), kFrames);
  // And a correction after the restart still re-fuses from the stored records.
  ASSERT_EQ(PutTrajectory(drifting, session, json{{"nodes", NodesOf(kFrames, CameraPose)}}.dump()).status, 200);
  ExpectSameMap(drifting, truth);
}

TEST_F(RefusionTest, TwoRobotsOnlyTheCorrectedOneMoves) {
  const int64_t shared = CreateMap("shared", kRes);
  const int64_t truth = CreateMap("truth", kRes);
  // Robot a drifts; robot b has true poses but sees the room from shifted places (frames 3..8).
  auto b_pose = [](int i) { return CameraPose(i + 3); };
  const std::string a = StreamDepth(shared, 8, [](int i) { return Drifted(CameraPose(i), i); }, "a");
  const std::string b = StreamDepth(shared, 6, b_pose, "b");
  StreamDepth(truth, 8, CameraPose, "a");
  StreamDepth(truth, 6, b_pose, "b");
  ExpectDifferentMaps(shared, truth);
  const json b_before = Json(http().Get(MapPath(shared, "/sessions/" + b + "/trajectory")));

  const auto r = PutTrajectory(shared, a, json{{"nodes", NodesOf(8, CameraPose)}}.dump());
  ASSERT_EQ(r.status, 200) << r.body;
  // From the version of a's first moved frame on (frames 1-3: its first commit), every frame is
  // replayed: b's after a's, at their unchanged poses.
  EXPECT_EQ(Json(r).value("frames_replayed", 0), 8 + 6);
  EXPECT_EQ(Json(r).value("frames_moved", 0), 7);
  ExpectSameMap(shared, truth);
  EXPECT_EQ(Json(http().Get(MapPath(shared, "/sessions/" + b + "/trajectory"))), b_before);
  const json sessions = Json(http().Get(MapPath(shared, "/sessions?limit=1")));
  ASSERT_EQ(sessions["sessions"].size(), 1u);
  EXPECT_EQ(sessions["sessions"][0].value("id", ""), a);
  ASSERT_TRUE(sessions["next_after"].is_string());
  const json page2 = Json(http().Get(MapPath(shared, "/sessions?limit=1&after=" + sessions["next_after"].get<std::string>())));
  ASSERT_EQ(page2["sessions"].size(), 1u);
  EXPECT_EQ(page2["sessions"][0].value("id", ""), b);
  EXPECT_TRUE(page2["next_after"].is_null());
}

TEST_F(RefusionTest, StreamPoseCorrectionIsAppliedAndAnswered) {
  const int64_t map = CreateMap("live", kRes);
  const int64_t truth = CreateMap("truth", kRes);
  StreamDepth(truth, 6, CameraPose);
  const core::CameraIntrinsics k = SmallCamera();
  testing::WsClient ws(server().port(), MapPath(map, "/stream"));
  ws.SendText(DepthHello(k, "r").dump());
  ReceiveOp(ws, "welcome");
  for (int i = 0; i < 6; ++i) {
    const core::Pose3 sent = Drifted(CameraPose(i), i);
    ws.SendBinary(Frame(kDepth, i + 1, 1'000'000'000LL + i * 100'000'000LL, 0,
                        DepthPayload(RenderDepth(k, CameraPose(i)), k.width, k.height, 5000.0f), &sent));
  }
  ws.SendText(R"({"op":"flush"})");
  for (int i = 0; i < 6; ++i) ReceiveOp(ws, "ack");
  json correction = {{"op", "pose_correction"}, {"id", "loop-1"}, {"nodes", NodesOf(6, CameraPose)}};
  ws.SendText(correction.dump());
  const json applied = ReceiveOp(ws, "correction_applied");
  EXPECT_EQ(applied.value("id", ""), "loop-1");
  EXPECT_EQ(applied.value("nodes_moved", 0), 5);
  EXPECT_EQ(applied.value("version", uint64_t{0}), Version(map));
  ExpectSameMap(map, truth);
  // A bad one is answered with an error naming it; the session goes on.
  ws.SendText(R"({"op":"pose_correction","id":"bad","nodes":[{"node":99,"T_map_base":[0,0,0,0,0,0,1]}]})");
  const json error = ReceiveOp(ws, "error");
  EXPECT_EQ(error.value("code", ""), "node_not_found") << error.dump();
  EXPECT_EQ(error.value("correction", ""), "bad");
  ws.SendText(R"({"op":"stats"})");
  EXPECT_EQ(ReceiveOp(ws, "stats").value("acked", 0), 6);
}

TEST_F(RefusionTest, BadCorrectionsAreRefusedAndChangeNothing) {
  const int64_t map = CreateMap("m", kRes);
  const int64_t other = CreateMap("other", kRes);
  const std::string session = StreamDepth(map, 4, [](int i) { return Drifted(CameraPose(i), i); });
  const std::string other_session = StreamDepth(other, 2, CameraPose);
  const uint64_t version = Version(map);
  const std::string ot = Ot(map);
  const json good = {{"node", 1}, {"T_map_base", PoseJson(CameraPose(0))}};
  struct Case {
    std::string name, session, body, type, query;
    int status;
    std::string code;
  };
  std::string million;
  for (int i = 0; i < 1'000'000; ++i) million += std::to_string(1 + i) + " 0 0 0 0 0 0 1\n";
  const std::vector<Case> cases = {
      {"unknown node", session, json{{"nodes", {{{"node", 77}, {"T_map_base", PoseJson(CameraPose(0))}}}}}.dump(),
       "application/json", "", 404, "node_not_found"},
      {"zero quaternion", session, R"({"nodes":[{"node":1,"T_map_base":[0,0,0,0,0,0,0]}]})", "application/json", "",
       400, "invalid_pose"},
      {"huge value", session, R"({"nodes":[{"node":1,"T_map_base":[1e400,0,0,0,0,0,1]}]})", "application/json", "",
       400, "invalid_json"},
      {"six numbers", session, R"({"nodes":[{"node":1,"T_map_base":[0,0,0,0,0,1]}]})", "application/json", "", 400,
       "invalid_pose"},
      {"string node", session, R"({"nodes":[{"node":"1","T_map_base":[0,0,0,0,0,0,1]}]})", "application/json", "",
       400, "invalid_correction"},
      {"node and stamp", session, R"({"nodes":[{"node":1,"stamp":1.0,"T_map_base":[0,0,0,0,0,0,1]}]})",
       "application/json", "", 400, "invalid_correction"},
      {"unknown field", session, R"({"nodes":[],"frame":"map"})", "application/json", "", 400, "unknown_field"},
      {"empty", session, R"({"nodes":[]})", "application/json", "", 400, "invalid_correction"},
      {"stamp outside the trajectory", session, "99.0 0 0 0 0 0 0 1\n", "text/plain", "", 422, "stamp_not_matched"},
      {"stamp between nodes", session, "1.05 0 0 0 0 0 0 1\n", "text/plain", "", 422, "stamp_not_matched"},
      {"two poses for one node", session, "1.0 0 0 0 0 0 0 1\n1.0001 0 0 0 0 0 0 1\n", "text/plain", "", 400,
       "ambiguous_stamp"},
      {"malformed TUM", session, "1.0 0 0 0 0 0 1\n", "text/plain", "", 400, "invalid_correction"},
      {"NaN in TUM", session, "1.0 nan 0 0 0 0 0 1\n", "text/plain", "", 400, "invalid_pose"},
      {"bad tolerance", session, "1.0 0 0 0 0 0 0 1\n", "text/plain", "?stamp_tolerance_s=-1", 400,
       "invalid_parameter"},
      {"a million nodes", session, million, "text/plain", "", 413, "too_many_nodes"},
      {"session of another map", other_session, json{{"nodes", {good}}}.dump(), "application/json", "", 404,
       "session_not_found"},
      {"unknown session", "s-000000000000", json{{"nodes", {good}}}.dump(), "application/json", "", 404,
       "session_not_found"},
      {"bad session id", "s-bad$id", json{{"nodes", {good}}}.dump(), "application/json", "", 404, "session_not_found"},
      {"wrong type", session, "x", "application/octet-stream", "", 415, "unsupported_media_type"},
  };
  for (const Case& c : cases) {
    SCOPED_TRACE(c.name);
    ExpectError(PutTrajectory(map, c.session, c.body, c.type, c.query), c.status, c.code);
  }
  ExpectError(http().Get(MapPath(map, "/sessions/" + other_session + "/trajectory")), 404, "session_not_found");
  ExpectError(http().Get(MapPath(map, "/sessions/" + session + "/trajectory?format=csv")), 400, "invalid_parameter");
  ExpectError(http().Get(MapPath(999, "/sessions/" + session + "/trajectory")), 404, "map_not_found");
  EXPECT_EQ(Version(map), version);
  EXPECT_TRUE(Ot(map) == ot);
  // A pose that puts the frame outside the map's volume: refused whole, nothing changed.
  core::Pose3 far = CameraPose(1);
  far.translation().x() = 1.0e5;  // the volume at 10 cm is +-3276.8 m
  const auto out = PutTrajectory(map, session, json{{"nodes", {{{"node", 2}, {"T_map_base", PoseJson(far)}}}}}.dump());
  ExpectError(out, 422, "correction_out_of_bounds");
  EXPECT_EQ(Version(map), version);
  EXPECT_TRUE(Ot(map) == ot);
  EXPECT_NEAR(Json(http().Get(MapPath(map, "/sessions/" + session + "/trajectory")))["trajectory"][1]["T_map_base"][0]
                  .get<double>(),
              Drifted(CameraPose(1), 1).translation().x(), 1e-9);
}

TEST_F(RefusionTest, KillDuringRefusionLeavesTheVersionBeforeOrAfter) {
  const int64_t map = CreateMap("m", 0.05);
  const int64_t twin = CreateMap("twin", 0.05);
  const int64_t truth = CreateMap("truth", 0.05);
  constexpr int kMany = 60;
  auto drifted = [](int i) { return Drifted(CameraPose(i % 12), i); };
  const std::string session = StreamDepth(map, kMany, drifted);
  const std::string twin_session = StreamDepth(twin, kMany, drifted);
  StreamDepth(truth, kMany, [](int i) { return CameraPose(i % 12); });
  const uint64_t before = Version(map);
  const json nodes = NodesOf(kMany, [](int i) { return CameraPose(i % 12); });
  // How long the correction takes here, on a twin of the map: the kills fall inside that time.
  const auto start = std::chrono::steady_clock::now();
  const auto twin_answer = PutTrajectory(twin, twin_session, json{{"nodes", nodes}}.dump());
  ASSERT_EQ(twin_answer.status, 200) << twin_answer.body;
  std::cout << "twin correction: " << twin_answer.body << "\n";
  const double took_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count();
  int saw_before = 0, saw_after = 0;
  for (const double fraction : {0.3, 0.6, 0.9}) {
    std::thread put([&] {
      try {
        testing::HttpClient client = server().Client(30);
        (void)client.Put(MapPath(map, "/sessions/" + session + "/trajectory"), json{{"nodes", nodes}}.dump(),
                         "application/json");
      } catch (const std::exception&) {
        // the server died under the request: expected
      }
    });
    std::this_thread::sleep_for(std::chrono::microseconds(static_cast<int64_t>(fraction * took_ms * 1000)));
    server().Kill();
    put.join();
    server().Restart();
    Reconnect();
    const uint64_t v = Version(map);
    ASSERT_TRUE(v == before || v == before + 1) << v;
    if (v == before) {
      ++saw_before;
      // Nothing of the correction is stored: the poses are the drifted ones, the map is as it was.
      EXPECT_NEAR(Json(http().Get(MapPath(map, "/sessions/" + session + "/trajectory")))["trajectory"][5]
                      ["T_map_base"][0]
                      .get<double>(),
                  drifted(5).translation().x(), 1e-9);
    } else {
      ++saw_after;
      ExpectSameMap(map, truth);
      break;
    }
  }
  // Repeated after the crash(es), the correction gives the same map; every acked frame is there.
  const auto r = PutTrajectory(map, session, json{{"nodes", nodes}}.dump());
  ASSERT_EQ(r.status, 200) << r.body;
  ExpectSameMap(map, truth);
  ExpectSameMap(map, twin);
  EXPECT_EQ(Json(http().Get(MapPath(map, "/sessions/" + session + "/trajectory")))["trajectory"].size(),
            static_cast<size_t>(kMany));
  std::cout << "kill -9 during a re-fusion of " << took_ms << " ms: " << saw_before << " time(s) before, "
            << saw_after << " after\n";
}

TEST_F(RefusionTest, CorrectionsArrivingDuringARefusionCoalesce) {
  const int64_t map = CreateMap("m", 0.05);
  const int64_t truth = CreateMap("truth", 0.05);
  constexpr int kMany = 60;
  const std::string session = StreamDepth(map, kMany, [](int i) { return Drifted(CameraPose(i % 12), i); });
  StreamDepth(truth, kMany, [](int i) { return CameraPose(i % 12); });
  const uint64_t before = Version(map);
  // A long first correction (every node), then two halves of the true poses while it runs: they
  // are applied together in one second run.
  json first = NodesOf(kMany, [](int i) { return Drifted(CameraPose(i % 12), 2 * i); });
  json low = json::array(), high = json::array();
  for (int i = 0; i < kMany; ++i) {
    (i < kMany / 2 ? low : high).push_back({{"node", i + 1}, {"T_map_base", PoseJson(CameraPose(i % 12))}});
  }
  json first_answer;
  std::thread a([&] {
    testing::HttpClient client = server().Client(60);
    const auto r = client.Put(MapPath(map, "/sessions/" + session + "/trajectory"), json{{"nodes", first}}.dump(),
                              "application/json");
    first_answer = json::parse(r.body, nullptr, false);
  });
  // The halves come over a stream (the op does not hold an HTTP worker), naming the session.
  testing::WsClient ws(server().port(), MapPath(map, "/stream"));
  ws.SendText(R"({"op":"hello","protocol":1,"robot":"fixer","sensors":[{"id":0,"type":"cloud"}]})");
  ReceiveOp(ws, "welcome");
  std::this_thread::sleep_for(std::chrono::milliseconds(150));
  ws.SendText(json{{"op", "pose_correction"}, {"id", "low"}, {"session", session}, {"nodes", low}}.dump());
  ws.SendText(json{{"op", "pose_correction"}, {"id", "high"}, {"session", session}, {"nodes", high}}.dump());
  const json applied[2] = {ReceiveOp(ws, "correction_applied"), ReceiveOp(ws, "correction_applied")};
  a.join();
  EXPECT_EQ(first_answer.value("version", uint64_t{0}), before + 1) << first_answer.dump();
  EXPECT_EQ(first_answer.value("corrections_merged", 0), 1);
  for (const json& answer : applied) {
    EXPECT_EQ(answer.value("version", uint64_t{0}), before + 2) << answer.dump();
    EXPECT_EQ(answer.value("corrections_merged", 0), 2) << answer.dump();
    EXPECT_EQ(answer.value("nodes_given", 0), kMany / 2);
  }
  EXPECT_EQ(Version(map), before + 2);
  ExpectSameMap(map, truth);
}

TEST_F(RefusionTest, FrozenSessionsCompactTheirRecordsAndKeepTheMapExactly) {
  const int64_t map = CreateMap("m", kRes);
  const int64_t truth = CreateMap("truth", kRes);
  // Robot a drifts and is frozen; robot b, later, drifts too and is corrected afterwards: the
  // replay then runs over a's compacted records.
  const std::string a = StreamDepth(map, 6, [](int i) { return CameraPose(i); }, "a");
  const std::string b = StreamDepth(map, 6, [](int i) { return Drifted(CameraPose(i + 3), i); }, "b");
  StreamDepth(truth, 6, CameraPose, "a");
  StreamDepth(truth, 6, [](int i) { return CameraPose(i + 3); }, "b");
  const std::string ot = Ot(map);
  const uint64_t version = Version(map);
  const uint64_t stored_before = Json(http().Get(MapPath(map)))["stats"].value("stored_bytes", uint64_t{0});

  const auto frozen = http().Post(MapPath(map, "/sessions/" + a + "/freeze"), "", "application/json");
  ASSERT_EQ(frozen.status, 200) << frozen.body;
  const json f = Json(frozen);
  EXPECT_EQ(f.value("records_compacted", 0), 6);
  EXPECT_LT(f.value("bytes_after", uint64_t{0}), f.value("bytes_before", uint64_t{0}));
  EXPECT_FALSE(f["frozen_ms"].is_null());
  EXPECT_TRUE(Ot(map) == ot);  // nothing in the map moved
  EXPECT_EQ(Version(map), version);
  EXPECT_LT(Json(http().Get(MapPath(map)))["stats"].value("stored_bytes", uint64_t{0}), stored_before);
  // Its poses can no longer change; its trajectory is still there.
  ExpectError(PutTrajectory(map, a, json{{"nodes", NodesOf(1, CameraPose)}}.dump()), 409, "session_frozen");
  EXPECT_EQ(Json(http().Get(MapPath(map, "/sessions/" + a + "/trajectory")))["trajectory"].size(), 6u);
  // Correcting b replays over a's compacted records: still exact.
  ASSERT_EQ(PutTrajectory(map, b, json{{"nodes", NodesOf(6, [](int i) { return CameraPose(i + 3); })}}.dump()).status,
            200);
  ExpectSameMap(map, truth);
  // A live session cannot be frozen; an unknown one is 404.
  testing::WsClient ws(server().port(), MapPath(map, "/stream"));
  ws.SendText(R"({"op":"hello","protocol":1,"robot":"live","sensors":[{"id":0,"type":"cloud"}]})");
  const std::string live = ReceiveOp(ws, "welcome").value("session", "");
  ExpectError(http().Post(MapPath(map, "/sessions/" + live + "/freeze"), "", "application/json"), 409, "session_live");
  ExpectError(http().Post(MapPath(map, "/sessions/s-000000000000/freeze"), "", "application/json"), 404,
              "session_not_found");
}

TEST_F(RefusionTest, RetentionPolicyFreezesEndedSessions) {
  server_.reset();
  Start({"--retention-sweep-s", "1"});
  const int64_t map = CreateMap("m", kRes);
  EXPECT_TRUE(Json(http().Get(MapPath(map, "/retention")))["freeze_ended_sessions_after_s"].is_null());
  ExpectError(http().Put(MapPath(map, "/retention"), R"({"freeze_ended_sessions_after_s":-1})", "application/json"),
              400, "invalid_field");
  ExpectError(http().Put(MapPath(map, "/retention"), R"({"keep":3})", "application/json"), 400, "unknown_field");
  const std::string session = StreamDepth(map, 3, CameraPose);
  const std::string ot = Ot(map);
  auto r = http().Put(MapPath(map, "/retention"), R"({"freeze_ended_sessions_after_s":0})", "application/json");
  ASSERT_EQ(r.status, 200) << r.body;
  EXPECT_EQ(Json(r).value("freeze_ended_sessions_after_s", -1), 0);
  // The session ends when it is reaped after its bye; the sweep (every second here) freezes it.
  json s;
  for (int i = 0; i < 100; ++i) {
    s = Json(http().Get(MapPath(map, "/sessions")))["sessions"][0];
    if (!s["frozen_ms"].is_null()) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
  }
  ASSERT_FALSE(s["frozen_ms"].is_null()) << s.dump();
  EXPECT_TRUE(Ot(map) == ot);
  ExpectError(PutTrajectory(map, session, json{{"nodes", NodesOf(1, CameraPose)}}.dump()), 409, "session_frozen");
  // The policy survives a restart.
  server().Restart();
  Reconnect();
  EXPECT_EQ(Json(http().Get(MapPath(map, "/retention"))).value("freeze_ended_sessions_after_s", -1), 0);
  EXPECT_TRUE(Ot(map) == ot);
}

TEST_F(RefusionTest, RetentionKeepsOnlyTheLastFramesMovable) {
  server_.reset();
  Start({"--retention-sweep-s", "1"});
  const int64_t map = CreateMap("m", kRes);
  const int64_t truth = CreateMap("truth", kRes);
  // Frames 5 and 6 drift; the policy keeps the last 2 frames of each session movable.
  const std::string session = StreamDepth(map, 6, [](int i) { return i < 4 ? CameraPose(i) : Drifted(CameraPose(i), i); });
  StreamDepth(truth, 6, CameraPose);
  const std::string ot = Ot(map);
  auto stored = [&] { return Json(http().Get(MapPath(map)))["stats"].value("stored_bytes", uint64_t{0}); };
  const uint64_t before = stored();
  auto r = http().Put(MapPath(map, "/retention"), R"({"keep_last_frames":2})", "application/json");
  ASSERT_EQ(r.status, 200) << r.body;
  EXPECT_EQ(Json(r).value("keep_last_frames", -1), 2);
  // Wait for the sweep (every second here): compacted records take fewer bytes. Nothing is moved
  // meanwhile, so the sweep compacts the frames at the poses they were fused at.
  for (int i = 0; i < 100 && stored() >= before; ++i) std::this_thread::sleep_for(std::chrono::milliseconds(100));
  ASSERT_LT(stored(), before) << "the sweep did not compact";
  // Node 1 is no longer movable.
  const json move_first = {{"nodes", {{{"node", 1}, {"T_map_base", PoseJson(Drifted(CameraPose(0), 3))}}}}};
  const testing::HttpResponse refused = PutTrajectory(map, session, move_first.dump());
  ExpectError(refused, 409, "node_frozen");
  EXPECT_TRUE(Ot(map) == ot) << "compaction changed the map";
  // The whole trajectory may still be sent: unmoved old nodes are fine, the last two move.
  r = PutTrajectory(map, session, json{{"nodes", NodesOf(6, CameraPose)}}.dump());
  ASSERT_EQ(r.status, 200) << r.body;
  EXPECT_EQ(Json(r).value("nodes_moved", 0), 2);
  ExpectSameMap(map, truth);
}

// Real data: the Intel lab CARMEN log (its FLASER poses are the corrected trajectory), streamed with
// seeded noise on every pose (σ 5 cm, 1°), then corrected by stamp with the log's own poses (TUM
// text): the map equals the replay at the log's poses, exactly.
TEST_F(RefusionTest, IntelCarmenLogWithNoisyPosesCorrectedByTheLogsPosesMatchesExactly) {
  const auto path = MAPFUSE_REQUIRE_DATA("carmen-corrected/intel-corrected.log.gz");
  const tools::CarmenLog log = tools::ReadCarmenLog(path);
  std::vector<tools::CarmenLaser> scans;
  for (const auto& m : log.messages)
    if (m.kind == tools::CarmenMessage::Kind::kLaser) scans.push_back(m.laser);
  scans.resize(std::min<size_t>(scans.size(), 1500));
  const tools::BeamGeometry beams = tools::CarmenBeamGeometry(scans.front().ranges_m.size());
  std::mt19937 random(42);
  std::normal_distribution<double> metres(0.0, 0.05), radians(0.0, M_PI / 180.0);
  std::vector<core::Pose3> noisy;
  for (const auto& s : scans) {
    noisy.push_back(core::PoseFromPlanar(s.x_m + metres(random), s.y_m + metres(random), s.theta_rad + radians(random)));
  }
  auto replay = [&](int64_t map, bool use_noise) {
    testing::WsClient ws(server().port(), MapPath(map, "/stream"));
    ws.SendText(json{{"op", "hello"},
                     {"protocol", 1},
                     {"robot", "intel"},
                     {"sensors", {{{"id", 0}, {"type", "laser"}, {"max_range_m", 50.0}}}},
                     {"commit", {{"every_frames", 50}}},
                     {"queue", {{"max_frames", 256}}}}
                    .dump());
    const std::string session = ReceiveOp(ws, "welcome").value("session", "");
    for (size_t i = 0; i < scans.size(); ++i) {
      const core::Pose3 pose = use_noise ? noisy[i] : core::PoseFromPlanar(scans[i].x_m, scans[i].y_m, scans[i].theta_rad);
      ws.SendBinary(Frame(kLaser, i + 1, 1'000'000'000LL + static_cast<int64_t>(i) * 100'000'000LL, 0,
                          LaserPayload(static_cast<float>(beams.angle_min_rad), static_cast<float>(beams.angle_increment_rad),
                                       0.0f, 50.0f, scans[i].ranges_m),
                          &pose));
      if (i % 100 == 99) {  // stay within the session's queue
        ws.SendText(R"({"op":"flush"})");
        for (size_t k = i - 99; k <= i; ++k) ReceiveOp(ws, "ack");
      }
    }
    ws.SendText(R"({"op":"flush"})");
    for (size_t k = scans.size() / 100 * 100; k < scans.size(); ++k) ReceiveOp(ws, "ack");
    ws.SendText(R"({"op":"bye"})");
    return session;
  };
  const int64_t noisy_map = CreateMap("intel-noisy", kRes);
  const int64_t log_map = CreateMap("intel-log", kRes);
  const std::string session = replay(noisy_map, true);
  replay(log_map, false);
  ExpectDifferentMaps(noisy_map, log_map);
  std::ostringstream tum;
  tum.precision(17);
  for (size_t i = 0; i < scans.size(); ++i) {
    tum << (1.0 + 0.1 * static_cast<double>(i));
    for (double v : core::PoseToArray(core::PoseFromPlanar(scans[i].x_m, scans[i].y_m, scans[i].theta_rad))) tum << ' ' << v;
    tum << '\n';
  }
  const auto r = PutTrajectory(noisy_map, session, tum.str(), "text/plain");
  ASSERT_EQ(r.status, 200) << r.body;
  EXPECT_EQ(Json(r).value("nodes_moved", 0), static_cast<int>(scans.size()));
  ExpectSameMap(noisy_map, log_map);
}

}  // namespace
}  // namespace mapfuse::e2e
