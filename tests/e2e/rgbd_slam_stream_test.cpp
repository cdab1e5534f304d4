// pose_source rgbd_slam through the WebSocket (issue 13, docs/rgbd-slam.md): a simulated textured room
// streamed as depth + PNG colour frames without poses; the server tracks the camera, acks carry the
// pose and the tracking state, a frame it cannot trust is acknowledged as tracking_lost and not fused,
// the loop closes and its correction re-fuses the map; the stored trajectory is scored against the
// true poses and the map against the one fused at the true poses.
#include <gtest/gtest.h>

#include <nlohmann/json.hpp>
#include <octomap/OcTree.h>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include <array>
#include <cmath>
#include <memory>
#include <set>
#include <sstream>
#include <string>
#include <vector>

#include "e2e_fixture.h"
#include "mapfuse/vslam/evaluation.h"
#include "stream_fixture.h"
#include "testing/room_sim.h"

namespace mapfuse::e2e {
namespace {

using nlohmann::json;

constexpr int64_t kFramePeriodNs = 33'333'333;  // 30 Hz
constexpr float kDepthScale = 5000.0f;          // TUM's: 0.2 mm per unit, 13 m at most
constexpr size_t kStride = 3;     // every third pose of the slow loop: 7.9 cm and 1.8 degrees at 30 Hz
constexpr size_t kFrames = 220;   // a lap (200) and on over the start, where the loop closes
constexpr size_t kBlankAfter = 80;  // a frame the tracker cannot trust follows this one
constexpr size_t kWindow = 48;    // frames in flight: 640 x 480 depth is 600 KiB a frame

std::string StreamPath(int64_t id) { return "/v1/maps/" + std::to_string(id) + "/stream"; }

struct EncodedFrame {
  int64_t stamp_ns = 0;
  core::Pose3 T_map_camera;
  std::string depth, color;  // payloads
};

std::string ColorPayload(const cv::Mat& bgr) {
  std::vector<uint8_t> png;
  cv::imencode(".png", bgr, png);
  std::string p;
  Put<uint8_t>(p, 1);  // PNG
  p.append(3, '\0');
  p.append(png.begin(), png.end());
  return p;
}

std::vector<EncodedFrame> RenderSequence(const testing::RgbdSequence& seq) {
  std::vector<EncodedFrame> out;
  for (size_t n = 0; n < kFrames; ++n) {
    const core::Pose3& pose = seq.poses[(n * kStride) % seq.poses.size()];  // on past the lap's end
    const testing::RgbdFrame f = testing::RenderRgbdFrame(seq.room, pose, seq.camera, 100 + n, seq.colour);
    std::vector<uint16_t> depth(f.depth_m.size());
    for (size_t i = 0; i < depth.size(); ++i) {
      depth[i] = static_cast<uint16_t>(std::min(65535.0f, std::round(f.depth_m[i] * kDepthScale)));
    }
    cv::Mat rgb(f.height_px, f.width_px, CV_8UC3, const_cast<uint8_t*>(f.rgb.data())), bgr;
    cv::cvtColor(rgb, bgr, cv::COLOR_RGB2BGR);
    out.push_back({static_cast<int64_t>(n) * kFramePeriodNs, pose,
                   DepthPayload(depth, static_cast<uint16_t>(f.width_px), static_cast<uint16_t>(f.height_px), kDepthScale),
                   ColorPayload(bgr)});
  }
  return out;
}

std::set<std::array<uint16_t, 3>> OccupiedKeys(const std::string& bt, double resolution_m) {
  std::set<std::array<uint16_t, 3>> keys;
  std::istringstream in(bt);
  octomap::OcTree tree(resolution_m);
  EXPECT_TRUE(tree.readBinary(in));
  tree.expand();
  for (auto it = tree.begin_leafs(), end = tree.end_leafs(); it != end; ++it) {
    if (tree.isNodeOccupied(*it)) keys.insert({it.getKey()[0], it.getKey()[1], it.getKey()[2]});
  }
  return keys;
}

double SharedFraction(const std::set<std::array<uint16_t, 3>>& reference, const std::set<std::array<uint16_t, 3>>& other) {
  size_t shared = 0;
  for (const auto& k : reference) shared += other.count(k);
  return reference.empty() ? 0.0 : static_cast<double>(shared) / static_cast<double>(reference.size());
}

json PoseArray(const core::Pose3& p) {
  const auto a = core::PoseToArray(p);
  return json(std::vector<double>(a.begin(), a.end()));
}

std::vector<vslam::StampedPose> ReadTum(const std::string& text) {
  std::vector<vslam::StampedPose> out;
  std::istringstream in(text);
  std::string line;
  while (std::getline(in, line)) {
    if (line.empty() || line[0] == '#') continue;
    std::istringstream f(line);
    double t, x, y, z, qx, qy, qz, qw;
    f >> t >> x >> y >> z >> qx >> qy >> qz >> qw;
    vslam::StampedPose p;
    p.stamp_ns = std::llround(t * 1e9);
    p.T_world_camera.linear() = Eigen::Quaterniond(qw, qx, qy, qz).normalized().toRotationMatrix();
    p.T_world_camera.translation() = Eigen::Vector3d(x, y, z);
    out.push_back(p);
  }
  return out;
}

TEST_F(MapfusedTest, RgbdSlamSessionMapsASimulatedRoomWithoutPoses) {
  testing::RgbdSequence seq = testing::MakeSlowRoomLoop();
  const int kWidth = seq.camera.width_px, kHeight = seq.camera.height_px;  // 640 x 480
  const std::vector<EncodedFrame> frames = RenderSequence(seq);
  ASSERT_EQ(frames.size(), kFrames);
  const testing::PinholeIntrinsics k = testing::CameraIntrinsics(seq.camera);
  const json depth_sensor = {{"id", 0},
                             {"type", "depth"},
                             {"T_base_sensor", {0, 0, 0, 0, 0, 0, 1}},
                             {"intrinsics", {{"fx", k.fx}, {"fy", k.fy}, {"cx", k.cx}, {"cy", k.cy}, {"width", kWidth}, {"height", kHeight}}},
                             {"max_range_m", 7.0}};

  // The reference: the same frames at their true poses.
  const int64_t truth_id = CreateMap("room-truth", 0.05);
  {
    testing::WsClient ws(server().port(), StreamPath(truth_id));
    ws.SendText(json{{"op", "hello"}, {"protocol", 1}, {"pose_source", "client"}, {"sensors", json::array({depth_sensor})},
                     {"queue", {{"max_frames", 4096}}}}.dump());
    ReceiveOp(ws, "welcome");
    uint64_t seq_no = 0;
    for (const EncodedFrame& f : frames) ws.SendBinary(Frame(kDepth, ++seq_no, f.stamp_ns, 0, f.depth, &f.T_map_camera));
    ws.SendText(R"({"op":"bye"})");
    ReceiveOp(ws, "bye");
  }

  const int64_t id = CreateMap("room-slam", 0.05);
  testing::WsClient ws(server().port(), StreamPath(id));
  ws.SendText(json{{"op", "hello"},
                   {"protocol", 1},
                   {"robot", "handheld"},
                   {"pose_source", {{"kind", "rgbd_slam"}}},
                   {"initial_pose", PoseArray(frames.front().T_map_camera)},
                   {"sensors", json::array({depth_sensor, {{"id", 1}, {"type", "color"}}})},
                   {"queue", {{"max_frames", 4096}}}}
                  .dump());
  const std::string sid = ReceiveOp(ws, "welcome")["session"];
  uint64_t seq_no = 0;
  std::set<uint64_t> depth_seqs;
  uint64_t blank_seq = 0;
  const std::vector<uint16_t> flat_depth(kWidth * kHeight, static_cast<uint16_t>(2.0 * kDepthScale));
  const cv::Mat grey(kHeight, kWidth, CV_8UC3, cv::Scalar(128, 128, 128));
  size_t acks = 0, tracked = 0, corrections = 0, loops_acked = 0, corrections_after_loop = 0;
  std::string blank_tracking;
  bool bye = false;
  // Reads messages until at most `in_flight` frames are unanswered (or until bye).
  auto pump = [&](size_t in_flight) {
    while (!bye && seq_no - acks > in_flight) {
      auto m = ws.Receive();
      ASSERT_TRUE(m) << "closed before bye";
      const json j = json::parse(m->data);
      const std::string op = j.value("op", "");
      ASSERT_NE(op, "error") << j.dump();
      if (op == "bye") bye = true;
      if (op == "correction_applied") {
        ++corrections;
        corrections_after_loop += loops_acked > 0;
        EXPECT_EQ(j["id"].get<std::string>().rfind("slam-", 0), 0u) << j.dump();
      }
      if (op != "ack") continue;
      ++acks;
      loops_acked += j.value("loop_closed", false);
      const uint64_t s = j["seq"];
      if (s == blank_seq) {
        blank_tracking = j.value("tracking", "");
        EXPECT_FALSE(j.contains("T_map_base")) << j.dump();
      } else if (depth_seqs.count(s) != 0) {
        EXPECT_TRUE(j.contains("T_map_base")) << j.dump();
        const std::string t = j.value("tracking", "");
        EXPECT_TRUE(t == "tracked" || t == "relocalised") << j.dump();
        tracked += t == "tracked" || t == "relocalised";
      } else {
        EXPECT_FALSE(j.contains("tracking")) << j.dump();  // colour frames
      }
    }
  };
  for (size_t n = 0; n < frames.size(); ++n) {
    // Depth first, then its colour image (the order `mapfuse replay tum --color` sends them in).
    ws.SendBinary(Frame(kDepth, ++seq_no, frames[n].stamp_ns, 0, frames[n].depth));
    depth_seqs.insert(seq_no);
    ws.SendBinary(Frame(kColor, ++seq_no, frames[n].stamp_ns, 1, frames[n].color));
    if (n == kBlankAfter) {
      // A covered lens: a uniform grey image over a flat depth.
      const int64_t stamp = frames[n].stamp_ns + kFramePeriodNs / 2;
      ws.SendBinary(Frame(kDepth, ++seq_no, stamp, 0, DepthPayload(flat_depth, kWidth, kHeight, kDepthScale)));
      blank_seq = seq_no;
      ws.SendBinary(Frame(kColor, ++seq_no, stamp, 1, ColorPayload(grey)));
    }
    pump(kWindow);
  }
  pump(0);
  ws.SendText(R"({"op":"bye"})");
  while (!bye) {  // the loop's last correction, then bye
    auto m = ws.Receive();
    ASSERT_TRUE(m) << "closed before bye";
    const json j = json::parse(m->data);
    ASSERT_NE(j.value("op", ""), "error") << j.dump();
    if (j.value("op", "") == "correction_applied") {
      ++corrections;
      corrections_after_loop += loops_acked > 0;
    }
    bye = j.value("op", "") == "bye";
  }
  // The frames where loops closed are marked, and the corrections come after them.
  EXPECT_GE(loops_acked, 1u);
  EXPECT_EQ(corrections_after_loop, corrections);
  EXPECT_EQ(blank_tracking, "tracking_lost");
  EXPECT_EQ(tracked, kFrames);
  EXPECT_GE(corrections, 1u) << "the loop did not close";

  // The trajectory the session stored (after the loop's correction) against the true poses; both start
  // at the true first pose, so no alignment.
  const testing::HttpResponse tum = http().Get(MapPath(id, "/sessions/" + sid + "/trajectory?format=tum"));
  ASSERT_EQ(tum.status, 200);
  const std::vector<vslam::StampedPose> estimate = ReadTum(tum.body);
  EXPECT_EQ(estimate.size(), kFrames);  // the blank frame is not a node
  std::vector<vslam::StampedPose> truth;
  for (const EncodedFrame& f : frames) truth.push_back({f.stamp_ns, f.T_map_camera});
  vslam::AteOptions none;
  none.alignment = vslam::Alignment::kNone;
  const vslam::AteResult ate = vslam::ComputeAte(truth, estimate, none);

  const auto reference = OccupiedKeys(http().Get(MapPath(truth_id, "/octomap.bt")).body, 0.05);
  const auto slam_map = OccupiedKeys(http().Get(MapPath(id, "/octomap.bt")).body, 0.05);
  const double recall = SharedFraction(reference, slam_map), precision = SharedFraction(slam_map, reference);
  std::printf("rgbd_slam: %zu frames, ATE rmse %.4f m (max %.4f), %zu corrections; occupied voxels: true poses %zu, "
              "slam %zu (%.4f of the true ones, %.4f of its own shared)\n",
              estimate.size(), ate.translation_m.rmse, ate.translation_m.max, corrections, reference.size(),
              slam_map.size(), recall, precision);
  EXPECT_EQ(ate.translation_m.count, kFrames);
  // Measured: 0.90 cm, 0.935 and 0.982 (docs/rgbd-slam.md); issue 13 asks 1.5 cm on the bench's
  // sequence, and the map within 2 points of the true poses' on completeness.
  EXPECT_LT(ate.translation_m.rmse, 0.015);
  ASSERT_GT(reference.size(), 5000u);
  EXPECT_GE(recall, 0.91);
  EXPECT_GE(precision, 0.97);
}

// Two robots in the same room (room_sim's two-robot sequence: A on the slow loop, B lower and further
// in on half a lap the other way), streaming at once into one map, each from the initial_pose its
// hello gives. Relocalising a session against the map's stored keyframes instead is not built yet
// (docs/rgbd-slam.md).
TEST_F(MapfusedTest, TwoRgbdSlamRobotsMapOneRoomFromTheirInitialPoses) {
  constexpr size_t kStrideTwo = 4;  // A: 150 frames 10.6 cm apart; B: 75 frames 9.3 cm apart
  const testing::TwoRobotSequence two = testing::MakeTwoRobotRoomSequence();
  testing::RgbdSequence a{two.room, two.camera, two.colour, two.poses_a, 0};
  testing::RgbdSequence b{two.room, two.camera, two.colour, two.poses_b, 0};
  auto render = [&](const testing::RgbdSequence& seq) {
    std::vector<EncodedFrame> out;
    for (size_t i = 0; i < seq.poses.size(); i += kStrideTwo) {
      const testing::RgbdFrame f = testing::RenderRgbdFrame(seq.room, seq.poses[i], seq.camera, 300 + i, seq.colour);
      std::vector<uint16_t> depth(f.depth_m.size());
      for (size_t p = 0; p < depth.size(); ++p) depth[p] = static_cast<uint16_t>(std::min(65535.0f, std::round(f.depth_m[p] * kDepthScale)));
      cv::Mat rgb(f.height_px, f.width_px, CV_8UC3, const_cast<uint8_t*>(f.rgb.data())), bgr;
      cv::cvtColor(rgb, bgr, cv::COLOR_RGB2BGR);
      out.push_back({static_cast<int64_t>(out.size()) * kFramePeriodNs, seq.poses[i],
                     DepthPayload(depth, static_cast<uint16_t>(f.width_px), static_cast<uint16_t>(f.height_px), kDepthScale),
                     ColorPayload(bgr)});
    }
    return out;
  };
  const std::vector<EncodedFrame> frames_a = render(a), frames_b = render(b);
  const testing::PinholeIntrinsics k = testing::CameraIntrinsics(two.camera);
  const json depth_sensor = {{"id", 0},
                             {"type", "depth"},
                             {"T_base_sensor", {0, 0, 0, 0, 0, 0, 1}},
                             {"intrinsics", {{"fx", k.fx}, {"fy", k.fy}, {"cx", k.cx}, {"cy", k.cy},
                                             {"width", two.camera.width_px}, {"height", two.camera.height_px}}},
                             {"max_range_m", 7.0}};
  const int64_t id = CreateMap("two-robots", 0.05);
  const int64_t truth_id = CreateMap("two-robots-truth", 0.05);
  struct Robot {
    const std::vector<EncodedFrame>* frames;
    std::unique_ptr<testing::WsClient> ws;
    std::string sid;
    uint64_t sent = 0, acked = 0;
    size_t tracked = 0;
  };
  std::vector<Robot> robots(2);
  robots[0].frames = &frames_a;
  robots[1].frames = &frames_b;
  for (Robot& r : robots) {
    r.ws = std::make_unique<testing::WsClient>(server().port(), StreamPath(id));
    r.ws->SendText(json{{"op", "hello"}, {"protocol", 1}, {"pose_source", {{"kind", "rgbd_slam"}}},
                        {"initial_pose", PoseArray(r.frames->front().T_map_camera)},
                        {"sensors", json::array({depth_sensor, {{"id", 1}, {"type", "color"}}})},
                        {"queue", {{"max_frames", 4096}}}}.dump());
    r.sid = ReceiveOp(*r.ws, "welcome")["session"];
  }
  auto pump = [&](Robot& r, size_t in_flight) {
    while (r.sent - r.acked > in_flight) {
      auto m = r.ws->Receive();
      ASSERT_TRUE(m);
      const json j = json::parse(m->data);
      ASSERT_NE(j.value("op", ""), "error") << j.dump();
      if (j.value("op", "") != "ack") continue;
      ++r.acked;
      const std::string t = j.value("tracking", "");
      r.tracked += t == "tracked" || t == "relocalised";
      EXPECT_NE(t, "tracking_lost") << j.dump();
    }
  };
  // Interleaved: both robots' frames in flight at once.
  for (size_t n = 0; n < std::max(frames_a.size(), frames_b.size()); ++n) {
    for (Robot& r : robots) {
      if (n >= r.frames->size()) continue;
      const EncodedFrame& f = (*r.frames)[n];
      r.ws->SendBinary(Frame(kDepth, ++r.sent, f.stamp_ns, 0, f.depth));
      r.ws->SendBinary(Frame(kColor, ++r.sent, f.stamp_ns, 1, f.color));
      pump(r, kWindow);
    }
  }
  for (Robot& r : robots) {
    pump(r, 0);
    r.ws->SendText(R"({"op":"bye"})");
    ReceiveOp(*r.ws, "bye");
    EXPECT_EQ(r.tracked, r.frames->size());
  }
  // Each robot's stored trajectory against its true poses.
  for (const Robot& r : robots) {
    const testing::HttpResponse tum = http().Get(MapPath(id, "/sessions/" + r.sid + "/trajectory?format=tum"));
    ASSERT_EQ(tum.status, 200);
    std::vector<vslam::StampedPose> truth;
    for (const EncodedFrame& f : *r.frames) truth.push_back({f.stamp_ns, f.T_map_camera});
    vslam::AteOptions none;
    none.alignment = vslam::Alignment::kNone;
    const vslam::AteResult ate = vslam::ComputeAte(truth, ReadTum(tum.body), none);
    std::printf("robot %s: %zu frames, ATE rmse %.4f m (max %.4f)\n", r.sid.c_str(), r.frames->size(),
                ate.translation_m.rmse, ate.translation_m.max);
    EXPECT_EQ(ate.translation_m.count, r.frames->size());
    EXPECT_LT(ate.translation_m.rmse, 0.015);  // measured 0.42 cm (A) and 0.51 cm (B)
  }
  // The one map against both robots' frames fused at their true poses.
  for (const auto* frames : {&frames_a, &frames_b}) {
    testing::WsClient ws(server().port(), StreamPath(truth_id));
    ws.SendText(json{{"op", "hello"}, {"protocol", 1}, {"pose_source", "client"}, {"sensors", json::array({depth_sensor})},
                     {"queue", {{"max_frames", 4096}}}}.dump());
    ReceiveOp(ws, "welcome");
    uint64_t s = 0;
    for (const EncodedFrame& f : *frames) ws.SendBinary(Frame(kDepth, ++s, f.stamp_ns, 0, f.depth, &f.T_map_camera));
    ws.SendText(R"({"op":"bye"})");
    ReceiveOp(ws, "bye");
  }
  const auto reference = OccupiedKeys(http().Get(MapPath(truth_id, "/octomap.bt")).body, 0.05);
  const auto shared = OccupiedKeys(http().Get(MapPath(id, "/octomap.bt")).body, 0.05);
  const double recall = SharedFraction(reference, shared), precision = SharedFraction(shared, reference);
  std::printf("two robots, one map: %zu occupied voxels (true poses %zu): %.4f of the true ones, %.4f of its own shared\n",
              shared.size(), reference.size(), recall, precision);
  EXPECT_GE(recall, 0.90);  // measured 0.942 and 0.967
  EXPECT_GE(precision, 0.94);
}

TEST_F(MapfusedTest, RgbdSlamHelloAndFrameErrors) {
  const int64_t id = CreateMap("slam-errors", 0.05);
  const json depth = {{"id", 0}, {"type", "depth"}, {"intrinsics", {{"fx", 300}, {"fy", 300}, {"cx", 160}, {"cy", 120}, {"width", 320}, {"height", 240}}}};
  const json color = {{"id", 1}, {"type", "color"}};
  auto hello = [&](json pose_source, json sensors) {
    return json{{"op", "hello"}, {"protocol", 1}, {"pose_source", pose_source}, {"sensors", sensors}}.dump();
  };
  auto hello_error = [&](const std::string& h) {
    testing::WsClient ws(server().port(), StreamPath(id));
    ws.SendText(h);
    return ReceiveOp(ws, "error");
  };
  json e = hello_error(hello({{"kind", "rgbd_slam"}}, json::array({depth})));  // no colour sensor
  EXPECT_EQ(e["code"], "invalid_hello");
  EXPECT_NE(e["message"].get<std::string>().find("one depth and one color"), std::string::npos) << e.dump();
  e = hello_error(hello({{"kind", "rgbd_slam"}, {"orb", {{"features", 5}}}}, json::array({depth, color})));
  EXPECT_EQ(e["code"], "invalid_hello");
  EXPECT_NE(e["message"].get<std::string>().find("features"), std::string::npos) << e.dump();
  e = hello_error(hello({{"kind", "rgbd_slam"}, {"loop_closure", 1}}, json::array({depth, color})));
  EXPECT_NE(e["message"].get<std::string>().find("loop_closure must be true or false"), std::string::npos) << e.dump();
  e = hello_error(hello({{"kind", "rgbd_slam"}, {"min_inlier", 30}}, json::array({depth, color})));  // a typo
  EXPECT_EQ(e["code"], "unknown_field");
  e = hello_error(hello({{"kind", "visual"}}, json::array({depth, color})));
  EXPECT_EQ(e["code"], "invalid_hello");

  // Frames: a colour image of the wrong size (told from its header), one that does not decode, a
  // depth frame whose colour never comes, and then a good pair still works.
  testing::WsClient ws(server().port(), StreamPath(id));
  ws.SendText(hello({{"kind", "rgbd_slam"}, {"max_color_diff_s", 0.01}}, json::array({depth, color})));
  ReceiveOp(ws, "welcome");
  const cv::Mat small(120, 160, CV_8UC3, cv::Scalar(10, 20, 30));
  ws.SendBinary(Frame(kColor, 1, 0, 1, ColorPayload(small)));
  json err = ReceiveOp(ws, "error");
  EXPECT_EQ(err["code"], "rgbd_size_mismatch") << err.dump();
  std::string broken = ColorPayload(cv::Mat(240, 320, CV_8UC3, cv::Scalar(1, 2, 3)));
  broken.resize(60);  // signature and header intact, pixels cut off
  ws.SendBinary(Frame(kColor, 2, 0, 1, broken));
  err = ReceiveOp(ws, "error");
  EXPECT_EQ(err["code"], "invalid_frame") << err.dump();
  // A huge PNG header (60000 x 60000) is refused from its header, never decoded.
  std::string bomb = ColorPayload(small);
  const uint32_t big = 60000;
  for (int i = 0; i < 4; ++i) bomb[4 + 16 + i] = bomb[4 + 20 + i] = static_cast<char>((big >> (24 - 8 * i)) & 0xFF);
  ws.SendBinary(Frame(kColor, 3, 0, 1, bomb));
  err = ReceiveOp(ws, "error");
  EXPECT_EQ(err["code"], "rgbd_size_mismatch") << err.dump();
  // Depth at 1 s, then a colour image at 2 s: the depth frame's colour will not come.
  const std::vector<uint16_t> flat(320 * 240, 10000);
  ws.SendBinary(Frame(kDepth, 4, 1'000'000'000, 0, DepthPayload(flat, 320, 240, kDepthScale)));
  ws.SendBinary(Frame(kColor, 5, 2'000'000'000, 1, ColorPayload(cv::Mat(240, 320, CV_8UC3, cv::Scalar(9, 9, 9)))));
  err = ReceiveOp(ws, "error");
  EXPECT_EQ(err["code"], "missing_color") << err.dump();
  EXPECT_EQ(err["seq"], 4) << err.dump();
  // A textureless pair is acknowledged as tracking_lost.
  ws.SendBinary(Frame(kDepth, 6, 2'000'000'000, 0, DepthPayload(flat, 320, 240, kDepthScale)));
  json ack;
  for (;;) {
    ack = ReceiveOp(ws, "ack");
    if (ack.is_null() || ack.value("seq", 0) == 6) break;
  }
  EXPECT_EQ(ack.value("tracking", ""), "tracking_lost") << ack.dump();
  ws.SendText(R"({"op":"bye"})");
  ReceiveOp(ws, "bye");
  EXPECT_EQ(http().Get("/v1/maps/" + std::to_string(id)).status, 200);  // the server is fine
}

}  // namespace
}  // namespace mapfuse::e2e
