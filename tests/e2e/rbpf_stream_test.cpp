// pose_source rbpf through the WebSocket (issue 12, docs/rbpf.md): a real CARMEN log with noisy
// odometry streamed as laser + odometry frames; the session fuses every scan at the filter's pose,
// acks carry the pose and N_eff, the best particle's grid is served in every format, and the stored
// trajectory (after the corrections the session sent) is far closer to the log's than the odometry.
#include <gtest/gtest.h>

#include <nlohmann/json.hpp>
#include <octomap/OcTree.h>

#include <array>
#include <chrono>
#include <cmath>
#include <set>
#include <thread>
#include <memory>
#include <sstream>
#include <string>
#include <vector>

#include "e2e_fixture.h"
#include "mapfuse/rbpf/evaluation.h"
#include "stream_fixture.h"
#include "testing/carmen_log.h"
#include "testing/data_dir.h"
#include "testing/room_sim.h"

namespace mapfuse::e2e {
namespace {

using nlohmann::json;

constexpr size_t kScans = 250;               // the first 250 Intel scans: a loop through several rooms
constexpr int64_t kScanPeriodNs = 100'000'000;  // CarmenReference's 0.1 s between scans
const rbpf::OdometryNoise kNoise{0.05, 0.0349, 0.02, 0.02, 11, 1.0};  // 5 %, 2 deg/m, 2 % bias

std::string StreamPath(int64_t id) { return "/v1/maps/" + std::to_string(id) + "/stream"; }

json LaserSensor() {
  return json::array({{{"id", 1}, {"type", "laser"}, {"T_base_sensor", {0, 0, 0.3, 0, 0, 0, 1}}, {"max_range_m", 50}}});
}

std::string RbpfHello(json pose_source, json extra = json::object()) {
  json h = {{"op", "hello"}, {"protocol", 1}, {"robot", "rover"}, {"pose_source", pose_source}, {"sensors", LaserSensor()}};
  for (const auto& [k, v] : extra.items()) h[k] = v;
  return h.dump();
}

std::string LaserFrameOf(const core::LaserScan& s, uint64_t seq, int64_t stamp) {
  return Frame(kLaser, seq, stamp, 1, LaserPayload(s.angle_min, s.angle_increment, s.range_min, s.range_max, s.ranges));
}

// The error a hello gets.
json HelloError(uint16_t port, int64_t map, const std::string& hello) {
  testing::WsClient ws(port, StreamPath(map));
  ws.SendText(hello);
  return ReceiveOp(ws, "error");
}

TEST_F(MapfusedTest, RbpfSessionMapsARealLogFromNoisyOdometry) {
  const auto log = MAPFUSE_REQUIRE_DATA("carmen-corrected/intel-corrected.log.gz");
  const std::vector<testing::CarmenScan> scans = testing::ReadCarmenScans(log, kScans);
  ASSERT_EQ(scans.size(), kScans);
  const std::vector<rbpf::TrajectoryPose> reference = testing::CarmenReference(scans);
  const std::vector<rbpf::TrajectoryPose> odometry = rbpf::MakeNoisyOdometry(reference, kNoise);

  const int64_t id = CreateMap("intel", 0.05);
  testing::WsClient ws(server().port(), StreamPath(id));
  const auto& p0 = reference.front().T_map_base;
  ws.SendText(RbpfHello({{"kind", "rbpf"}, {"particles", 30}, {"seed", 3}},
                        {{"initial_pose", {p0.x_m, p0.y_m, 0, 0, 0, std::sin(p0.theta_rad / 2), std::cos(p0.theta_rad / 2)}},
                         {"commit", {{"every_frames", 20}}},
                         {"queue", {{"max_frames", 4096}}}}));  // the whole log in flight
  const json welcome = ReceiveOp(ws, "welcome");
  const std::string sid = welcome["session"];
  uint64_t seq = 0;
  testing::HttpResponse grid_while_live, pgm, yaml, png;
  std::vector<uint64_t> laser_seqs;
  for (size_t i = 0; i < scans.size(); ++i) {
    const int64_t stamp = static_cast<int64_t>(i) * kScanPeriodNs;
    const auto& o = odometry[i].T_map_base;
    ws.SendBinary(Frame(kOdometry, ++seq, stamp, 0, PlanarOdometry(o.x_m, o.y_m, o.theta_rad)));
    ws.SendBinary(LaserFrameOf(testing::CarmenLaserScan(scans[i]), ++seq, stamp));
    laser_seqs.push_back(seq);
  }
  size_t laser_acks = 0, with_neff = 0, corrections = 0, acks = 0;
  bool said_bye = false;
  for (;;) {
    auto m = ws.Receive();
    ASSERT_TRUE(m) << "closed before bye";
    const json j = json::parse(m->data);
    const std::string op = j.value("op", "");
    ASSERT_NE(op, "error") << j.dump();
    if (op == "bye") break;
    if (op == "correction_applied") ++corrections;
    if (op != "ack") continue;
    if (++acks == seq) {
      // Everything fused: the grid of the live session, then the end.
      grid_while_live = http().Get(MapPath(id, "/sessions/" + sid + "/grid?format=json"));
      pgm = http().Get(MapPath(id, "/sessions/" + sid + "/grid?format=pgm"));
      yaml = http().Get(MapPath(id, "/sessions/" + sid + "/grid?format=yaml"));
      png = http().Get(MapPath(id, "/sessions/" + sid + "/grid?format=png"));
      ws.SendText(R"({"op":"bye"})");
      said_bye = true;
    }
    if (j.contains("T_map_base")) {
      ++laser_acks;
      ASSERT_EQ(j["T_map_base"].size(), 7u);
      if (j.contains("n_eff")) {
        ++with_neff;
        EXPECT_GT(j["n_eff"].get<double>(), 0.0);
        EXPECT_LE(j["n_eff"].get<double>(), 30.0 + 1e-9);
      }
    }
  }
  EXPECT_TRUE(said_bye);
  EXPECT_EQ(laser_acks, kScans);  // every scan fused, at the filter's pose
  // N_eff comes with the scans the filter updated on (after moving linear/angular_update_m).
  EXPECT_GT(with_neff, kScans / 4);
  EXPECT_LT(with_neff, kScans);

  // The grid as the session kept it: in each format, from the last snapshot (taken at least every
  // 0.5 s while updating, and at the end).
  auto& grid = grid_while_live;
  ASSERT_EQ(grid.status, 200) << grid.body;
  const json g = json::parse(grid.body);
  EXPECT_GT(g["scans"].get<size_t>(), 0u);
  EXPECT_LE(g["scans"].get<size_t>(), kScans);
  EXPECT_DOUBLE_EQ(g["resolution_m"].get<double>(), 0.05);
  ASSERT_EQ(g["data"].size(), g["width"].get<size_t>() * g["height"].get<size_t>());
  size_t occupied = 0, free = 0;
  for (const auto& c : g["data"]) {
    occupied += c.get<int>() >= 65;
    free += c.get<int>() >= 0 && c.get<int>() <= 19;
  }
  EXPECT_GT(occupied, 2000u);  // the walls of the rooms seen
  EXPECT_GT(free, 10 * occupied);
  ASSERT_EQ(pgm.status, 200);
  const std::string pgm_header = "P5\n" + std::to_string(g["width"].get<int>()) + " " + std::to_string(g["height"].get<int>());
  EXPECT_EQ(pgm.body.rfind(pgm_header, 0), 0u);
  ASSERT_EQ(yaml.status, 200);
  EXPECT_NE(yaml.body.find("resolution: 0.05"), std::string::npos) << yaml.body;
  ASSERT_EQ(png.status, 200);
  EXPECT_EQ(png.body.substr(1, 3), "PNG");

  // The stored trajectory, corrections applied, against the log's poses: the same relations for the
  // odometry and for the session.
  auto stored = http().Get(MapPath(id, "/sessions/" + sid + "/trajectory"));
  ASSERT_EQ(stored.status, 200) << stored.body;
  const json stored_json = json::parse(stored.body);
  EXPECT_EQ(stored_json["pose_source"], "rbpf");
  std::vector<rbpf::TrajectoryPose> estimate;
  for (const auto& n : stored_json["trajectory"]) {
    const uint64_t node = n["node"];
    const auto it = std::find(laser_seqs.begin(), laser_seqs.end(), node);
    ASSERT_NE(it, laser_seqs.end()) << "node " << node << " is not a laser frame";
    const auto a = n["T_map_base"].get<std::vector<double>>();
    const Eigen::Quaterniond q(a[6], a[3], a[4], a[5]);
    const Eigen::Vector3d x = q * Eigen::Vector3d::UnitX();
    estimate.push_back({static_cast<int64_t>(it - laser_seqs.begin()), 0, {a[0], a[1], std::atan2(x.y(), x.x())}});
  }
  ASSERT_EQ(estimate.size(), kScans);
  const auto relations = rbpf::MakeRelations(kScans, {true, 500, 50, 1});
  const auto ours = rbpf::ComputeRelationError(reference, estimate, relations, rbpf::Association::kById);
  const auto odom = rbpf::ComputeRelationError(reference, odometry, relations, rbpf::Association::kById);
  EXPECT_EQ(ours.unmatched, 0u);
  std::printf("rbpf session: relation error %.3f m (odometry %.3f m), %zu corrections applied\n",
              ours.translation_m.mean, odom.translation_m.mean, corrections);
  EXPECT_LT(ours.translation_m.mean, 0.5 * odom.translation_m.mean)
      << "rbpf " << ours.translation_m.mean << " m, odometry " << odom.translation_m.mean << " m, corrections "
      << corrections;
  // The map holds the scans: the occupied voxels of the laser's slab.
  auto map = http().Get(MapPath(id));
  EXPECT_GE(json::parse(map.body)["version"].get<int>(), 1);
}

// Ranges of a 181-beam laser at (x, y, theta) in the box [-4, 4] x [-3, 3] (m).
std::vector<float> BoxRanges(double x, double y, double theta) {
  std::vector<float> ranges;
  for (int b = 0; b < 181; ++b) {
    const double a = theta - M_PI / 2 + b * M_PI / 180;
    const double c = std::cos(a), s = std::sin(a);
    double t = 1e9;
    if (c > 1e-9) t = std::min(t, (4 - x) / c);
    if (c < -1e-9) t = std::min(t, (-4 - x) / c);
    if (s > 1e-9) t = std::min(t, (3 - y) / s);
    if (s < -1e-9) t = std::min(t, (-3 - y) / s);
    ranges.push_back(static_cast<float>(t));
  }
  return ranges;
}

TEST_F(MapfusedTest, TwoRbpfRobotsStartFromTheirInitialPosesInOneMap) {
  const int64_t id = CreateMap("two-rbpf", 0.05);
  struct Robot {
    double x0, y0, theta;
    std::unique_ptr<testing::WsClient> ws;
    std::string sid;
  };
  std::vector<Robot> robots;
  robots.push_back({-2.0, -1.0, 0.0, nullptr, ""});
  robots.push_back({2.0, 1.0, M_PI, nullptr, ""});
  constexpr int kSteps = 15;
  for (Robot& r : robots) {
    r.ws = std::make_unique<testing::WsClient>(server().port(), StreamPath(id));
    r.ws->SendText(RbpfHello({{"kind", "rbpf"}, {"particles", 10}},
                             {{"initial_pose", {r.x0, r.y0, 0, 0, 0, std::sin(r.theta / 2), std::cos(r.theta / 2)}},
                              {"commit", {{"every_frames", 5}}}}));
    r.sid = ReceiveOp(*r.ws, "welcome")["session"];
  }
  // Both drive 0.1 m a scan along their heading; odometry starts at 0 in each robot's own frame.
  for (int i = 0; i < kSteps; ++i) {
    for (Robot& r : robots) {
      const double d = 0.1 * i;
      const int64_t stamp = i * kScanPeriodNs;
      r.ws->SendBinary(Frame(kOdometry, 2 * i + 1, stamp, 0, PlanarOdometry(d, 0, 0)));
      const auto ranges = BoxRanges(r.x0 + d * std::cos(r.theta), r.y0 + d * std::sin(r.theta), r.theta);
      r.ws->SendBinary(Frame(kLaser, 2 * i + 2, stamp, 1, LaserPayload(-1.5708f, 0.0174533f, 0.05f, 30.0f, ranges)));
    }
  }
  for (Robot& r : robots) {
    r.ws->SendText(R"({"op":"bye"})");
    ReceiveOp(*r.ws, "bye");
  }
  for (const Robot& r : robots) {
    const auto stored = http().Get(MapPath(id, "/sessions/" + r.sid + "/trajectory"));
    ASSERT_EQ(stored.status, 200) << stored.body;
    const json trajectory = json::parse(stored.body)["trajectory"];
    ASSERT_EQ(trajectory.size(), static_cast<size_t>(kSteps));
    const auto first = trajectory.front()["T_map_base"].get<std::vector<double>>();
    const auto last = trajectory.back()["T_map_base"].get<std::vector<double>>();
    EXPECT_NEAR(first[0], r.x0, 0.05);
    EXPECT_NEAR(first[1], r.y0, 0.05);
    const double d = 0.1 * (kSteps - 1);
    EXPECT_NEAR(last[0], r.x0 + d * std::cos(r.theta), 0.1);
    EXPECT_NEAR(last[1], r.y0 + d * std::sin(r.theta), 0.1);
  }
  // Both robots' walls in the one OctoMap at the laser's height: each side of the box is occupied
  // in one of the three voxels across it (the hits lie on the boundary between two).
  const std::vector<std::array<double, 3>> walls = {{-4.0, -1.0, 0.0}, {4.0, 1.0, 0.0}, {0.0, 3.0, 1.0}, {0.0, -3.0, 1.0}};
  for (const auto& [wx, wy, along_y] : walls) {
    json points = json::array();
    for (double o : {-0.03, 0.0, 0.03}) {
      points.push_back(along_y > 0 ? json{wx, wy + o, 0.32} : json{wx + o, wy, 0.32});
    }
    auto q = http().Post(MapPath(id, "/query/points"), json{{"points", points}}.dump());
    ASSERT_EQ(q.status, 200) << q.body;
    bool occupied = false;
    const json answer = json::parse(q.body);
    for (const auto& result : answer["results"]) occupied = occupied || result["state"] == "occupied";
    EXPECT_TRUE(occupied) << "wall at " << wx << ", " << wy << ": " << q.body;
  }
}

TEST_F(MapfusedTest, RbpfHelloErrorsNameTheField) {
  const int64_t id = CreateMap("rbpf-errors", 0.05);
  const uint16_t port = server().port();
  json e = HelloError(port, id, RbpfHello({{"kind", "rbpf"}, {"particles", 0}}));
  EXPECT_EQ(e["code"], "invalid_hello");
  EXPECT_NE(e["message"].get<std::string>().find("particles"), std::string::npos) << e.dump();
  e = HelloError(port, id, RbpfHello({{"kind", "rbpf"}, {"matcher", {{"kernel_size", 99}}}}));
  EXPECT_NE(e["message"].get<std::string>().find("kernel_size"), std::string::npos) << e.dump();
  // The server's bounds on a session's filter (memory), tighter than the filter's own.
  for (const json& over : {json{{"particles", 101}}, json{{"resolution_m", 0.01}}, json{{"max_usable_range_m", 60}}}) {
    json ps = {{"kind", "rbpf"}};
    ps.update(over);
    e = HelloError(port, id, RbpfHello(ps));
    EXPECT_EQ(e["code"], "invalid_hello") << over.dump();
    EXPECT_NE(e["message"].get<std::string>().find("in a session"), std::string::npos) << e.dump();
  }
  e = HelloError(port, id, RbpfHello({{"kind", "rbpf"}, {"particle", 30}}));  // a typo
  EXPECT_EQ(e["code"], "unknown_field");
  EXPECT_NE(e["message"].get<std::string>().find("particle"), std::string::npos) << e.dump();
  e = HelloError(port, id, RbpfHello({{"kind", "slam"}}));
  EXPECT_EQ(e["code"], "invalid_hello");
  // No laser: the filter has nothing to read.
  json no_laser = json::parse(RbpfHello({{"kind", "rbpf"}}));
  no_laser["sensors"] = json::array({{{"id", 0}, {"type", "cloud"}}});
  e = HelloError(port, id, no_laser.dump());
  EXPECT_NE(e["message"].get<std::string>().find("laser"), std::string::npos) << e.dump();
  // initial_pose belongs to rbpf sessions.
  json odometry = json::parse(RbpfHello("odometry", {{"initial_pose", {0, 0, 0, 0, 0, 0, 1}}}));
  e = HelloError(port, id, odometry.dump());
  EXPECT_NE(e["message"].get<std::string>().find("initial_pose"), std::string::npos) << e.dump();
}

TEST_F(MapfusedTest, RbpfRefusesABadScanAndGoesOn) {
  const int64_t id = CreateMap("rbpf-bad", 0.05);
  testing::WsClient ws(server().port(), StreamPath(id));
  ws.SendText(RbpfHello({{"kind", "rbpf"}, {"particles", 5}}, {{"commit", {{"every_frames", 1}}}}));
  const std::string sid = ReceiveOp(ws, "welcome")["session"];
  std::vector<float> ranges(181, 3.0f);
  uint64_t seq = 0;
  ws.SendBinary(Frame(kOdometry, ++seq, 0, 0, PlanarOdometry(0, 0, 0)));
  ws.SendBinary(Frame(kOdometry, ++seq, 1'000'000'000, 0, PlanarOdometry(0.1, 0, 0)));
  ws.SendBinary(Frame(kLaser, ++seq, 0, 1, LaserPayload(-1.5708f, 0.01745f, 0.1f, 30.0f, ranges)));
  std::vector<float> wrong(100, 3.0f);  // the sensor's scans had 181 beams
  ws.SendBinary(Frame(kLaser, ++seq, 500'000'000, 1, LaserPayload(-1.5708f, 0.01745f, 0.1f, 30.0f, wrong)));
  std::vector<float> nan_ranges(181, std::nanf(""));
  ws.SendBinary(Frame(kLaser, ++seq, 1'000'000'000, 1, LaserPayload(-1.5708f, 0.01745f, 0.1f, 30.0f, nan_ranges)));
  ws.SendText(R"({"op":"bye"})");
  std::vector<std::string> outcome(seq + 1);
  for (;;) {
    auto m = ws.Receive();
    ASSERT_TRUE(m);
    const json j = json::parse(m->data);
    if (j["op"] == "bye") break;
    if (j["op"] == "ack") outcome[j["seq"].get<uint64_t>()] = "ack";
    if (j["op"] == "error" && j.contains("seq")) outcome[j["seq"].get<uint64_t>()] = j["code"];
  }
  EXPECT_EQ(outcome[3], "ack");
  EXPECT_EQ(outcome[4], "rbpf_beam_count");
  EXPECT_EQ(outcome[5], "ack");  // all NaN: no return everywhere, documented, not an error
  auto sessions = http().Get(MapPath(id, "/sessions"));
  ASSERT_EQ(sessions.status, 200);
  EXPECT_NE(sessions.body.find("\"rbpf\""), std::string::npos) << sessions.body;
}

// A session's filter memory is bounded (--max-rbpf-session-bytes): a hello whose one update could need
// over half the budget is refused up front, and a robot that keeps mapping new ground gets its scans
// refused with rbpf_memory_limit once the filter nears the budget; the session, its grid and the map
// stay.
TEST_F(MapfusedTest, RbpfSessionMemoryIsBounded) {
  Start({"--max-rbpf-session-bytes", "4MiB"});
  const int64_t id = CreateMap("rbpf-budget", 0.05);
  const json refused = HelloError(server().port(), id, RbpfHello({{"kind", "rbpf"}}));  // 30 particles, 30 m
  EXPECT_EQ(refused["code"], "invalid_hello") << refused.dump();
  EXPECT_NE(refused["message"].get<std::string>().find("--max-rbpf-session-bytes"), std::string::npos) << refused.dump();

  testing::WsClient ws(server().port(), StreamPath(id));
  ws.SendText(RbpfHello({{"kind", "rbpf"}, {"particles", 2}, {"max_usable_range_m", 3.0}, {"linear_update_m", 0.0}},
                        {{"commit", {{"every_frames", 2}}}, {"queue", {{"max_frames", 256}}}}));
  const std::string sid = ReceiveOp(ws, "welcome")["session"];
  // 2 m a scan along x, 2.5 m all around: every scan maps new tiles for both particles.
  constexpr int kScans = 60;
  std::vector<float> ranges(181, 2.5f);
  uint64_t seq = 0;
  for (int i = 0; i < kScans; ++i) {
    const int64_t stamp = i * kScanPeriodNs;
    ws.SendBinary(Frame(kOdometry, ++seq, stamp, 0, PlanarOdometry(2.0 * i, 0, 0)));
    ws.SendBinary(Frame(kLaser, ++seq, stamp, 1, LaserPayload(-1.5708f, 0.01745f, 0.1f, 30.0f, ranges)));
  }
  ws.SendText(R"({"op":"flush"})");
  size_t acked_scans = 0, limited = 0;
  std::string message;
  for (size_t answered = 0; answered < seq;) {
    auto m = ws.Receive();
    ASSERT_TRUE(m) << "closed";
    const json j = json::parse(m->data);
    if (j["op"] == "ack") {
      ++answered;
      acked_scans += j["seq"].get<uint64_t>() % 2 == 0;
    } else if (j["op"] == "error" && j.contains("seq")) {
      ++answered;
      EXPECT_EQ(j["code"], "rbpf_memory_limit") << j.dump();
      EXPECT_EQ(j["seq"].get<uint64_t>() % 2, 0u) << "only scans are refused";
      ++limited;
      message = j["message"];
    }
  }
  std::printf("4 MiB budget: %zu scans fused, %zu refused\n", acked_scans, limited);
  EXPECT_GT(acked_scans, 3u);  // the first scans fit
  EXPECT_GT(limited, 10u);     // and the rest did not
  EXPECT_EQ(acked_scans + limited, static_cast<size_t>(kScans));
  EXPECT_NE(message.find("budget"), std::string::npos) << message;
  // The session, its grid and the map go on.
  EXPECT_EQ(http().Get(MapPath(id, "/sessions/" + sid + "/grid?format=png")).status, 200);
  ws.SendText(R"({"op":"bye"})");
  (void)ReceiveOp(ws, "bye");
  EXPECT_GE(json::parse(http().Get(MapPath(id)).body)["version"].get<int>(), 1);
}

}  // namespace
}  // namespace mapfuse::e2e
