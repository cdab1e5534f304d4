// End-to-end tests of the `mapfuse` CLI against a real mapfused: REST commands and replays of the real
// logs over the streaming protocol. The CLI runs as a child process, as a user would run it.
#include <gtest/gtest.h>
#include <sys/wait.h>

#include <array>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <string>

#include "testing/data_dir.h"
#include "testing/server_process.h"

namespace mapfuse::tools {
namespace {

using nlohmann::json;

constexpr const char* kIntelLog = "carmen-corrected/intel-corrected.log.gz";
constexpr const char* kBreezyExp1 = "breezyslam-mines/exp1.dat";
constexpr const char* kTumDepth = "open3d-tum-frame/TUM_depth.png";
constexpr const char* kPairDepth1 = "slambook2-rgbd/ch7_pair/1_depth.png";
constexpr int kIntelScans = 910;
constexpr int kBreezyFrames = 2 * 756;  // odometry + scan per line

struct CliRun {
  int status = -1;
  std::string output;  // stdout and stderr together
};

// Runs the CLI with `args` (shell words, already quoted where needed); stderr is captured too unless
// `stdout_only`.
CliRun Cli(const std::string& args, bool stdout_only = false) {
  const std::string command =
      std::string(MAPFUSE_CLI_PATH) + " " + args + (stdout_only ? " 2>/dev/null" : " 2>&1");
  CliRun run;
  FILE* pipe = popen(command.c_str(), "r");
  if (pipe == nullptr) return run;
  std::array<char, 4096> buffer;
  size_t n;
  while ((n = fread(buffer.data(), 1, buffer.size(), pipe)) > 0) run.output.append(buffer.data(), n);
  const int status = pclose(pipe);
  run.status = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  return run;
}

class CliTest : public ::testing::Test {
 protected:
  void SetUp() override { server_url_ = "--server http://127.0.0.1:" + std::to_string(server_.port()); }

  // Creates a map through the CLI and returns its id.
  int64_t CreateMap(const std::string& name, double resolution_m = 0.05) {
    const CliRun run =
        Cli(server_url_ + " maps create " + name + " --resolution " + std::to_string(resolution_m),
            /*stdout_only=*/true);
    EXPECT_EQ(run.status, 0) << run.output;
    return std::stoll(run.output);  // the new id, alone on stdout
  }

  json Map(int64_t id) {
    const testing::HttpResponse r = server_.Client().Get("/v1/maps/" + std::to_string(id));
    EXPECT_EQ(r.status, 200) << r.body;
    return json::parse(r.body);
  }

