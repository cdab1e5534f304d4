// Maps over HTTP: create, list, get, rename, delete; info and health; errors with stable codes.
#include <random>

#include "e2e_fixture.h"

namespace mapfuse::e2e {

core::Points3f RoomScan(int seed, const Eigen::Vector3f& origin, int n) {
  std::mt19937 rng(static_cast<unsigned>(seed));
  std::uniform_real_distribution<float> u(-1.0f, 1.0f);
  core::Points3f points;
  const Eigen::Vector3f half(3.0f, 2.5f, 1.5f);
  for (int i = 0; i < n; ++i) {
    Eigen::Vector3f d(u(rng), u(rng), 0.5f * u(rng));
    d.normalize();
    float t = 1e9f;
    for (int a = 0; a < 3; ++a)
      if (std::abs(d[a]) > 1e-6f) t = std::min(t, (half[a] - std::copysign(origin[a], d[a])) / std::abs(d[a]));
    if (i % 9 == 0) t *= 0.5f;  // furniture
    points.push_back(origin + d * t);
  }
  return points;
}

namespace {

TEST_F(MapfusedTest, HealthAndInfo) {
  auto health = http().Get("/healthz");
  EXPECT_EQ(health.status, 200);
  EXPECT_EQ(Json(health)["status"], "ok");
  json info = Json(http().Get("/v1/info"));
  EXPECT_EQ(info["api_version"], "v1");
  EXPECT_GT(info["limits"]["max_body_bytes"].get<uint64_t>(), 0u);
}

TEST_F(MapfusedTest, CreateGetListRenameDelete) {
  json created = PostJson("/v1/maps",
                          {{"name", "lab"}, {"resolution_m", 0.05}, {"sensor_model", {{"prob_hit", 0.8}}}}, 201);
  const int64_t id = created["id"].get<int64_t>();
  EXPECT_EQ(created["name"], "lab");
  EXPECT_DOUBLE_EQ(created["resolution_m"].get<double>(), 0.05);
  EXPECT_DOUBLE_EQ(created["sensor_model"]["prob_hit"].get<double>(), 0.8);
  EXPECT_DOUBLE_EQ(created["sensor_model"]["prob_miss"].get<double>(), 0.4);  // OctoMap's default
  EXPECT_DOUBLE_EQ(created["sensor_model"]["clamp_min"].get<double>(), 0.1192);
  EXPECT_DOUBLE_EQ(created["sensor_model"]["clamp_max"].get<double>(), 0.971);
  EXPECT_DOUBLE_EQ(created["sensor_model"]["occupancy_threshold"].get<double>(), 0.5);
  EXPECT_EQ(created["version"], 0);

  EXPECT_EQ(Json(http().Get(MapPath(id)))["name"], "lab");
  const int64_t other = CreateMap("hall", 0.1);
  json list = Json(http().Get("/v1/maps"));
  ASSERT_EQ(list["maps"].size(), 2u);
  EXPECT_EQ(list["maps"][1]["id"], other);

  auto renamed = http().Patch(MapPath(id), R"({"name":"lab-2"})");
  EXPECT_EQ(renamed.status, 200);
  EXPECT_EQ(Json(http().Get(MapPath(id)))["name"], "lab-2");

  EXPECT_EQ(http().Delete(MapPath(id)).status, 204);
  ExpectError(http().Get(MapPath(id)), 404, "map_not_found");
  EXPECT_EQ(Json(http().Get("/v1/maps"))["maps"].size(), 1u);
}

TEST_F(MapfusedTest, MapsSurviveRestart) {
  const int64_t id = CreateMap("kept", 0.1);
  EXPECT_EQ(server().Terminate(), 0);
  server().Restart();
  Reconnect();
  json m = Json(http().Get(MapPath(id)));
  EXPECT_EQ(m["name"], "kept");
  EXPECT_DOUBLE_EQ(m["resolution_m"].get<double>(), 0.1);
}

// ---- malformed input ----

TEST_F(MapfusedTest, CreateRejectsBadInput) {
  ExpectError(http().Post("/v1/maps", "{not json"), 400, "invalid_json");
  ExpectError(http().Post("/v1/maps", "[1,2]"), 400, "invalid_json");
  ExpectError(http().Post("/v1/maps", R"({"name":"a"})"), 400, "invalid_resolution");
  ExpectError(http().Post("/v1/maps", R"({"name":"a","resolution_m":0})"), 400, "invalid_resolution");
  ExpectError(http().Post("/v1/maps", R"({"name":"a","resolution_m":"0.1"})"), 400, "invalid_field");
  ExpectError(http().Post("/v1/maps", R"({"name":"a","resolution_m":1e400})"), 400, "invalid_json");
  ExpectError(http().Post("/v1/maps", R"({"name":"","resolution_m":0.1})"), 400, "invalid_name");
  ExpectError(http().Post("/v1/maps", R"({"name":7,"resolution_m":0.1})"), 400, "invalid_name");
  ExpectError(http().Post("/v1/maps", R"({"name":"a","resolution_m":0.1,"colour":1})"), 400, "unknown_field");
  ExpectError(http().Post("/v1/maps", R"({"name":"a","resolution_m":0.1,"sensor_model":{"prob_hit":0.2}})"), 400,
              "invalid_sensor_model");
  ExpectError(http().Post("/v1/maps", R"({"name":"a","resolution_m":0.1,"sensor_model":{"clamp_min":0.9}})"), 400,
              "invalid_sensor_model");
  ExpectError(http().Post("/v1/maps", R"({"name":"a","resolution_m":0.1,"sensor_model":{"hit":0.9}})"), 400,
              "unknown_field");
  ExpectError(http().Post("/v1/maps", "name=a", "application/x-www-form-urlencoded"), 415, "unsupported_media_type");
  EXPECT_EQ(Json(http().Get("/v1/maps"))["maps"].size(), 0u);  // nothing was created
}

TEST_F(MapfusedTest, UnknownIdsRoutesAndMethods) {
  ExpectError(http().Get("/v1/maps/999"), 404, "map_not_found");
  ExpectError(http().Get("/v1/maps/abc"), 404, "map_not_found");
  ExpectError(http().Get("/v1/maps/-1/versions"), 404, "map_not_found");
  ExpectError(http().Post("/v1/maps/999/scans", R"({"origin":[0,0,0],"points":[]})"), 404, "map_not_found");
  ExpectError(http().Delete("/v1/maps/999"), 404, "map_not_found");
  ExpectError(http().Get("/v1/nothing"), 404, "route_not_found");
  auto r = http().Request("PUT", "/v1/maps", "{}", "application/json");
  ExpectError(r, 405, "method_not_allowed");
  EXPECT_NE(r.Header("allow").find("POST"), std::string::npos);
  const int64_t id = CreateMap("m", 0.1);
  ExpectError(http().Get(MapPath(id, "/octomap.bt?version=5")), 404, "version_not_found");
  ExpectError(http().Get(MapPath(id, "/octomap.bt?version=x")), 400, "invalid_parameter");
  ExpectError(http().Patch(MapPath(id), R"({"name":""})"), 400, "invalid_name");
}

TEST_F(MapfusedTest, OversizedBodyIsRejectedWith413) {
  Start({"--max-body-bytes", "100000"});
  const int64_t id = CreateMap("small", 0.1);
  const std::string big(200000, 'x');
  auto r = http().Post(MapPath(id, "/scans?origin=0,0,0"), big, "application/octet-stream");
  ExpectError(r, 413, "payload_too_large");
  Reconnect();
  EXPECT_EQ(Json(http().Get(MapPath(id)))["version"], 0);
}

}  // namespace
}  // namespace mapfuse::e2e
