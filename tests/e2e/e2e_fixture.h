// Shared fixture of the end-to-end tests: a real mapfused on a free port, a client, and helpers.
#pragma once

#include <gtest/gtest.h>

#include <cstring>
#include <filesystem>
#include <fstream>
#include <memory>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>
#include <vector>

#include "mapfuse/core/change_set.h"
#include "mapfuse/core/occupancy_map.h"
#include "mapfuse/storage/store.h"
#include "testing/data_dir.h"
#include "testing/http_client.h"
#include "testing/server_process.h"

namespace mapfuse::e2e {

using nlohmann::json;

class MapfusedTest : public ::testing::Test {
 public:
  void SetUp() override { Start({}); }

  void Start(std::vector<std::string> args) {
    server_ = std::make_unique<testing::ServerProcess>(std::move(args));
    client_ = std::make_unique<testing::HttpClient>(server_->port());
  }
  void Reconnect() { client_ = std::make_unique<testing::HttpClient>(server_->port()); }

  testing::HttpClient& http() { return *client_; }
  testing::ServerProcess& server() { return *server_; }

  json Json(const testing::HttpResponse& r) {
    json j = json::parse(r.body, nullptr, false);
    EXPECT_FALSE(j.is_discarded()) << "not JSON: " << r.body.substr(0, 200);
    return j;
  }

  /// POSTs JSON, expects `status`, returns the JSON answer.
  json PostJson(const std::string& target, const json& body, int status = 200) {
    auto r = http().Post(target, body.dump());
    EXPECT_EQ(r.status, status) << target << ": " << r.body.substr(0, 300);
    return Json(r);
  }

  int64_t CreateMap(const std::string& name, double resolution) {
    json m = PostJson("/v1/maps", {{"name", name}, {"resolution_m", resolution}}, 201);
    return m.value("id", int64_t{0});
  }

  static std::string MapPath(int64_t id, const std::string& rest = {}) {
    return "/v1/maps/" + std::to_string(id) + rest;
  }

  /// Expects an error answer with `status` and stable `code`.
  void ExpectError(const testing::HttpResponse& r, int status, const std::string& code) {
    EXPECT_EQ(r.status, status) << r.body.substr(0, 300);
    json j = json::parse(r.body, nullptr, false);
    ASSERT_TRUE(j.is_object() && j.contains("error")) << r.body.substr(0, 300);
    EXPECT_EQ(j["error"].value("code", ""), code) << j.dump();
    EXPECT_FALSE(j["error"].value("message", "").empty());
  }

  static std::string Floats(const core::Points3f& points) {
    std::string body(points.size() * 12, '\0');
    for (size_t i = 0; i < points.size(); ++i) std::memcpy(body.data() + 12 * i, points[i].data(), 12);
    return body;
  }

  /// Inserts points over the binary form; returns the version answered.
  uint64_t InsertBinary(int64_t id, const core::Points3f& points, const Eigen::Vector3f& origin) {
    std::ostringstream target;
    target.precision(9);  // floats round-trip exactly
    target << MapPath(id, "/scans") << "?origin=" << origin.x() << "," << origin.y() << "," << origin.z();
    auto r = http().Post(target.str(), Floats(points), "application/octet-stream");
    EXPECT_EQ(r.status, 200) << r.body;
    return Json(r).value("version", uint64_t{0});
  }

  /// The map at `version` (latest if 0 and latest=true) read back through GET octomap.ot.
  core::OccupancyMap Fetch(int64_t id, double resolution, std::optional<uint64_t> version = std::nullopt) {
    std::string target = MapPath(id, "/octomap.ot");
    if (version) target += "?version=" + std::to_string(*version);
    auto r = http().Get(target);
    EXPECT_EQ(r.status, 200) << r.body.substr(0, 200);
    core::OccupancyMap::Options o;
    o.resolution_m = resolution;
    core::OccupancyMap map(o);
    std::istringstream in(r.body);
    map.Apply(map.ChangesToReplaceWith(in, false));
    return map;
  }

  core::ChangeSet FetchDiff(int64_t id, uint64_t from, uint64_t to) {
    auto r = http().Get(MapPath(id, "/diff?from=" + std::to_string(from) + "&to=" + std::to_string(to)));
    EXPECT_EQ(r.status, 200) << r.body.substr(0, 200);
    EXPECT_EQ(r.Header("content-type"), "application/zstd");
    return core::Decode(storage::Store::Decompress(r.body));
  }

  std::unique_ptr<testing::ServerProcess> server_;
  std::unique_ptr<testing::HttpClient> client_;
};

/// The bytes of a file (datasets sent as request bodies).
inline std::string ReadFile(const std::filesystem::path& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), {});
}

/// The unit cube [0, 1]^3 as an ASCII OFF file (12 outward triangles): a small initial guess.
inline std::string UnitCubeOff() {
  return "OFF\n8 12 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n0 0 1\n1 0 1\n1 1 1\n0 1 1\n"
         "3 0 2 1\n3 0 3 2\n3 4 5 6\n3 4 6 7\n3 0 1 5\n3 0 5 4\n3 1 2 6\n3 1 6 5\n3 2 3 7\n3 2 7 6\n3 3 0 4\n3 3 4 7\n";
}

/// A deterministic synthetic scan of a 6 x 5 x 3 m room seen from `origin`.
core::Points3f RoomScan(int seed, const Eigen::Vector3f& origin, int n);

}  // namespace mapfuse::e2e
