// Chaos (issue 9): kill -9 at seeded random moments under mixed load — REST writers, four streaming
// robots, merges and .bt imports at once — for a bounded number of rounds. After every kill the
// server must start again on the same database, every version it acknowledged must be there, and
// every map must serve its history.
#include <gtest/gtest.h>

#include <atomic>
#include <chrono>
#include <map>
#include <mutex>
#include <random>
#include <set>
#include <sstream>
#include <thread>
#include <vector>

#include "e2e_fixture.h"
#include "stream_fixture.h"

namespace mapfuse::e2e {
namespace {

constexpr int kRounds = 4;
constexpr int kRobots = 4;
constexpr uint32_t kSeed = 20261217;
constexpr double kResolution = 0.1;
constexpr char kCubeOff[] = "OFF\n8 6 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n0 0 1\n1 0 1\n1 1 1\n0 1 1\n"
                            "4 0 3 2 1\n4 4 5 6 7\n4 0 1 5 4\n4 2 3 7 6\n4 1 2 6 5\n4 0 4 7 3\n";

/// A scan of a wall at x = 2 m seen from the origin, shifted by `i` so each one changes the map.
core::Points3f WallScan(int i, int n = 400) {
  core::Points3f points;
  std::mt19937 rng(static_cast<uint32_t>(i));
  std::uniform_real_distribution<float> u(-1.5f, 1.5f);
  for (int k = 0; k < n; ++k) points.emplace_back(2.0f + 0.1f * static_cast<float>(i % 7), u(rng), u(rng) + 1.0f);
  return points;
}

/// The highest version acknowledged per map, from every thread.
class Acks {
 public:
  void Record(int64_t map, uint64_t version) {
    std::lock_guard lock(mutex_);
    uint64_t& v = max_[map];
    v = std::max(v, version);
    all_[map].push_back(version);
  }
  std::map<int64_t, uint64_t> Max() {
    std::lock_guard lock(mutex_);
    return max_;
  }
  std::map<int64_t, std::vector<uint64_t>> All() {
    std::lock_guard lock(mutex_);
    return all_;
  }
  size_t Count() {
    std::lock_guard lock(mutex_);
    size_t n = 0;
    for (const auto& [map, list] : all_) n += list.size();
    return n;
  }

 private:
  std::mutex mutex_;
  std::map<int64_t, uint64_t> max_;
  std::map<int64_t, std::vector<uint64_t>> all_;
};

class ChaosTest : public MapfusedTest {
 protected:
  void RestWriter(int64_t map, int seed, Acks& acks, const std::atomic<bool>& stop) {
    testing::HttpClient client(server().port(), 10);
    for (int i = 0; !stop; ++i) {
      try {
        auto r = client.Post(MapPath(map, "/scans?origin=0,0,1"), Floats(WallScan(seed * 1000 + i)), "application/octet-stream");
        if (r.status != 200) return;
        acks.Record(map, json::parse(r.body)["version"].get<uint64_t>());
      } catch (const std::exception&) {
        return;  // killed under us
      }
    }
  }

  void Robot(int64_t map, int robot, Acks& acks, const std::atomic<bool>& stop) {
    try {
      testing::WsClient ws(server().port(), MapPath(map, "/stream"), "mapfuse.v1", 10);
      ws.SendText(json{{"op", "hello"},
                       {"protocol", 1},
                       {"robot", "chaos-" + std::to_string(robot)},
                       {"pose_source", "client"},
                       {"sensors", {{{"id", 0}, {"type", "cloud"}, {"T_base_sensor", {0, 0, 0, 0, 0, 0, 1}}}}},
                       {"commit", {{"every_frames", 2}}}}
                      .dump());
      if (ReceiveOp(ws, "welcome").value("op", "") != "welcome") return;
      const core::Pose3 pose = core::Pose3::Identity();
      uint64_t seq = 0;
      while (!stop) {
        for (int k = 0; k < 2; ++k) {
          ++seq;
          ws.SendBinary(Frame(kCloud, seq, static_cast<int64_t>(seq) * 1000000, 0,
                              CloudPayload(WallScan(robot * 100000 + static_cast<int>(seq), 200)), &pose));
        }
        for (int k = 0; k < 2; ++k) {
          auto m = ws.Receive();
          if (!m) return;
          json j = json::parse(m->data, nullptr, false);
          if (j.value("op", "") == "ack") acks.Record(map, j.value("version", uint64_t{0}));
        }
      }
    } catch (const std::exception&) {
      // the server was killed: the connection dropped or timed out
    }
  }

  void Merger(int64_t map, int64_t guess, Acks& acks, const std::atomic<bool>& stop) {
    testing::HttpClient client(server().port(), 20);
    const std::string body = json{{"strategy", "prior"}, {"initial_guess", guess}}.dump();
    while (!stop) {
      try {
        auto r = client.Put(MapPath(map, "/merge"), body);
        if (r.status != 200) return;
        acks.Record(map, json::parse(r.body)["version"].get<uint64_t>());
      } catch (const std::exception&) {
        return;
      }
    }
  }

