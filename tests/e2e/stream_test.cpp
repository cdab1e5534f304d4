// Streaming over WebSocket (docs/protocol.md), against a real mapfused: handshake, acks with
// versions, equality with REST insertion, several robots at once, resume, odometry poses, real
// RGB-D frames, and bad input.
#include <octomap/OcTree.h>
#include <pcl/io/pcd_io.h>
#include <pcl/point_types.h>

#include <signal.h>

#include <fstream>
#include <set>
#include <thread>

#include "stream_fixture.h"

namespace mapfuse::e2e {
namespace {

constexpr double kResolution = 0.1;

std::string Hello(const std::string& robot, json sensors, json extra = json::object()) {
  json h = {{"op", "hello"}, {"protocol", 1}, {"robot", robot}, {"pose_source", "client"}, {"sensors", sensors}};
  for (const auto& [k, v] : extra.items()) h[k] = v;
  return h.dump();
}

json CloudSensor() { return json::array({{{"id", 0}, {"type", "cloud"}, {"T_base_sensor", {0, 0, 0, 0, 0, 0, 1}}}}); }

core::CameraIntrinsics SmallCamera() {
  core::CameraIntrinsics k;
  k.width = 160;
  k.height = 120;
  k.fx = k.fy = 131.25;
  k.cx = 79.5;
  k.cy = 59.5;
  return k;
}

json DepthSensor(const core::CameraIntrinsics& k) {
  return json::array({{{"id", 0},
                       {"type", "depth"},
                       {"T_base_sensor", {0, 0, 0, 0, 0, 0, 1}},
                       {"intrinsics", {{"fx", k.fx}, {"fy", k.fy}, {"cx", k.cx}, {"cy", k.cy}, {"width", k.width}, {"height", k.height}}}}});
}

std::string StreamPath(int64_t id) { return "/v1/maps/" + std::to_string(id) + "/stream"; }

std::string Bt(const core::OccupancyMap& map) {
  std::ostringstream out;
  map.tree().writeBinaryConst(out);
  return out.str();
}

TEST_F(MapfusedTest, StreamHandshakeChecksMapAndSubprotocol) {
  const int64_t id = CreateMap("m", kResolution);
  try {
    testing::WsClient bad(server().port(), StreamPath(999));
    FAIL() << "upgraded for an unknown map";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("404"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("map_not_found"), std::string::npos) << e.what();
  }
  try {
    testing::WsClient bad(server().port(), StreamPath(id), "");
    FAIL() << "upgraded without the subprotocol";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("unsupported_protocol"), std::string::npos) << e.what();
  }
  testing::WsClient ws(server().port(), StreamPath(id));
  EXPECT_EQ(ws.protocol(), "mapfuse.v1");
  ws.SendText(Hello("r1", CloudSensor()));
  json welcome = ReceiveOp(ws, "welcome");
  EXPECT_EQ(welcome["protocol"], 1);
  EXPECT_EQ(welcome["map_id"], id);
  EXPECT_EQ(welcome["next_seq"], 1);
  EXPECT_FALSE(welcome["session"].get<std::string>().empty());
  EXPECT_EQ(Json(http().Get(MapPath(id)))["live_sessions"], 1);  // shown with the map
  ws.SendText(R"({"op":"bye"})");
  ReceiveOp(ws, "bye");
  for (int i = 0; i < 100 && Json(http().Get(MapPath(id)))["live_sessions"] != 0; ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  EXPECT_EQ(Json(http().Get(MapPath(id)))["live_sessions"], 0);
}

TEST_F(MapfusedTest, StreamedDepthFramesGiveTheSameMapAsRestClouds) {
  const core::CameraIntrinsics k = SmallCamera();
  const int64_t streamed = CreateMap("streamed", kResolution);
  const int64_t posted = CreateMap("posted", kResolution);
  testing::WsClient ws(server().port(), StreamPath(streamed));
  ws.SendText(Hello("cam", DepthSensor(k), {{"commit", {{"every_frames", 3}, {"every_s", 30}}}}));
  ReceiveOp(ws, "welcome");
  constexpr int kFrames = 9;
  for (int i = 0; i < kFrames; ++i) {
    const core::Pose3 T = CameraPose(i);
    const std::vector<uint16_t> depth = RenderDepth(k, T);
    ws.SendBinary(Frame(kDepth, i + 1, 1000000000LL * i, 0, DepthPayload(depth, k.width, k.height, 5000.0f), &T));
    // The same frame through REST: back-projected with the same function, recorded relative to its
    // node as the session records it (docs/refusion.md: one point per half-voxel cube, 1 mm), and
    // placed at the pose.
    const core::RelativeScan record = core::MakeRelativeScan(
        core::BackProject(depth.data(), k.width, k.height, k, 5000.0f, {}), core::Pose3::Identity(), -1.0,
        {kResolution / 2, 0.001});
    InsertBinary(posted, core::PointsInMap(record, T), T.translation().cast<float>());
  }
  std::vector<uint64_t> versions;
  for (int i = 0; i < kFrames; ++i) {
    json ack = ReceiveOp(ws, "ack");
    EXPECT_EQ(ack["seq"], i + 1);
    versions.push_back(ack["version"]);
  }
  // One version per commit of 3 frames.
  EXPECT_EQ(versions, (std::vector<uint64_t>{1, 1, 1, 2, 2, 2, 3, 3, 3}));
  ws.SendText(R"({"op":"bye"})");
  EXPECT_EQ(ReceiveOp(ws, "bye")["version"], 3);
  EXPECT_EQ(Bt(Fetch(streamed, kResolution)), Bt(Fetch(posted, kResolution)));
  json history = Json(http().Get(MapPath(streamed, "/versions")));
  EXPECT_EQ(history["versions"][1]["source"]["kind"], "stream");
  EXPECT_EQ(history["versions"][1]["source"]["robot"], "cam");
  EXPECT_EQ(history["versions"][1]["source"]["seq_from"], 1);
  EXPECT_EQ(history["versions"][1]["source"]["seq_to"], 3);

  // Streamed frames are recorded like REST scans, durably: after a kill -9 the same merge of both
  // maps rebuilds from 9 recorded scans each and gives the same map.
  server().Kill();
  server().Restart();
  Reconnect();
  const std::string cube = UnitCubeOff();
  for (const int64_t id : {streamed, posted}) {
    auto upload = http().Post(MapPath(id, "/initial-guess?translation=1.013,-0.487,0.011"), cube,
                              "application/octet-stream");
    ASSERT_EQ(upload.status, 201) << upload.body;
    const json merge = {{"strategy", "online"}, {"initial_guess", Json(upload)["id"]}};
    auto merged = http().Put(MapPath(id, "/merge"), merge.dump());
    ASSERT_EQ(merged.status, 200) << merged.body;
    EXPECT_EQ(Json(merged)["measurements"], kFrames);
  }
  EXPECT_EQ(Bt(Fetch(streamed, kResolution)), Bt(Fetch(posted, kResolution)));
}

TEST_F(MapfusedTest, FourRobotsStreamIntoOneMapWhileQueriesGoOn) {
  const int64_t id = CreateMap("shared", kResolution);
  constexpr int kRobots = 4, kFrames = 25;
  std::atomic<int> acked{0};
  std::vector<std::thread> robots;
  for (int r = 0; r < kRobots; ++r) {
    robots.emplace_back([&, r] {
      testing::WsClient ws(server().port(), StreamPath(id));
      ws.SendText(Hello("robot-" + std::to_string(r), CloudSensor(), {{"commit", {{"every_frames", 5}}}}));
      ReceiveOp(ws, "welcome");
      for (int i = 0; i < kFrames; ++i) {
        // Each robot sees its own wall 1 m away, in its own direction (+x, +y, -x, -y), so that no
        // robot's rays cross another's wall.
        const Eigen::Matrix3f turn = Eigen::AngleAxisf(1.5707963f * r, Eigen::Vector3f::UnitZ()).toRotationMatrix();
        core::Points3f wall;
        for (float y = -0.5f; y <= 0.5f; y += 0.05f) {
          wall.push_back(turn * Eigen::Vector3f(1.0f, y + 0.02f * i, 0.0f));  // sensor frame; the pose adds 0.05
        }
        core::Pose3 T = core::Pose3::Identity();
        T.translation() = Eigen::Vector3d(0.05, 0.05, 0.05);
        ws.SendBinary(Frame(kCloud, i + 1, i, 0, CloudPayload(wall), &T));
      }
      for (int i = 0; i < kFrames; ++i) {
        if (ReceiveOp(ws, "ack").value("seq", 0) == i + 1) ++acked;
      }
      ws.SendText(R"({"op":"bye"})");
      ReceiveOp(ws, "bye");
    });
  }
  int queries = 0;
  while (acked < kRobots * kFrames) {
    json q = PostJson(MapPath(id, "/query/points"), {{"points", {{0.55, 0.05, 0.05}}}});
    ASSERT_TRUE(q.contains("version"));
    ++queries;
  }
  for (auto& t : robots) t.join();
  EXPECT_EQ(acked, kRobots * kFrames);  // no frame lost
  EXPECT_GT(queries, 0);
  for (int r = 0; r < kRobots; ++r) {  // each robot's wall is in the map
    const Eigen::Vector3f p = Eigen::AngleAxisf(1.5707963f * r, Eigen::Vector3f::UnitZ()).toRotationMatrix() *
                                  Eigen::Vector3f(1.0f, 0.0f, 0.0f) + Eigen::Vector3f(0.05f, 0.05f, 0.05f);
    json q = PostJson(MapPath(id, "/query/points"), {{"points", {{p.x(), p.y(), p.z()}}}});
    EXPECT_EQ(q["results"][0]["state"], "occupied") << "robot " << r;
  }
  std::set<std::string> sources;
  const json history = Json(http().Get(MapPath(id, "/versions")));
  for (const auto& v : history["versions"]) {
    if (v["source"].value("kind", "") == "stream") sources.insert(v["source"]["robot"].get<std::string>());
  }
  EXPECT_EQ(sources.size(), 4u);
}

TEST_F(MapfusedTest, StreamResumesAfterADroppedConnection) {
  const int64_t id = CreateMap("resume", kResolution);
  std::string session, token;
  core::OccupancyMap expected([] {
    core::OccupancyMap::Options o;
    o.resolution_m = kResolution;
    return o;
  }());
  auto wall = [](int i) {
    core::Points3f w;
    for (float y = -0.5f; y <= 0.5f; y += 0.1f) w.emplace_back(1.05f + 0.1f * i, y, 0.05f);
    return w;
  };
  core::Pose3 T = core::Pose3::Identity();
  T.translation() = Eigen::Vector3d(0.05, 0.05, 0.05);
  uint64_t last_acked = 0;
  {
    testing::WsClient ws(server().port(), StreamPath(id));
    ws.SendText(Hello("r", CloudSensor(), {{"commit", {{"every_frames", 1}}}}));
    const json welcome = ReceiveOp(ws, "welcome");
    session = welcome["session"];
    token = welcome["token"];
    for (int i = 1; i <= 6; ++i) ws.SendBinary(Frame(kCloud, i, i, 0, CloudPayload(wall(i)), &T));
    last_acked = ReceiveOp(ws, "ack")["seq"];  // read one ack, then lose the link
    ws.Drop();
  }
  testing::WsClient ws(server().port(), StreamPath(id));
  {
    // Without the token (as anyone reading the version history could try) there is no resume.
    testing::WsClient intruder(server().port(), StreamPath(id));
    intruder.SendText(json{{"op", "hello"}, {"resume", {{"session", session}, {"last_acked_seq", 0}}}}.dump());
    EXPECT_EQ(ReceiveOp(intruder, "error")["code"], "invalid_hello");
  }
  ws.SendText(json{{"op", "hello"}, {"resume", {{"session", session}, {"token", token}, {"last_acked_seq", last_acked}}}}.dump());
  json welcome = ReceiveOp(ws, "welcome");
  EXPECT_EQ(welcome["session"], session);
  EXPECT_EQ(welcome["next_seq"], 7);  // all six frames had arrived
  EXPECT_EQ(welcome["resend"], json::array());  // and none was refused
  // Resending an already received frame never fuses it twice.
  ws.SendBinary(Frame(kCloud, 6, 6, 0, CloudPayload(wall(6)), &T));
  for (int i = 7; i <= 9; ++i) ws.SendBinary(Frame(kCloud, i, i, 0, CloudPayload(wall(i)), &T));
  std::set<uint64_t> acks;
  while (acks.size() < 9 - last_acked) {
    acks.insert(ReceiveOp(ws, "ack")["seq"].get<uint64_t>());
  }
  for (uint64_t s = last_acked + 1; s <= 9; ++s) EXPECT_TRUE(acks.count(s)) << s;
  ws.SendText(R"({"op":"stats"})");
  json stats = ReceiveOp(ws, "stats");
  EXPECT_EQ(stats["fused"], 9);
  ws.SendText(R"({"op":"bye"})");
  ReceiveOp(ws, "bye");
  // Each frame as the session records it (relative to its node, docs/refusion.md) and fuses it.
  for (int i = 1; i <= 9; ++i) {
    const core::RelativeScan record = core::MakeRelativeScan(wall(i), core::Pose3::Identity(), -1.0, {kResolution / 2, 0.001});
    expected.InsertPointCloud(core::PointsInMap(record, T), T.translation().cast<float>());
  }
  EXPECT_EQ(Bt(Fetch(id, kResolution)), Bt(expected));
  EXPECT_EQ(Json(http().Get(MapPath(id)))["version"], 9);  // one version per frame, none twice
}

TEST_F(MapfusedTest, OdometryPosesAreInterpolatedAtScanStamps) {
  const int64_t streamed = CreateMap("odom", kResolution);
  const int64_t posted = CreateMap("client", kResolution);
  testing::WsClient ws(server().port(), StreamPath(streamed));
  ws.SendText(Hello("rover", json::array({{{"id", 1}, {"type", "laser"}, {"T_base_sensor", {0.1, 0, 0.3, 0, 0, 0, 1}}}}),
                    {{"pose_source", "odometry"}, {"commit", {{"every_frames", 100}, {"every_s", 30}}}}));
  ReceiveOp(ws, "welcome");
  std::vector<float> ranges;
  for (int b = 0; b < 181; ++b) ranges.push_back(2.0f + 0.5f * std::sin(b * 0.1f));
  uint64_t seq = 0;
  const int64_t second = 1000000000LL;
  for (int i = 0; i <= 5; ++i) {
    ws.SendBinary(Frame(kOdometry, ++seq, i * second, 0, PlanarOdometry(0.2 * i, 0.1 * i, 0.1 * i)));
  }
  // Scans halfway between odometry stamps: the server must interpolate.
  for (int i = 0; i < 5; ++i) {
    ws.SendBinary(Frame(kLaser, ++seq, i * second + second / 2, 1, LaserPayload(-1.5708f, 0.01745f, 0.1f, 30.0f, ranges)));
    const core::Pose3 T_map_base = core::Interpolate(core::PoseFromPlanar(0.2 * i, 0.1 * i, 0.1 * i),
                                                     core::PoseFromPlanar(0.2 * (i + 1), 0.1 * (i + 1), 0.1 * (i + 1)), 0.5);
    core::Pose3 T_base_laser = core::Pose3::Identity();
    T_base_laser.translation() = Eigen::Vector3d(0.1, 0, 0.3);
    core::LaserScan scan;
    scan.angle_min = -1.5708f;
    scan.angle_increment = 0.01745f;
    scan.range_min = 0.1f;
    scan.range_max = 30.0f;
    scan.ranges = ranges;
    const core::ScanPoints sp = core::LaserToPoints(scan, 0);
    const core::Pose3 T_map_laser = T_map_base * T_base_laser;
    std::ostringstream target;
    target.precision(9);
    const Eigen::Vector3f o = T_map_laser.translation().cast<float>();
    target << MapPath(posted, "/scans") << "?origin=" << o.x() << "," << o.y() << "," << o.z() << "&max_range_m=" << sp.max_range_m;
    // As the session records the scan (relative to its node, docs/refusion.md) and fuses it.
    const core::RelativeScan record =
        core::MakeRelativeScan(sp.points_sensor, T_base_laser, sp.max_range_m, {kResolution / 2, 0.001});
    auto r = http().Post(target.str(), Floats(core::PointsInMap(record, T_map_base)), "application/octet-stream");
    ASSERT_EQ(r.status, 200) << r.body;
  }
  ws.SendText(R"({"op":"bye"})");  // commits now (the cadence would wait 30 s)
  for (uint64_t s = 1; s <= seq; ++s) EXPECT_EQ(ReceiveOp(ws, "ack")["seq"], s);
  ReceiveOp(ws, "bye");
  EXPECT_EQ(Bt(Fetch(streamed, kResolution)), Bt(Fetch(posted, kResolution)));
}

TEST_F(MapfusedTest, RealRgbdFramesAreFused) {
  const auto depth_path = MAPFUSE_REQUIRE_DATA("open3d-tum-frame/TUM_depth.png");
  const auto pair1 = MAPFUSE_REQUIRE_DATA("slambook2-rgbd/ch7_pair/1_depth.png");
  const auto pair2 = MAPFUSE_REQUIRE_DATA("slambook2-rgbd/ch7_pair/2_depth.png");
  const auto office = MAPFUSE_REQUIRE_DATA("pcl-office/office1.pcd");
  const int64_t id = CreateMap("rgbd", 0.05);
  testing::WsClient ws(server().port(), StreamPath(id));
  core::CameraIntrinsics k;  // TUM ROS default, 640 x 480
  ws.SendText(Hello("tum", json::array({{{"id", 0}, {"type", "depth"}, {"T_base_sensor", {0, 0, 0, 0, 0, 0, 1}},
                                         {"intrinsics", {{"fx", 525}, {"fy", 525}, {"cx", 319.5}, {"cy", 239.5}, {"width", 640}, {"height", 480}}}},
                                        {{"id", 1}, {"type", "cloud"}, {"T_base_sensor", {0, 0, 0, 0, 0, 0, 1}}}}),
                    {{"commit", {{"every_frames", 1}}}, {"filters", {{"voxel_grid", {{"leaf_size_m", 0.02}}}}}}));
  ReceiveOp(ws, "welcome");
  const core::Pose3 I = core::Pose3::Identity();
  uint64_t seq = 0;
  for (const auto& path : {depth_path, pair1, pair2}) {
    std::string payload;
    Put<uint16_t>(payload, 640);
    Put<uint16_t>(payload, 480);
    Put<uint8_t>(payload, 2);  // PNG, sent as read
    payload.append(3, '\0');
    Put<float>(payload, 5000.0f);
    payload += ReadFile(path);
    ++seq;
    ws.SendBinary(Frame(kDepth, seq, static_cast<int64_t>(seq), 0, payload, &I));
    json ack = ReceiveOp(ws, "ack");
    EXPECT_EQ(ack["seq"], seq);
    EXPECT_EQ(ack["version"], seq);
  }
  // The office cloud as a cloud frame (PCL reads it; its NaN pixels are no returns and stay out).
  pcl::PointCloud<pcl::PointXYZ> cloud;
  ASSERT_EQ(pcl::io::loadPCDFile(office.string(), cloud), 0);
  core::Points3f office_points;
  for (const auto& p : cloud.points)
    if (std::isfinite(p.x)) office_points.emplace_back(p.x, p.y, p.z);
  core::Pose3 aside = core::Pose3::Identity();
  aside.translation() = Eigen::Vector3d(5, 0, 0);  // elsewhere in the map, its own room
  ++seq;
  ws.SendBinary(Frame(kCloud, seq, static_cast<int64_t>(seq), 1, CloudPayload(office_points), &aside));
  EXPECT_EQ(ReceiveOp(ws, "ack")["seq"], seq);
  json stats = Json(http().Get(MapPath(id)));
  EXPECT_GT(stats["stats"]["leaves"].get<int>(), 1000);
  // Free space in front of the camera, occupied where the TUM frame's median depth is (2.42 m).
  json q = PostJson(MapPath(id, "/query/points"), {{"points", {{0.0, 0.0, 0.8}}}});
  EXPECT_EQ(q["results"][0]["state"], "free");
}

TEST_F(MapfusedTest, SessionFiltersShapeWhatIsFused) {
  // A dense wall at x = 2, a floor patch at z = -1 and one stray return at (1, 1.5, 0.5).
  core::Points3f cloud;
  for (float y = -1.0f; y <= 1.0f; y += 0.01f)
    for (float z = -0.5f; z <= 0.5f; z += 0.01f) cloud.emplace_back(2.02f, y, z);
  for (float x = 0.5f; x <= 1.5f; x += 0.05f)
    for (float y = -0.5f; y <= 0.5f; y += 0.05f) cloud.emplace_back(x, y, -1.02f);
  cloud.emplace_back(1.02f, 1.52f, 0.52f);
  const core::Pose3 I = core::Pose3::Identity();
  auto stream = [&](const json& filters) {
    const int64_t id = CreateMap("filters", kResolution);
    testing::WsClient ws(server().port(), StreamPath(id));
    ws.SendText(Hello("r", CloudSensor(), {{"commit", {{"every_frames", 1}}}, {"filters", filters}}));
    ReceiveOp(ws, "welcome");
    ws.SendBinary(Frame(kCloud, 1, 0, 0, CloudPayload(cloud), &I));
    EXPECT_EQ(ReceiveOp(ws, "ack")["seq"], 1);
    return id;
  };
  auto state = [&](int64_t id, double x, double y, double z) {
    return PostJson(MapPath(id, "/query/points"), {{"points", {{x, y, z}}}})["results"][0]["state"].get<std::string>();
  };
  auto occupied_count = [&](int64_t id) {
    return Json(http().Get(MapPath(id, "/voxels?state=occupied")))["count"].get<int>();
  };
  const int64_t plain = stream(json::object());
  EXPECT_EQ(state(plain, 1.05, 0.05, -1.05), "occupied");  // floor
  EXPECT_EQ(state(plain, 1.05, 1.55, 0.55), "occupied");   // stray return
  const int64_t cut = stream({{"pass_through", {{"min", {-5, -5, -0.8}}, {"max", {5, 5, 5}}}}});
  EXPECT_EQ(state(cut, 1.05, 0.05, -1.05), "unknown");  // the floor was cut away in the map frame
  EXPECT_EQ(state(cut, 2.05, 0.05, 0.05), "occupied");
  const int64_t sor = stream({{"statistical_outlier", {{"mean_k", 10}, {"stddev_mul", 1.0}}}});
  EXPECT_EQ(state(sor, 1.05, 1.55, 0.55), "unknown");  // the stray return was an outlier
  EXPECT_EQ(state(sor, 2.05, 0.05, 0.05), "occupied");
  const int64_t coarse = stream({{"voxel_grid", {{"leaf_size_m", 0.5}}}});
  EXPECT_LT(occupied_count(coarse), occupied_count(plain) / 4);  // one end point per 0.5 m cell
  const int64_t smooth = stream({{"mls", {{"search_radius_m", 0.05}}}});
  EXPECT_GT(occupied_count(smooth), 0);
  EXPECT_EQ(state(smooth, 2.05, 0.05, 0.05), "occupied");
}

TEST_F(MapfusedTest, SigtermCommitsAndAcknowledgesWhatSessionsHold) {
  const int64_t id = CreateMap("shutdown", kResolution);
  testing::WsClient ws(server().port(), StreamPath(id));
  // A cadence that would hold the frames for a minute: only the shutdown commits them.
  ws.SendText(Hello("r", CloudSensor(), {{"commit", {{"every_frames", 1000}, {"every_s", 60}}}}));
  ReceiveOp(ws, "welcome");
  const core::Pose3 I = core::Pose3::Identity();
  for (int i = 1; i <= 5; ++i) {
    core::Points3f wall;
    for (float y = -0.5f; y <= 0.5f; y += 0.1f) wall.emplace_back(1.05f + 0.2f * i, y, 0.05f);
    ws.SendBinary(Frame(kCloud, i, i, 0, CloudPayload(wall), &I));
  }
  ws.SendText(R"({"op":"stats"})");
  EXPECT_EQ(ReceiveOp(ws, "stats")["received"], 5);  // all five are in the session
  ::kill(server().pid(), SIGTERM);
  std::set<uint64_t> acked;
  uint64_t version = 0;
  while (auto m = ws.Receive()) {
    json j = json::parse(m->data);
    if (j["op"] == "ack") acked.insert(j["seq"].get<uint64_t>());
    if (j["op"] == "bye") version = j["version"];
  }
  EXPECT_EQ(ws.close_code(), 1001);  // going away
  EXPECT_EQ(acked, (std::set<uint64_t>{1, 2, 3, 4, 5}));
  EXPECT_EQ(version, 1u);
  EXPECT_EQ(server().Terminate(), 0);
  server().Restart();
  Reconnect();
  EXPECT_EQ(Json(http().Get(MapPath(id)))["version"], 1);  // acknowledged, so stored
  EXPECT_EQ(PostJson(MapPath(id, "/query/points"), {{"points", {{2.05, 0.05, 0.05}}}})["results"][0]["state"], "occupied");
}

// ---- malformed input ----

TEST_F(MapfusedTest, StreamRejectsBadFramesAndKeepsTheMap) {
  const core::CameraIntrinsics k = SmallCamera();
  const int64_t id = CreateMap("bad", kResolution);
  testing::WsClient ws(server().port(), StreamPath(id));
  ws.SendText(Hello("r", json::array({DepthSensor(k)[0], {{"id", 1}, {"type", "cloud"}}})));
  ReceiveOp(ws, "welcome");
  const core::Pose3 I = core::Pose3::Identity();
  auto expect_error = [&](const std::string& frame, const std::string& code) {
    SCOPED_TRACE(code);
    ws.SendBinary(frame);
    json e = ReceiveOp(ws, "error");
    EXPECT_EQ(e["code"], code) << e.dump();
  };
  std::vector<uint16_t> small(80 * 60, 10000);
  expect_error(Frame(kDepth, 1, 0, 0, DepthPayload(small, 80, 60, 5000), &I), "wrong_image_size");
  expect_error(Frame(9, 2, 0, 0, "x", &I), "unknown_type");
  expect_error(Frame(kCloud, 3, 0, 7, CloudPayload({{1, 0, 0}}), &I), "unknown_sensor");
  expect_error(Frame(kCloud, 4, 0, 1, CloudPayload({{1, 0, 0}})), "missing_pose");
  expect_error(Frame(kCloud, 5, 0, 1, CloudPayload({{std::nanf(""), 0, 0}}), &I), "invalid_frame");
  core::Pose3 nan_pose = core::Pose3::Identity();
  nan_pose.translation().x() = std::nan("");
  expect_error(Frame(kCloud, 6, 0, 1, CloudPayload({{1, 0, 0}}), &nan_pose), "invalid_pose");
  expect_error(Frame(kCloud, 7, 0, 1, CloudPayload({{1e7f, 0, 0}}), &I), "out_of_bounds");
  std::string truncated_cloud = CloudPayload({{1, 0, 0}, {2, 0, 0}});
  truncated_cloud.resize(truncated_cloud.size() - 4);
  expect_error(Frame(kCloud, 8, 0, 1, truncated_cloud, &I), "invalid_frame");
  expect_error(Frame(kCloud, 8, 0, 1, CloudPayload({{1, 0, 0}}), &I), "out_of_order");
  ws.SendText(R"({"op":"flush"})");
  ReceiveOp(ws, "flushed");
  EXPECT_EQ(Json(http().Get(MapPath(id)))["version"], 0);  // nothing reached the map
  // A frame whose header lies about its length is a protocol error: the connection closes.
  std::string lying = Frame(kCloud, 9, 0, 1, CloudPayload({{1, 0, 0}}), &I);
  lying.resize(lying.size() - 1);
  ws.SendBinary(lying);
  while (ws.Receive()) {
  }
  EXPECT_EQ(ws.close_code(), 1002);
  EXPECT_EQ(Json(http().Get(MapPath(id)))["version"], 0);
}

TEST_F(MapfusedTest, StreamClosesOnFramesBeforeHelloAndBadHello) {
  const int64_t id = CreateMap("m", kResolution);
  {
    testing::WsClient ws(server().port(), StreamPath(id));
    core::Pose3 I = core::Pose3::Identity();
    ws.SendBinary(Frame(kCloud, 1, 0, 0, CloudPayload({{1, 0, 0}}), &I));
    while (ws.Receive()) {
    }
    EXPECT_EQ(ws.close_code(), 1002);
  }
  {
    testing::WsClient ws(server().port(), StreamPath(id));
    ws.SendText(R"({"op":"hello","sensors":[{"id":0,"type":"depth"}]})");  // depth without intrinsics
    json e = ReceiveOp(ws, "error");
    EXPECT_EQ(e["code"], "invalid_hello");
    while (ws.Receive()) {
    }
    EXPECT_EQ(ws.close_code(), 1008);
  }
  {
    testing::WsClient ws(server().port(), StreamPath(id));
    ws.SendText("not json");
    while (ws.Receive()) {
    }
    EXPECT_EQ(ws.close_code(), 1002);
  }
  {
    testing::WsClient ws(server().port(), StreamPath(id));
    ws.SendText(Hello("r", CloudSensor()));
    ReceiveOp(ws, "welcome");
    try {
      ws.SendBinary(std::string((64u << 20) + 1, 'x'));
    } catch (const std::runtime_error&) {
      // the server may close before it has read the whole message
    }
    while (ws.Receive()) {
    }
    EXPECT_EQ(ws.close_code(), 1009);
  }
  EXPECT_EQ(Json(http().Get(MapPath(id)))["version"], 0);
}

TEST_F(MapfusedTest, FullQueueRejectsFramesWithoutLosingAny) {
  const int64_t id = CreateMap("queue", 0.02);
  testing::WsClient ws(server().port(), StreamPath(id));
  ws.SendText(Hello("r", CloudSensor(), {{"queue", {{"max_frames", 1}}}, {"commit", {{"every_frames", 1}}}}));
  ReceiveOp(ws, "welcome");
  core::Pose3 I = core::Pose3::Identity();
  // Heavy frames sent at once: most find the one-frame queue full.
  auto cloud = RoomScan(1, Eigen::Vector3f::Zero(), 20000);
  const std::string payload = CloudPayload(cloud);
  constexpr int kFrames = 8;
  for (int i = 1; i <= kFrames; ++i) ws.SendBinary(Frame(kCloud, i, i, 0, payload, &I));
  std::set<uint64_t> acked, rejected;
  while (acked.size() + rejected.size() < kFrames) {
    auto m = ws.Receive();
    ASSERT_TRUE(m);
    json j = json::parse(m->data);
    if (j["op"] == "ack") acked.insert(j["seq"].get<uint64_t>());
    if (j["op"] == "error") {
      ASSERT_EQ(j["code"], "queue_full");
      rejected.insert(j["seq"].get<uint64_t>());
    }
  }
  EXPECT_GT(rejected.size(), 0u);
  EXPECT_GT(acked.size(), 0u);
  ws.SendText(R"({"op":"stats"})");
  EXPECT_EQ(ReceiveOp(ws, "stats")["rejected"], rejected.size());
  // Resent with their own sequence numbers, one at a time, the rejected frames all get in.
  for (uint64_t seq : rejected) {
    ws.SendBinary(Frame(kCloud, seq, static_cast<int64_t>(seq), 0, payload, &I));
    EXPECT_EQ(ReceiveOp(ws, "ack")["seq"], seq);
  }
  ws.SendText(R"({"op":"stats"})");
  EXPECT_EQ(ReceiveOp(ws, "stats")["fused"], kFrames);
}

TEST_F(MapfusedTest, DeletingAMapEndsItsSessions) {
  const int64_t id = CreateMap("gone", kResolution);
  testing::WsClient ws(server().port(), StreamPath(id));
  ws.SendText(Hello("r", CloudSensor()));
  ReceiveOp(ws, "welcome");
  EXPECT_EQ(http().Delete(MapPath(id)).status, 204);
  bool told = false;
  while (auto m = ws.Receive()) told = told || json::parse(m->data).value("code", "") == "map_not_found";
  EXPECT_TRUE(told);
  EXPECT_EQ(ws.close_code(), 4004);
}

// Regression tests for inputs that crashed or swamped the server (review of the first version).

TEST_F(MapfusedTest, ShortFrameWithPoseFlagClosesWithoutKillingTheServer) {
  const int64_t id = CreateMap("m", kResolution);
  testing::WsClient ws(server().port(), StreamPath(id));
  ws.SendText(Hello("r", CloudSensor()));
  ReceiveOp(ws, "welcome");
  std::string frame = Frame(kCloud, 1, 0, 0, "");
  frame[5] = 1;  // says a pose block follows, but the payload is empty
  ws.SendBinary(frame);
  while (ws.Receive()) {
  }
  EXPECT_EQ(ws.close_code(), 1002);
  EXPECT_EQ(http().Get("/healthz").status, 200);
}

TEST_F(MapfusedTest, DeeplyNestedHelloIsRefused) {
  const int64_t id = CreateMap("m", kResolution);
  testing::WsClient ws(server().port(), StreamPath(id));
  std::string deep = R"({"op":"hello","sensors":)" + std::string(100000, '[') + std::string(100000, ']') + "}";
  ws.SendText(deep);
  while (ws.Receive()) {
  }
  EXPECT_EQ(ws.close_code(), 1002);
  EXPECT_EQ(http().Get("/healthz").status, 200);
}

TEST_F(MapfusedTest, ClientThatNeverReadsIsDropped) {
  const int64_t id = CreateMap("m", kResolution);
  {
    testing::WsClient ws(server().port(), StreamPath(id));
    ws.SendText(Hello("r", CloudSensor()));
    try {
      for (int i = 0; i < 200000; ++i) ws.SendText(R"({"op":"stats"})");
    } catch (const std::runtime_error&) {
      // dropped by the server while we were still sending: what we want
    }
    try {
      while (ws.Receive()) {
      }
    } catch (const std::runtime_error&) {
    }
  }
  EXPECT_EQ(http().Get("/healthz").status, 200);
}

TEST_F(MapfusedTest, DepthPngLargerThanItsHeaderIsRefusedBeforeDecoding) {
  const core::CameraIntrinsics k = SmallCamera();
  const int64_t id = CreateMap("m", kResolution);
  testing::WsClient ws(server().port(), StreamPath(id));
  ws.SendText(Hello("r", DepthSensor(k)));
  ReceiveOp(ws, "welcome");
  // A PNG signature and IHDR that claim 16000 x 16000 pixels.
  std::string png("\x89PNG\r\n\x1a\n\0\0\0\x0dIHDR\0\0\x3e\x80\0\0\x3e\x80\x10\0\0\0\0", 29);
  std::string payload;
  Put<uint16_t>(payload, static_cast<uint16_t>(k.width));
  Put<uint16_t>(payload, static_cast<uint16_t>(k.height));
  Put<uint8_t>(payload, 2);
  payload.append(3, '\0');
  Put<float>(payload, 5000.0f);
  const core::Pose3 I = core::Pose3::Identity();
  ws.SendBinary(Frame(kDepth, 1, 0, 0, payload + png, &I));
  EXPECT_EQ(ReceiveOp(ws, "error")["code"], "wrong_image_size");
}

TEST_F(MapfusedTest, FramesWaitingForOdometryCountAgainstTheQueue) {
  const int64_t id = CreateMap("m", kResolution);
  testing::WsClient ws(server().port(), StreamPath(id));
  ws.SendText(Hello("r", CloudSensor(), {{"pose_source", "odometry"}, {"queue", {{"max_frames", 2}}}, {"pose_timeout_s", 30}}));
  ReceiveOp(ws, "welcome");
  for (int i = 1; i <= 5; ++i) ws.SendBinary(Frame(kCloud, i, 1000 + i, 0, CloudPayload({{1, 0, 0}})));
  int rejected = 0;
  for (int i = 0; i < 3; ++i) {
    json e = ReceiveOp(ws, "error");
    rejected += e["code"] == "queue_full";
  }
  EXPECT_EQ(rejected, 3);  // two frames wait for odometry that never comes; the rest are refused
}

}  // namespace
}  // namespace mapfuse::e2e
