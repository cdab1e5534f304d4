// Regressions of what the libFuzzer targets found in the decoders (tests/fuzz, docs/fuzzing.md),
// against a real mapfused: each input that broke an invariant, as a client would send it.
#include <cmath>

#include "stream_fixture.h"

namespace mapfuse::e2e {
namespace {

constexpr double kResolution = 0.1;

// stream_frame_fuzz: a depth_scale of 2.5e-42 (a denormal float, so "> 0") made every depth
// infinite, and the pixel on the principal point NaN (0 x inf); the NaN passed the bounds check.
TEST_F(MapfusedTest, FuzzRegressionDepthFrameWithTinyScaleIsRefused) {
  constexpr float kDenormalScale = 2.5111268e-42f;
  core::CameraIntrinsics k;
  k.width = 8;
  k.height = 6;
  k.fx = k.fy = 10.0;
  k.cx = 3.0;  // pixel (3, 2) sits on the principal point
  k.cy = 2.0;
  const int64_t id = CreateMap("tiny-scale", kResolution);
  testing::WsClient ws(server().port(), "/v1/maps/" + std::to_string(id) + "/stream");
  const json hello = {{"op", "hello"},
                      {"protocol", 1},
                      {"robot", "r"},
                      {"sensors",
                       {{{"id", 0},
                         {"type", "depth"},
                         {"intrinsics",
                          {{"fx", k.fx},
                           {"fy", k.fy},
                           {"cx", k.cx},
                           {"cy", k.cy},
                           {"width", k.width},
                           {"height", k.height}}}}}},
                      {"commit", {{"every_frames", 1}}}};
  ws.SendText(hello.dump());
  ReceiveOp(ws, "welcome");
  const core::Pose3 I = core::Pose3::Identity();
  const std::vector<uint16_t> depth(k.width * k.height, 5000);
  ws.SendBinary(Frame(kDepth, 1, 0, 0, DepthPayload(depth, 8, 6, kDenormalScale), &I));
  const json error = ReceiveOp(ws, "error");
  EXPECT_EQ(error.value("code", ""), "invalid_frame") << error.dump();
  EXPECT_EQ(error.value("seq", 0), 1) << error.dump();
  // The same frame with a usable scale is fused: the session is still there.
  ws.SendBinary(Frame(kDepth, 2, 0, 0, DepthPayload(depth, 8, 6, 5000.0f), &I));
  const json ack = ReceiveOp(ws, "ack");
  EXPECT_EQ(ack.value("seq", 0), 2) << ack.dump();
  EXPECT_EQ(Json(http().Get(MapPath(id)))["version"], 1);
}

// cloud_fuzz: a PCD or PLY file announcing no points reached PCL, whose conversion indexes element
// 0 of the empty cloud (caught by _GLIBCXX_ASSERTIONS; undefined behaviour in the release build).
// An empty file is an empty scan: accepted, nothing changes.
TEST_F(MapfusedTest, FuzzRegressionCloudFilesWithoutPointsAreEmptyScans) {
  const int64_t id = CreateMap("empty-clouds", kResolution);
  const std::string pcd =
      "VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 0\nHEIGHT 0\nPOINTS 0\nDATA "
      "binary\n";
  const std::string pcd_compressed =
      "VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 0\nHEIGHT 1\nPOINTS 0\n"
      "DATA binary_compressed\n" +
      std::string(8, '\0');
  const std::string ply =
      "ply\nformat binary_little_endian 1.0\nelement vertex 0\nproperty float x\nproperty float y\nproperty "
      "float z\n"
      "element face 0\nproperty list uchar int vertex_indices\nend_header\n";
  for (const auto& [body, type] :
       {std::pair{pcd, "application/x-pcd"}, std::pair{pcd_compressed, "application/x-pcd"},
        std::pair{ply, "application/x-ply"}}) {
    SCOPED_TRACE(body);
    const auto r = http().Post(MapPath(id, "/scans?origin=0,0,0"), body, type);
    ASSERT_EQ(r.status, 200) << r.body;
    const json answer = Json(r);
    EXPECT_EQ(answer.value("points", -1), 0);
    EXPECT_EQ(answer.value("version", -1), 0);
  }
  EXPECT_EQ(Json(http().Get(MapPath(id)))["version"], 0);
}

// cloud_fuzz: an ASCII PCD whose lines hold fewer values than COUNT announces passed our header
// check; PCL skipped every line and its typed conversion indexed element 0 of the empty cloud. The
// points are now taken from PCL's untyped cloud with every offset checked, and a body that holds
// fewer points than its header is refused.
TEST_F(MapfusedTest, FuzzRegressionPcdBodyThatDoesNotMatchCountIsRefused) {
  const int64_t id = CreateMap("pcd-count", kResolution);
  const std::string header =
      "VERSION .7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 2 1 1 1\nWIDTH 2\n"
      "HEIGHT 1\nPOINTS 2\nDATA ascii\n";
  const auto bad = http().Post(MapPath(id, "/scans?origin=0,0,0"), header + "0 1 2 0\n0.5 0.75 2 1\n",
                               "application/x-pcd");
  EXPECT_EQ(bad.status, 400) << bad.body;
  EXPECT_EQ(Json(bad)["error"].value("code", ""), "invalid_cloud") << bad.body;
  // The same header with lines of five values is a cloud of two points (x is the first of its two).
  const auto good = http().Post(MapPath(id, "/scans?origin=0,0,0"),
                                header + "0.5 9 0.25 0.75 1\n-0.5 9 0.25 0.75 1\n", "application/x-pcd");
  ASSERT_EQ(good.status, 200) << good.body;
  EXPECT_EQ(Json(good).value("points", -1), 2) << good.body;
  const json hit = PostJson(MapPath(id, "/query/points"), {{"points", {{0.55, 0.25, 0.75}, {-0.45, 0.25, 0.75}}}});
  EXPECT_EQ(hit["results"][0].value("state", ""), "occupied") << hit.dump();
  EXPECT_EQ(hit["results"][1].value("state", ""), "occupied") << hit.dump();
  EXPECT_EQ(Json(http().Get(MapPath(id)))["version"], 1);
}

// cloud_fuzz: an empty obj_info line made PCL's PLY reader abort the process (an assert inside
// libpcl_io). PLY clouds are read by core's PLY reader now (the one meshes use).
TEST_F(MapfusedTest, FuzzRegressionPlyWithEmptyObjInfoIsReadNotAborted) {
  const int64_t id = CreateMap("ply-obj-info", kResolution);
  const std::string ply =
      "ply\nformat ascii 1.0\nobj_info\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\n"
      "end_header\n0.55 0.25 0.75\nnan nan nan\n";
  const auto r = http().Post(MapPath(id, "/scans?origin=0,0,0"), ply, "application/x-ply");
  ASSERT_EQ(r.status, 200) << r.body;
  EXPECT_EQ(Json(r).value("points", -1), 1);
  EXPECT_EQ(Json(r).value("skipped_points", -1), 1);
  const json hit = PostJson(MapPath(id, "/query/points"), {{"points", {{0.55, 0.25, 0.75}}}});
  EXPECT_EQ(hit["results"][0].value("state", ""), "occupied") << hit.dump();
  // A PLY whose vertex count overstates its body is refused, and the map is unchanged.
  const auto bad = http().Post(MapPath(id, "/scans?origin=0,0,0"),
                               "ply\nformat binary_little_endian 1.0\nelement vertex 1000\nproperty float x\n"
                               "property float y\nproperty float z\nend_header\n" + std::string(24, '\0'),
                               "application/x-ply");
  EXPECT_EQ(bad.status, 400) << bad.body;
  EXPECT_EQ(Json(bad)["error"].value("code", ""), "invalid_cloud") << bad.body;
  EXPECT_EQ(Json(http().Get(MapPath(id)))["version"], 1);
}

// hello_fuzz (UBSan): a statistical_outlier.mean_k of 1e300 was cast to int before its range check.
TEST_F(MapfusedTest, FuzzRegressionHelloWithHugeMeanKIsRefused) {
  const int64_t id = CreateMap("huge-mean-k", kResolution);
  testing::WsClient ws(server().port(), "/v1/maps/" + std::to_string(id) + "/stream");
  ws.SendText(
      R"({"op":"hello","sensors":[{"id":0,"type":"cloud"}],"filters":{"statistical_outlier":{"mean_k":1e300}}})");
  const json error = ReceiveOp(ws, "error");
  EXPECT_EQ(error.value("code", ""), "invalid_hello") << error.dump();
  while (ws.Receive()) {
  }
  EXPECT_EQ(ws.close_code(), 1008);
}

// api_fuzz (ASan): aligning an initial guess by GICP (the default) to a map of fewer than 20
// measured voxels: PCL logged "fewer points than k_correspondences_" and then read the
// covariances it had not computed, past the end of their vector.
TEST_F(MapfusedTest, FuzzRegressionGicpAlignWithFewerThan20PointsIsRefused) {
  const int64_t id = CreateMap("few-points", kResolution);
  json points = json::array();
  for (int i = 0; i < 15; ++i) points.push_back({2.0, -0.75 + 0.1 * i, 0.5});
  PostJson(MapPath(id, "/scans"), {{"origin", {0, 0, 0.5}}, {"points", points}});
  const std::string cube =
      "OFF\n8 12 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n0 0 1\n1 0 1\n1 1 1\n0 1 1\n"
      "3 0 2 1\n3 0 3 2\n3 4 5 6\n3 4 6 7\n3 0 1 5\n3 0 5 4\n3 2 3 7\n3 2 7 6\n3 1 2 6\n3 1 6 5\n3 0 4 7\n3 "
      "0 7 3\n";
  const auto upload = http().Post(MapPath(id, "/initial-guess?format=off&translation=1.5,-0.5,0"), cube,
                                  "application/octet-stream");
  ASSERT_EQ(upload.status, 201) << upload.body;
  const int64_t ig = Json(upload).value("id", int64_t{0});
  const std::string align = MapPath(id, "/initial-guess/" + std::to_string(ig) + "/align");
  ExpectError(http().Post(align, "{}"), 400, "alignment_failed");
  // ICP has no such minimum beyond the 10 points every alignment needs.
  EXPECT_EQ(http().Post(align, R"({"method":"icp"})").status, 200);
  EXPECT_EQ(http().Get("/v1/info").status, 200);  // still serving
}

}  // namespace
}  // namespace mapfuse::e2e