  testing::ServerProcess server_;
  std::string server_url_;
};

TEST_F(CliTest, MapsCreateListQueryAndExport) {
  const int64_t id = CreateMap("lab");
  const CliRun list = Cli(server_url_ + " maps list");
  EXPECT_EQ(list.status, 0) << list.output;
  EXPECT_NE(list.output.find("lab"), std::string::npos) << list.output;

  const testing::HttpResponse scan = server_.Client().Post("/v1/maps/" + std::to_string(id) + "/scans",
                                                           R"({"origin":[0,0,0],"points":[[1,0,0]]})");
  ASSERT_EQ(scan.status, 200) << scan.body;

  const CliRun points =
      Cli(server_url_ + " query points --map " + std::to_string(id) + " 1,0,0 0.5,0,0 9,9,9");
  EXPECT_EQ(points.status, 0) << points.output;
  EXPECT_NE(points.output.find("1,0,0 occupied"), std::string::npos) << points.output;
  EXPECT_NE(points.output.find("0.5,0,0 free"), std::string::npos) << points.output;
  EXPECT_NE(points.output.find("9,9,9 unknown 0.5"), std::string::npos) << points.output;

  const CliRun segment = Cli(server_url_ + " query segment --map " + std::to_string(id) + " -1,0,0 2,0,0");
  EXPECT_EQ(segment.status, 0) << segment.output;
  EXPECT_NE(segment.output.find("occupied_runs 1"), std::string::npos) << segment.output;

  const std::filesystem::path bt = server_.dir() / "lab.bt";
  const CliRun exported = Cli(server_url_ + " export bt --map " + std::to_string(id) + " -o " + bt.string());
  EXPECT_EQ(exported.status, 0) << exported.output;
  std::ifstream in(bt, std::ios::binary);
  std::string head(28, '\0');
  in.read(head.data(), static_cast<std::streamsize>(head.size()));
  EXPECT_EQ(head, "# Octomap OcTree binary file");

  const std::filesystem::path yaml = server_.dir() / "lab.yaml";
  const CliRun grid = Cli(server_url_ + " export grid-yaml --map " + std::to_string(id) + " -o " +
                          yaml.string() + " --z-min -1 --z-max 1 --version 1");
  EXPECT_EQ(grid.status, 0) << grid.output;
  EXPECT_NE(grid.output.find("version 1"), std::string::npos) << grid.output;
}

TEST_F(CliTest, ReplayCarmenWithClientPosesAcksEveryScan) {
  const std::filesystem::path log = MAPFUSE_REQUIRE_DATA(kIntelLog);
  const int64_t id = CreateMap("intel");
  const CliRun run =
      Cli(server_url_ + " replay carmen " + log.string() + " --map " + std::to_string(id) + " --quiet");
  ASSERT_EQ(run.status, 0) << run.output;
  EXPECT_NE(run.output.find("frames " + std::to_string(kIntelScans) + ", acked " +
                            std::to_string(kIntelScans) + ", errors 0"),
            std::string::npos)
      << run.output;
  EXPECT_GT(Map(id)["version"].get<int64_t>(), 0);
  EXPECT_GT(Map(id)["stats"]["leaves"].get<int64_t>(), 1000);
}

TEST_F(CliTest, ReplayCarmenWithOdometryPoses) {
  const std::filesystem::path log = MAPFUSE_REQUIRE_DATA(kIntelLog);
  const int64_t id = CreateMap("intel-odometry");
  const CliRun run = Cli(server_url_ + " replay carmen " + log.string() + " --map " + std::to_string(id) +
                         " --pose-source odometry --max-frames 100 --quiet");
  ASSERT_EQ(run.status, 0) << run.output;
  EXPECT_NE(run.output.find("errors 0, resent 0, unanswered 0"), std::string::npos) << run.output;
  EXPECT_GT(Map(id)["version"].get<int64_t>(), 0);
}

TEST_F(CliTest, ReplayBreezyWithWheelOdometry) {
  const std::filesystem::path log = MAPFUSE_REQUIRE_DATA(kBreezyExp1);
  const int64_t id = CreateMap("mines");
  ASSERT_GT(id, 0);
  const CliRun run =
      Cli(server_url_ + " replay breezy " + log.string() + " --map " + std::to_string(id) + " --quiet");
  ASSERT_EQ(run.status, 0) << run.output;
  EXPECT_NE(
      run.output.find("frames " + std::to_string(kBreezyFrames) + ", acked " + std::to_string(kBreezyFrames)),
      std::string::npos)
      << run.output;
}

TEST_F(CliTest, ReplayTumSendsDepthImagesWithGroundTruthPoses) {
  const std::filesystem::path depth0 = MAPFUSE_REQUIRE_DATA(kTumDepth);
  const std::filesystem::path depth1 = MAPFUSE_REQUIRE_DATA(kPairDepth1);
  const std::filesystem::path seq = server_.dir() / "tum";
  std::filesystem::create_directories(seq / "depth");
  std::filesystem::copy_file(depth0, seq / "depth/1.png");
  std::filesystem::copy_file(depth1, seq / "depth/2.png");
  std::ofstream(seq / "depth.txt") << "# depth\n1.0 depth/1.png\n1.1 depth/2.png\n";
  std::ofstream(seq / "groundtruth.txt") << "# gt\n0.9 0 0 1 0 0 0 1\n1.2 0.1 0 1 0 0 0 1\n";
  const int64_t id = CreateMap("desk");
  const CliRun run = Cli(server_url_ + " replay tum " + seq.string() + " --map " + std::to_string(id) +
                         " --voxel-grid 0.02 --commit-every 1 --quiet");
  ASSERT_EQ(run.status, 0) << run.output;
  EXPECT_NE(run.output.find("frames 2, acked 2, errors 0"), std::string::npos) << run.output;
  EXPECT_EQ(Map(id)["version"].get<int64_t>(), 2);  // one version per frame with --commit-every 1
}

// ---- malformed input and failures -------------------------------------------------------------------

TEST_F(CliTest, UnknownMapFailsBeforeStreaming) {
  const std::filesystem::path log = MAPFUSE_REQUIRE_DATA(kBreezyExp1);
  const CliRun run = Cli(server_url_ + " replay breezy " + log.string() + " --map 999 --quiet");
  EXPECT_EQ(run.status, 1) << run.output;
  EXPECT_NE(run.output.find("HTTP 404 map_not_found"), std::string::npos) << run.output;
}

TEST_F(CliTest, BadArgumentsAreUsageErrors) {
  EXPECT_EQ(Cli(server_url_ + " query points --map 1 1,2").status, 2);
  EXPECT_EQ(Cli(server_url_ + " maps create x").status, 2);
  EXPECT_EQ(Cli(server_url_ + " export tiff --map 1 -o x").status, 2);
  EXPECT_EQ(Cli(server_url_ + " replay carmen x.log --map 1 --pose-source gps").status, 2);
  EXPECT_EQ(Cli(server_url_ + " maps list --bogus").status, 2);
}

TEST_F(CliTest, MissingLogAndUnreachableServerFail) {
  const CliRun missing = Cli(server_url_ + " replay carmen /nonexistent/intel.log.gz --map 1");
  EXPECT_EQ(missing.status, 1);
  EXPECT_NE(missing.output.find("cannot open /nonexistent/intel.log.gz"), std::string::npos)
      << missing.output;
  const CliRun down = Cli("--server http://127.0.0.1:1 maps list");
  EXPECT_EQ(down.status, 1);
  EXPECT_NE(down.output.find("cannot connect"), std::string::npos) << down.output;
}

}  // namespace
}  // namespace mapfuse::tools
