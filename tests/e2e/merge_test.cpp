// Initial guesses, merge strategies and map comparison over REST (issue 4), with the simulated room,
// the real box meshes and the real office cloud.
#include <gtest/gtest.h>

#include <cmath>
#include <sstream>
#include <thread>

#include "e2e_fixture.h"
#include "mapfuse/core/mesh.h"
#include "testing/room_sim.h"

namespace mapfuse::e2e {
namespace {

/// An ASCII OFF file of the mesh.
std::string OffFile(const core::TriangleMesh& mesh) {
  std::ostringstream out;
  out.precision(10);
  out << "OFF\n" << mesh.vertices.size() << " " << mesh.triangles.size() << " 0\n";
  for (const auto& v : mesh.vertices) out << v.x() << " " << v.y() << " " << v.z() << "\n";
  for (const auto& t : mesh.triangles) out << "3 " << t[0] << " " << t[1] << " " << t[2] << "\n";
  return out.str();
}

/// A .bt file of the map.
std::string BtFile(const core::OccupancyMap& map) {
  std::ostringstream out;
  map.WriteBinary(out);
  return out.str();
}

std::string Box(const core::Box3d& b) {
  std::ostringstream out;
  out.precision(9);
  out << b.min.x() << "," << b.min.y() << "," << b.min.z() << "," << b.max.x() << "," << b.max.y() << "," << b.max.z();
  return out.str();
}

class MergeTest : public MapfusedTest {
 protected:
  json Upload(int64_t map, const std::string& query, const std::string& body, int status = 201,
              const std::string& type = "application/octet-stream") {
    auto r = http().Post(MapPath(map, "/initial-guess" + query), body, type);
    EXPECT_EQ(r.status, status) << r.body.substr(0, 300);
    return Json(r);
  }
  json Merge(int64_t map, const json& body, int status = 200) {
    auto r = http().Put(MapPath(map, "/merge"), body.dump());
    EXPECT_EQ(r.status, status) << r.body.substr(0, 300);
    return Json(r);
  }
  json Versions(int64_t map) { return Json(http().Get(MapPath(map, "/versions"))); }
  std::string Bytes(int64_t map) { return http().Get(MapPath(map, "/octomap.ot")).body; }
  std::string State(int64_t map, const Eigen::Vector3d& p) {
    json q = PostJson(MapPath(map, "/query/points"), {{"points", {{p.x(), p.y(), p.z()}}}});
    return q["results"][0].value("state", "");
  }
};

constexpr double kRes = 0.1;

// ---- the real box meshes ----

TEST_F(MergeTest, RealBoxMeshesUploadAsClosedRoomsAndRoundTrip) {
  const int64_t map = CreateMap("box room", kRes);
  // The CGAL and PCL cubes are [-1, 1]^3: scaled by 1.25 and moved, a 2.5 m cube room off the grid.
  const char* files[] = {"meshes-box/cube_cgal.off", "meshes-box/cube_quad_cgal.off", "meshes-box/cube_pcl.ply"};
  std::vector<int64_t> ids;
  for (const char* file : files) {
    const auto path = MAPFUSE_REQUIRE_DATA(file);
    json g = Upload(map, "?scale=1.25&translation=1.263,1.277,1.261&name=cube", ReadFile(path));
    EXPECT_EQ(g["kind"], "mesh") << file;
    EXPECT_EQ(g["triangles"], 12) << file;
    EXPECT_EQ(g["closed"], true) << file;
    // 25 x 25 x 25 voxel centres inside [0.013, 2.513] x [0.027, 2.527] x [0.011, 2.511].
    EXPECT_EQ(g["enclosed_voxels"], 25 * 25 * 25) << file;
    EXPECT_NEAR(g["area_m2"].get<double>(), 6 * 2.5 * 2.5, 1e-6) << file;
    EXPECT_EQ(g["sample_spacing_m"], kRes / 2);
    EXPECT_NEAR(g["bounds_m"]["min"][0].get<double>(), 0.013, 1e-9);
    EXPECT_NEAR(g["T_map_model"][3].get<double>(), 1.263, 1e-12);  // row-major, translation in column 3
    ids.push_back(g["id"].get<int64_t>());
  }
  json list = Json(http().Get(MapPath(map, "/initial-guess")));
  ASSERT_EQ(list["initial_guesses"].size(), ids.size());
  EXPECT_EQ(list["initial_guesses"][1]["format"], "off");
  EXPECT_EQ(list["initial_guesses"][2]["format"], "ply");
  const std::string one = MapPath(map, "/initial-guess/" + std::to_string(ids[0]));
  EXPECT_EQ(Json(http().Get(one))["name"], "cube");
  EXPECT_EQ(http().Delete(one).status, 204);
  ExpectError(http().Get(one), 404, "initial_guess_not_found");
  ExpectError(http().Delete(one), 404, "initial_guess_not_found");
  EXPECT_EQ(Json(http().Get(MapPath(map, "/initial-guess")))["initial_guesses"].size(), ids.size() - 1);
  // Uploading a model is not a map change.
  EXPECT_EQ(Versions(map)["versions"].size(), 1u);

  // Stored: it survives a restart.
  server().Restart();
  Reconnect();
  EXPECT_EQ(Json(http().Get(MapPath(map, "/initial-guess")))["initial_guesses"].size(), ids.size() - 1);

  // A hollow box around the room's air: its volume is a free prior, its faces occupied.
  // By default: a closed mesh filling its bounding box is a box around the air.
  EXPECT_NEAR(list["initial_guesses"][1]["enclosed_fill"].get<double>(), 1.0, 1e-9);
  json merged = Merge(map, {{"strategy", "prior"}, {"initial_guess", ids[1]}});
  EXPECT_EQ(merged["version"], 1);
  EXPECT_EQ(merged["source"]["enclosed"], "free");
  EXPECT_EQ(merged["measurements"], 0);
  EXPECT_EQ(State(map, {1.25, 1.25, 1.25}), "free");      // the room's air
  EXPECT_EQ(State(map, {0.05, 1.25, 1.25}), "occupied");  // the x = 0.013 wall
  EXPECT_EQ(State(map, {-0.25, 1.25, 1.25}), "unknown");  // outside
}

// ---- the simulated room through the whole REST path ----

TEST_F(MergeTest, SimulatedRoomPriorMeetsTheTargetOverRest) {
  const testing::RoomSpec room;
  const int64_t map = CreateMap("simulated room", kRes);
  testing::DepthCameraSpec camera;
  camera.width_px = 96;
  camera.height_px = 72;
  const auto frames = testing::RenderDepth(room, testing::RoomTrajectory(room, 36, 18), camera);
  for (const auto& f : frames) InsertBinary(map, f.points_map, f.origin_map);
  const uint64_t streamed_version = Versions(map)["versions"].back()["version"].get<uint64_t>();
  ASSERT_EQ(streamed_version, frames.size());

  // The references: the shell's ground truth (what the IG models) and the whole room's.
  testing::RoomSpec bare = room;
  bare.furniture.clear();
  const int64_t shell = CreateMap("truth: shell", kRes);
  const int64_t truth = CreateMap("truth: room", kRes);
  ASSERT_EQ(http().Post(MapPath(shell, "/octomap"), BtFile(testing::GroundTruth(bare, {.resolution_m = kRes})),
                        "application/octet-stream").status, 200);
  ASSERT_EQ(http().Post(MapPath(truth, "/octomap"), BtFile(testing::GroundTruth(room, {.resolution_m = kRes})),
                        "application/octet-stream").status, 200);
  std::string openings;
  for (const core::Box3d& b : testing::Openings(room)) openings += (openings.empty() ? "" : ";") + Box(b);
  auto compare = [&](int64_t reference) {
    json c = Json(http().Get(MapPath(map, "/compare?reference=" + std::to_string(reference) + "&openings=" + openings +
                                              "&interior=" + Box(testing::Interior(room)))));
    EXPECT_TRUE(c.contains("completeness")) << c.dump();
    return c;
  };
  const json slam_shell = compare(shell);
  const json slam_room = compare(truth);
  EXPECT_LT(slam_shell["completeness"].get<double>(), 0.3);
  EXPECT_GT(slam_room["openings_preserved"].get<double>(), 0.95);
  EXPECT_EQ(slam_room["version"], streamed_version);

  // The IG: the bare room's mesh, 3 cm off, uploaded in millimetres.
  core::TriangleMesh mesh = testing::RoomMesh(room, 0.03);
  for (auto& v : mesh.vertices) v *= 1000.0;
  json ig = Upload(map, "?units=mm&name=room", OffFile(mesh));
  EXPECT_EQ(ig["closed"], true);
  const int64_t ig_id = ig["id"];

  json iterative = Merge(map, {{"strategy", "iterative"}, {"initial_guess", ig_id}, {"sequence", {"ig", "sl"}}});
  EXPECT_EQ(iterative["version"], streamed_version + 1);
  EXPECT_EQ(iterative["measurements"], frames.size());
  const json it_shell = compare(shell);
  const json it_room = compare(truth);
  EXPECT_GT(it_shell["completeness"].get<double>(), 2 * slam_shell["completeness"].get<double>());
  EXPECT_LT(it_shell["completeness"].get<double>(), 0.9);

  json prior = Merge(map, {{"strategy", "prior"}, {"initial_guess", ig_id}});
  EXPECT_EQ(prior["version"], streamed_version + 2);
  EXPECT_EQ(prior["source"]["enclosed"], "occupied");  // a closed mesh is a solid model by default
  EXPECT_GT(prior["ig_enclosed_voxels"].get<uint64_t>(), 5000u);  // inside the walls, beyond their surface voxels
  const json pr_shell = compare(shell);
  const json pr_room = compare(truth);
  EXPECT_GE(pr_shell["completeness"].get<double>(), 0.99);
  EXPECT_GE(pr_room["openings_preserved"].get<double>(), 0.95);
  EXPECT_GE(pr_room["precision"].get<double>(), it_room["precision"].get<double>() - 0.01);
  EXPECT_LT(pr_room["unknown_inside"].get<double>(), 0.01);  // the free prior from the model's centre
  EXPECT_GT(prior["ig_free_voxels"].get<uint64_t>(), 10000u);

  // The versions say how they were made, and the streamed state is still there to compare with.
  json versions = Versions(map)["versions"];
  EXPECT_EQ(versions.back()["source"]["kind"], "merge");
  EXPECT_EQ(versions.back()["source"]["strategy"], "prior");
  EXPECT_EQ(versions.back()["source"]["based_on_version"], streamed_version + 1);
  json past = Json(http().Get(MapPath(map, "/compare?reference=" + std::to_string(shell) + "&version=" +
                                              std::to_string(streamed_version))));
  EXPECT_DOUBLE_EQ(past["completeness"].get<double>(), slam_shell["completeness"].get<double>());

  // Online: new scans after the merge refine it, and a merge is rebuilt from the recorded scans: the
  // same merge after a restart gives the same map.
  const std::string before = Bytes(map);
  server().Restart();
  Reconnect();
  json again = Merge(map, {{"strategy", "prior"}, {"initial_guess", ig_id}});
  EXPECT_EQ(again["changed_leaves"], 0);
  EXPECT_EQ(again["created_version"], false);
  EXPECT_EQ(Bytes(map), before);
}

// ---- the real office cloud ----

TEST_F(MergeTest, RealOfficeCloudAlignsAndMerges) {
  const auto path = MAPFUSE_REQUIRE_DATA("pcl-office/office1.pcd");
  const double res = 0.05;
  const int64_t map = CreateMap("office", res);
  const std::string pcd = ReadFile(path);
  ASSERT_EQ(http().Post(MapPath(map, "/scans?origin=0,0,0"), pcd, "application/x-pcd").status, 200);
  // The same cloud as an IG, placed 4 cm and 2 degrees off.
  json ig = Upload(map, "?translation=0.04,-0.03,0.02&rpy_deg=0,0,2&name=office", pcd, 201, "application/x-pcd");
  EXPECT_EQ(ig["kind"], "cloud");
  EXPECT_EQ(ig["points"], 254456);
  EXPECT_EQ(ig["closed"], false);
  const int64_t ig_id = ig["id"];
  const std::string align = MapPath(map, "/initial-guess/" + std::to_string(ig_id) + "/align");
  json probe = PostJson(align, {{"method", "icp"}});
  EXPECT_EQ(probe["applied"], false);
  EXPECT_TRUE(probe["converged"].get<bool>());
  // The correction undoes the offset: translation back to about zero.
  json aligned = PostJson(align, {{"method", "gicp"}, {"apply", true}});
  EXPECT_EQ(aligned["applied"], true);
  const json T = Json(http().Get(MapPath(map, "/initial-guess/" + std::to_string(ig_id))))["T_map_model"];
  EXPECT_NEAR(T[3].get<double>(), 0.0, 0.02);
  EXPECT_NEAR(T[7].get<double>(), 0.0, 0.02);
  EXPECT_NEAR(T[11].get<double>(), 0.0, 0.02);
  EXPECT_NEAR(std::atan2(T[4].get<double>(), T[0].get<double>()), 0.0, 0.5 * 3.14159265 / 180);
  EXPECT_GT(aligned["inlier_ratio"].get<double>(), 0.9);

  json merged = Merge(map, {{"strategy", "iterative"}, {"initial_guess", ig_id}, {"sequence", {"sl", "ig"}}});
  EXPECT_EQ(merged["version"], 2);
  EXPECT_EQ(merged["measurements"], 1);
  json online = Merge(map, {{"strategy", "online"}, {"initial_guess", ig_id}, {"ig_probability", 0.6}});
  EXPECT_EQ(online["source"]["ig_probability"], 0.6);
  // A cloud encloses nothing: the prior strategy defaults to enclosed none and refuses a volume.
  EXPECT_EQ(Merge(map, {{"strategy", "prior"}, {"initial_guess", ig_id}})["source"]["enclosed"], "none");
  ExpectError(http().Put(MapPath(map, "/merge"),
                         json{{"strategy", "prior"}, {"initial_guess", ig_id}, {"enclosed", "occupied"}}.dump()),
              400, "mesh_not_closed");
}

// ---- online: the IG first, the robots after, or the other way round ----

TEST_F(MergeTest, OnlineMergeFirstAndStreamingAfterEqualsStreamingFirstAndMergingAfter) {
  const testing::RoomSpec room;
  const int64_t live = CreateMap("ig first", kRes);
  const int64_t later = CreateMap("ig later", kRes);
  const std::string mesh = OffFile(testing::RoomMesh(room, 0.03));
  const int64_t live_ig = Upload(live, "", mesh)["id"];
  const int64_t later_ig = Upload(later, "", mesh)["id"];
  // "IG inserted once as the first version": merged into the empty map.
  json first = Merge(live, {{"strategy", "online"}, {"initial_guess", live_ig}});
  EXPECT_EQ(first["version"], 1);
  EXPECT_EQ(first["measurements"], 0);
  EXPECT_EQ(State(live, room.origin_m + Eigen::Vector3d(0.03, 2.0, 1.0)), "occupied");  // the x = 0 wall's face
  const auto frames = testing::RenderDepth(room, testing::RoomTrajectory(room, 8, 4), testing::DepthCameraSpec{});
  for (const auto& f : frames) {
    InsertBinary(live, f.points_map, f.origin_map);   // streamed updates refine the IG
    InsertBinary(later, f.points_map, f.origin_map);
  }
  json merged = Merge(later, {{"strategy", "online"}, {"initial_guess", later_ig}});
  EXPECT_EQ(merged["measurements"], frames.size());
  EXPECT_EQ(Bytes(live), Bytes(later));
  // And re-merging the live map changes nothing: it already is IG + every scan.
  EXPECT_EQ(Merge(live, {{"strategy", "online"}, {"initial_guess", live_ig}})["created_version"], false);
}

// ---- what a review found: requests that could stall or crash the server, or drop data ----

TEST_F(MergeTest, CostlyOrLossyMergesAreRefused) {
  const double res = 0.05;
  const int64_t map = CreateMap("guarded", res);
  const std::string cube = UnitCubeOff();
  core::Points3f wall;
  for (int i = 0; i < 40; ++i) wall.emplace_back(2.0f, 0.05f * i - 1.0f, 0.5f);
  InsertBinary(map, wall, Eigen::Vector3f(0.5f, 0.5f, 0.5f));
  const int64_t ig = Upload(map, "?scale=4", cube)["id"];
  const std::string before = Bytes(map);
  auto merge = [&](const json& body) { return http().Put(MapPath(map, "/merge"), body.dump()); };

  // A far ray origin: refused before any ray is cast (it cost ~29 GB and killed the server).
  ExpectError(merge({{"strategy", "online"}, {"initial_guess", ig}, {"ig_origin", {1600, 1600, 1600}}}), 400,
              "invalid_field");
  // Two small boxes 3 km apart: the rays from their common centre are kilometres long.
  const std::string far_apart =
      "OFF\n16 24 0\n"
      "-110 -110 -1500\n-107 -110 -1500\n-107 -107 -1500\n-110 -107 -1500\n"
      "-110 -110 -1497\n-107 -110 -1497\n-107 -107 -1497\n-110 -107 -1497\n"
      "110 110 1500\n113 110 1500\n113 113 1500\n110 113 1500\n110 110 1503\n113 110 1503\n113 113 1503\n110 113 1503\n"
      "3 0 2 1\n3 0 3 2\n3 4 5 6\n3 4 6 7\n3 0 1 5\n3 0 5 4\n3 1 2 6\n3 1 6 5\n3 2 3 7\n3 2 7 6\n3 3 0 4\n3 3 4 7\n"
      "3 8 10 9\n3 8 11 10\n3 12 13 14\n3 12 14 15\n3 8 9 13\n3 8 13 12\n3 9 10 14\n3 9 14 13\n3 10 11 15\n"
      "3 10 15 14\n3 11 8 12\n3 11 12 15\n";
  const int64_t far_ig = Upload(map, "", far_apart)["id"];
  // Refused by the merge's cost estimate before any work (issue 9; before it, by the ray limit).
  ExpectError(merge({{"strategy", "prior"}, {"initial_guess", far_ig}}), 422, "merge_too_expensive");
  ExpectError(merge({{"strategy", "online"}, {"initial_guess", far_ig}}), 422, "merge_too_expensive");
  EXPECT_EQ(http().Get("/healthz").status, 200);
  EXPECT_EQ(Bytes(map), before);

  // A model enclosing more than the limit is still stored; only a volume prior is refused.
  json big = Upload(map, "?scale=14", cube);
  EXPECT_EQ(big["enclosed_too_large"], true);
  EXPECT_EQ(big["closed"], false);
  ExpectError(merge({{"strategy", "prior"}, {"initial_guess", big["id"]}, {"enclosed", "occupied"}}), 413,
              "initial_guess_too_large");
  // Aligning 1.9 M samples point by point is refused; downsampled it runs.
  ExpectError(http().Post(MapPath(map, "/initial-guess/" + std::to_string(big["id"].get<int64_t>()) + "/align"),
                          json{{"downsample_m", 0}}.dump()),
              413, "too_large");
  // A point that overflows once scaled.
  ExpectError(http().Post(MapPath(map, "/initial-guess?format=xyz&scale=10"), "3e38 3e38 3e38\n0 0 0\n",
                          "application/octet-stream"),
              400, "invalid_cloud");
  // Two parallel faces are not a closed box (z parity alone says they are).
  const std::string floor_and_ceiling =
      "OFF\n8 4 0\n0 0 0\n2 0 0\n2 2 0\n0 2 0\n0 0 2\n2 0 2\n2 2 2\n0 2 2\n3 0 1 2\n3 0 2 3\n3 4 5 6\n3 4 6 7\n";
  json slabs = Upload(map, "?translation=0.013,0.027,0.011", floor_and_ceiling);
  EXPECT_EQ(slabs["closed"], false);
  EXPECT_EQ(Merge(map, {{"strategy", "prior"}, {"initial_guess", slabs["id"]}})["source"]["enclosed"], "none");
  ExpectError(merge({{"strategy", "prior"}, {"initial_guess", slabs["id"]}, {"enclosed", "occupied"}}), 400,
              "mesh_not_closed");

  // Compare against a reference of one huge pruned leaf: refused, not days of point queries.
  core::OccupancyMap::Options o;
  o.resolution_m = res;
  core::OccupancyMap huge(o);
  core::ChangeSet one;
  one.changes.push_back({{core::MortonEncode(0x8000, 0x8000, 0x8000) & ~((uint64_t{1} << 45) - 1), 1}, {}, {true, 2.0f}});
  huge.Apply(one);
  const int64_t reference = CreateMap("huge", res);
  ASSERT_EQ(http().Post(MapPath(reference, "/octomap"), BtFile(huge), "application/octet-stream").status, 200);
  ExpectError(http().Get(MapPath(map, "/compare?reference=" + std::to_string(reference))), 413, "too_large");

  // A merge would drop what is not in the log (an import): refused unless asked.
  const int64_t imported = CreateMap("imported", res);
  ASSERT_EQ(http().Post(MapPath(imported, "/octomap"), Bytes(map), "application/octet-stream").status, 200);
  const int64_t imported_ig = Upload(imported, "?scale=4", cube)["id"];
  const std::string imported_before = Bytes(imported);
  ExpectError(http().Put(MapPath(imported, "/merge"), json{{"strategy", "online"}, {"initial_guess", imported_ig}}.dump()),
              409, "unlogged_changes");
  EXPECT_EQ(Bytes(imported), imported_before);
  json dropped = Merge(imported, {{"strategy", "online"}, {"initial_guess", imported_ig}, {"discard_unlogged", true}});
  EXPECT_EQ(dropped["source"]["discarded_unlogged_versions"], 1);
  // After that merge the import is accounted for: the next merge needs no flag.
  EXPECT_EQ(Merge(imported, {{"strategy", "online"}, {"initial_guess", imported_ig}})["created_version"], false);
}

// ---- merges while scans arrive ----

TEST_F(MergeTest, MergesRacingWithScansLoseAndRepeatNothing) {
  const testing::RoomSpec room;
  const auto frames = testing::RenderDepth(room, testing::RoomTrajectory(room, 16, 8), testing::DepthCameraSpec{});
  const std::string mesh = OffFile(testing::RoomMesh(room, 0.03));
  const int64_t raced = CreateMap("raced", kRes);
  const int64_t quiet = CreateMap("quiet", kRes);
  const int64_t raced_ig = Upload(raced, "", mesh)["id"];
  const int64_t quiet_ig = Upload(quiet, "", mesh)["id"];
  std::thread scans([&] {
    testing::HttpClient client(server().port());
    for (const auto& f : frames) {
      std::ostringstream target;
      target.precision(9);
      target << MapPath(raced, "/scans") << "?origin=" << f.origin_map.x() << "," << f.origin_map.y() << ","
             << f.origin_map.z();
      EXPECT_EQ(client.Post(target.str(), Floats(f.points_map), "application/octet-stream").status, 200);
    }
  });
  int merges = 0;
  std::vector<json> answers;
  {
    testing::HttpClient client(server().port());
    for (int i = 0; i < 6; ++i) {
      const json body = {{"strategy", i % 2 ? "online" : "prior"}, {"initial_guess", raced_ig}};
      const auto r = client.Put(MapPath(raced, "/merge"), body.dump());
      EXPECT_EQ(r.status, 200) << r.body;
      if (r.status == 200) answers.push_back(json::parse(r.body));
      ++merges;
    }
  }
  scans.join();
  // Each racing merge is exactly a merge built from scratch over the frames it counted, whether it
  // was built from the log read before the commit, caught up inside it by replaying the frames that
  // landed meanwhile (caught_up_measurements), or rebuilt there.
  size_t caught_up = 0;
  for (size_t i = 0; i < answers.size(); ++i) {
    const size_t m = answers[i]["measurements"].get<size_t>();
    caught_up += answers[i]["source"].value("caught_up_measurements", size_t{0});
    const int64_t reference = CreateMap("reference" + std::to_string(i), kRes);
    const int64_t reference_ig = Upload(reference, "", mesh)["id"];
    for (size_t k = 0; k < m; ++k) InsertBinary(reference, frames[k].points_map, frames[k].origin_map);
    Merge(reference, {{"strategy", i % 2 ? "online" : "prior"}, {"initial_guess", reference_ig}});
    const std::string at = "/octomap.ot?version=" + std::to_string(answers[i]["version"].get<uint64_t>());
    EXPECT_EQ(http().Get(MapPath(raced, at)).body, Bytes(reference)) << "merge " << i << " over " << m << " frames";
  }
  std::printf("racing merges: %zu frames caught up inside the commit\n", caught_up);
  for (const auto& f : frames) InsertBinary(quiet, f.points_map, f.origin_map);
  // Rebuilt from the log, the raced map is the quiet one: every scan logged once, in fusion order.
  EXPECT_EQ(Merge(raced, {{"strategy", "online"}, {"initial_guess", raced_ig}})["measurements"], frames.size());
  EXPECT_EQ(Merge(quiet, {{"strategy", "online"}, {"initial_guess", quiet_ig}})["measurements"], frames.size());
  EXPECT_EQ(Bytes(raced), Bytes(quiet));
  EXPECT_EQ(merges, 6);
}

// ---- bad input ----

TEST_F(MergeTest, BadModelsAndMergesAreRefusedAndChangeNothing) {
  const int64_t map = CreateMap("guarded", kRes);
  const int64_t other = CreateMap("other", kRes);
  core::Points3f wall;
  for (int i = 0; i < 20; ++i) wall.emplace_back(1.05f, 0.1f * i - 1.0f, 0.5f);
  InsertBinary(map, wall, Eigen::Vector3f(0.05f, 0.05f, 0.05f));
  const std::string cube = UnitCubeOff();
  const int64_t ig = Upload(map, "", cube)["id"];
  const int64_t others_ig = Upload(other, "", cube)["id"];
  const std::string before = Bytes(map);
  const json versions_before = Versions(map);

  auto upload = [&](const std::string& query, const std::string& body) {
    return http().Post(MapPath(map, "/initial-guess" + query), body, "application/octet-stream");
  };
  ExpectError(upload("", ""), 400, "invalid_mesh");                                  // empty
  ExpectError(upload("?format=stl", "solid x\nfacet normal 0 0 1\nouter loop\n"), 400, "invalid_mesh");  // truncated
  ExpectError(upload("?format=off", "OFF\n3 1 0\n0 0 0\n1 1 1\n2 2 2\n3 0 1 2\n"), 400, "invalid_mesh");  // degenerate
  ExpectError(upload("?format=off", "OFF\n3 1 0\n0 0 0\n1 0 0\nnan 1 0\n3 0 1 2\n"), 400, "invalid_mesh");  // NaN
  ExpectError(upload("", "\x01\x02garbage"), 400, "unknown_format");
  ExpectError(upload("?format=dxf", cube), 400, "unknown_format");
  ExpectError(upload("?scale=100", cube), 413, "initial_guess_too_large");  // 100 m cube at 0.1 m: too many samples
  ExpectError(upload("?scale=1e6", cube), 400, "out_of_bounds");            // beyond the representable volume
  ExpectError(upload("?units=furlong", cube), 400, "invalid_parameter");
  ExpectError(upload("?T_map_model=2,0,0,0,0,2,0,0,0,0,2,0,0,0,0,1", cube), 400, "invalid_transform");  // scale in T
  ExpectError(upload("?format=xyz", "1 2 3\n4 five 6\n"), 400, "invalid_cloud");
  ExpectError(upload("?colour=red", cube), 400, "invalid_parameter");

  auto merge = [&](const json& body) { return http().Put(MapPath(map, "/merge"), body.dump()); };
  ExpectError(merge({{"strategy", "iterative"}, {"initial_guess", ig}, {"sequence", {"ig", "slam"}}}), 400,
              "invalid_sequence");
  ExpectError(merge({{"strategy", "iterative"}, {"initial_guess", ig}, {"sequence", json::array()}}), 400,
              "invalid_sequence");
  ExpectError(merge({{"strategy", "iterative"}, {"initial_guess", ig}, {"sequence", {1, 2}}}), 400, "invalid_sequence");
  ExpectError(merge({{"strategy", "magic"}, {"initial_guess", ig}}), 400, "invalid_strategy");
  ExpectError(merge({{"strategy", "prior"}, {"initial_guess", others_ig}}), 404, "initial_guess_not_found");
  ExpectError(merge({{"strategy", "prior"}, {"initial_guess", 999999}}), 404, "initial_guess_not_found");
  ExpectError(merge({{"strategy", "prior"}, {"initial_guess", ig}, {"prior_probability", 1.5}}), 400, "invalid_merge");
  ExpectError(merge({{"strategy", "prior"}, {"initial_guess", ig}, {"prior_probability", "high"}}), 400,
              "invalid_field");
  ExpectError(merge({{"strategy", "online"}, {"initial_guess", ig}, {"ig_probability", NAN}}), 400, "invalid_field");  // NaN is sent as null
  ExpectError(merge({{"strategy", "online"}, {"initial_guess", ig}, {"confidence", 0.9}}), 400, "unknown_field");
  ExpectError(merge({{"strategy", "online"}, {"initial_guess", ig}, {"sequence", {"ig"}}}), 400, "invalid_sequence");
  ExpectError(http().Put(MapPath(map, "/merge"), "{not json"), 400, "invalid_json");
  ExpectError(http().Get(MapPath(map, "/initial-guess/" + std::to_string(others_ig))), 404, "initial_guess_not_found");
  ExpectError(http().Get(MapPath(map, "/initial-guess/abc")), 404, "initial_guess_not_found");
  ExpectError(http().Delete(MapPath(map, "/initial-guess/" + std::to_string(others_ig))), 404,
              "initial_guess_not_found");
  ExpectError(http().Put(MapPath(999999, "/merge"), json{{"strategy", "prior"}, {"initial_guess", ig}}.dump()), 404,
              "map_not_found");
  // A map without recorded scans has no SLAM cloud to merge.
  ExpectError(http().Put(MapPath(other, "/merge"),
                         json{{"strategy", "iterative"}, {"initial_guess", others_ig}, {"sequence", {"sl"}}}.dump()),
              409, "no_measurements");
  ExpectError(http().Post(MapPath(other, "/initial-guess/" + std::to_string(others_ig) + "/align"), "{}"), 409,
              "no_measurements");
  // Compare: references that do not exist or do not fit.
  ExpectError(http().Get(MapPath(map, "/compare")), 400, "invalid_parameter");
  ExpectError(http().Get(MapPath(map, "/compare?reference=999999")), 404, "map_not_found");
  const int64_t coarse = CreateMap("coarse", 0.2);
  ExpectError(http().Get(MapPath(map, "/compare?reference=" + std::to_string(coarse))), 400, "resolution_mismatch");
  ExpectError(http().Get(MapPath(map, "/compare?reference=" + std::to_string(other) + "&openings=1,2,3")), 400,
              "invalid_parameter");

  EXPECT_EQ(Bytes(map), before);
  EXPECT_EQ(Versions(map), versions_before);
  EXPECT_EQ(Json(http().Get(MapPath(map, "/initial-guess")))["initial_guesses"].size(), 1u);
}

}  // namespace
}  // namespace mapfuse::e2e