  void Importer(int64_t map, const std::string& bt, Acks& acks, const std::atomic<bool>& stop) {
    testing::HttpClient client(server().port(), 20);
    while (!stop) {
      try {
        auto r = client.Post(MapPath(map, "/octomap"), bt, "application/octet-stream");
        if (r.status != 200) return;
        acks.Record(map, json::parse(r.body)["version"].get<uint64_t>());
        // Import the other content next, so each import changes the map.
        auto empty = client.Post(MapPath(map, "/octomap"), empty_bt_, "application/octet-stream");
        if (empty.status != 200) return;
        acks.Record(map, json::parse(empty.body)["version"].get<uint64_t>());
      } catch (const std::exception&) {
        return;
      }
    }
  }

  std::string empty_bt_;
};

TEST_F(ChaosTest, KillNineUnderMixedLoadLosesNoAcknowledgedVersion) {
  const int64_t writes = CreateMap("chaos-rest", kResolution);
  const int64_t streams = CreateMap("chaos-streams", kResolution);
  const int64_t merges = CreateMap("chaos-merge", kResolution);
  const int64_t imports = CreateMap("chaos-import", kResolution);
  const int64_t empty = CreateMap("chaos-empty", kResolution);
  InsertBinary(merges, WallScan(1), Eigen::Vector3f(0, 0, 1));
  InsertBinary(imports, WallScan(2), Eigen::Vector3f(0, 0, 1));
  auto ig = http().Post(MapPath(merges, "/initial-guess?format=off&name=cube&translation=1.5,-0.5,0.5"), kCubeOff,
                        "application/octet-stream");
  ASSERT_EQ(ig.status, 201) << ig.body;
  const int64_t guess = Json(ig).value("id", int64_t{0});
  const std::string bt = http().Get(MapPath(imports, "/octomap.bt")).body;
  empty_bt_ = http().Get(MapPath(empty, "/octomap.bt")).body;

  std::mt19937 rng(kSeed);
  std::uniform_int_distribution<int> delay_ms(150, 900);
  Acks acks;
  for (int round = 0; round < kRounds; ++round) {
    SCOPED_TRACE("round " + std::to_string(round));
    std::atomic<bool> stop{false};
    std::vector<std::thread> threads;
    threads.emplace_back([&, round] { RestWriter(writes, 2 * round, acks, stop); });
    threads.emplace_back([&, round] { RestWriter(writes, 2 * round + 1, acks, stop); });
    for (int r = 0; r < kRobots; ++r) threads.emplace_back([&, r, round] { Robot(streams, round * kRobots + r, acks, stop); });
    threads.emplace_back([&] { Merger(merges, guess, acks, stop); });
    threads.emplace_back([&] { Importer(imports, bt, acks, stop); });
    const size_t acked_before = acks.Count();
    std::this_thread::sleep_for(std::chrono::milliseconds(delay_ms(rng)));
    // Kill only once this round has acknowledged something, so every round tests a real load.
    for (int wait = 0; wait < 400 && acks.Count() == acked_before; ++wait) {
      std::this_thread::sleep_for(std::chrono::milliseconds(25));
    }
    EXPECT_EQ(server().Kill(), 128 + 9);
    stop = true;
    for (auto& t : threads) t.join();
    EXPECT_GT(acks.Count(), acked_before);

    server().Restart();  // throws if the database does not open
    Reconnect();
    for (const auto& [map, versions] : acks.All()) {
      const json record = Json(http().Get(MapPath(map)));
      ASSERT_TRUE(record.contains("version")) << record.dump();
      const uint64_t head = record["version"].get<uint64_t>();
      EXPECT_GE(head, acks.Max()[map]) << "map " << map << " lost an acknowledged version";
      const json listed = Json(http().Get(MapPath(map, "/versions")));
      std::set<uint64_t> present;
      for (const auto& v : listed["versions"]) present.insert(v["version"].get<uint64_t>());
      for (uint64_t v : versions) EXPECT_TRUE(present.count(v)) << "map " << map << " version " << v << " missing";
      // The history is readable: the latest version and the diff from the first acknowledged one.
      EXPECT_EQ(http().Get(MapPath(map, "/octomap.bt")).status, 200);
      EXPECT_EQ(http().Get(MapPath(map, "/diff?from=0&to=" + std::to_string(head))).status, 200);
    }
  }
  // Every kind of writer got acknowledgements over the rounds.
  const auto all = acks.All();
  for (int64_t map : {writes, streams, merges, imports}) EXPECT_GT(all.count(map) ? all.at(map).size() : 0u, 0u) << map;
}

}  // namespace
}  // namespace mapfuse::e2e
