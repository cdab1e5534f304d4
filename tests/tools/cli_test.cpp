// End-to-end tests of the `mapfuse` CLI against a real mapfused: REST commands and replays of the real
// logs over the streaming protocol. The CLI runs as a child process, as a user would run it.
//
// IntelReplayAgreesWithThePublishedMap compares the exported grid of the Intel replay with the map
// picture published beside the log, whose scale, origin and heading are not documented. The picture is
// registered to the grid first: a scale per axis and a translation from robust extents (1st and 99th
// percentiles) of the wall pixels of both, then a search over rotation and translation and a coordinate
// descent over all five parameters that maximise a truncated chamfer score (Borgefors 1988: each picture
// wall pixel scores how close the nearest grid wall is).
#include <gtest/gtest.h>
#include <sys/wait.h>

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <numbers>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "testing/data_dir.h"
#include "testing/room_sim.h"
#include "testing/server_process.h"

namespace mapfuse::tools {
namespace {

using nlohmann::json;

constexpr const char* kIntelLog = "carmen-corrected/intel-corrected.log.gz";
constexpr const char* kBreezyExp1 = "breezyslam-mines/exp1.dat";
constexpr const char* kTumDepth = "open3d-tum-frame/TUM_depth.png";
constexpr const char* kPairDepth1 = "slambook2-rgbd/ch7_pair/1_depth.png";
constexpr const char* kIntelPicture = "carmen-corrected/intel-corrected.png";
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

// The server's RBPF from noisy odometry, scored with `eval relations` against the log's poses.
TEST_F(CliTest, ReplayCarmenWithRbpfAndEvalRelations) {
  const std::filesystem::path log = MAPFUSE_REQUIRE_DATA(kIntelLog);
  const int64_t id = CreateMap("intel-rbpf");
  const std::string noise = " --odometry-noise 0.05,2,0.02 --seed 3";
  const CliRun run = Cli(server_url_ + " replay carmen " + log.string() + " --map " + std::to_string(id) +
                         " --pose-source rbpf --max-frames 300 --fast --quiet" + noise);
  ASSERT_EQ(run.status, 0) << run.output;
  // Odometry and a scan each (300 scans: the one intel scan stamped before its predecessor is skipped).
  EXPECT_NE(run.output.find("sending 300 scans"), std::string::npos) << run.output;
  EXPECT_NE(run.output.find("acked 600, errors 0"), std::string::npos) << run.output;
  const json sessions = json::parse(server_.Client().Get("/v1/maps/" + std::to_string(id) + "/sessions").body);
  const std::string sid = sessions["sessions"][0]["id"];
  const testing::HttpResponse tum =
      server_.Client().Get("/v1/maps/" + std::to_string(id) + "/sessions/" + sid + "/trajectory?format=tum");
  ASSERT_EQ(tum.status, 200);
  const std::filesystem::path estimate = std::filesystem::temp_directory_path() / ("rbpf-" + sid + ".tum");
  std::ofstream(estimate) << tum.body;
  const CliRun eval = Cli("eval relations " + log.string() + " " + estimate.string() + " --max-frames 300" + noise,
                          /*stdout_only=*/true);
  std::filesystem::remove(estimate);
  ASSERT_EQ(eval.status, 0) << eval.output;
  // "odometry  translation 0.2507 +- ..." then "estimate  translation 0.0699 +- ...".
  double odometry = 0, ours = 0;
  size_t odometry_relations = 0, ours_relations = 0;
  ASSERT_EQ(std::sscanf(eval.output.c_str(), "odometry translation %lf +- %*f m, rotation %*f +- %*f deg over %zu",
                        &odometry, &odometry_relations),
            2)
      << eval.output;
  const size_t second = eval.output.find("estimate");
  ASSERT_NE(second, std::string::npos) << eval.output;
  ASSERT_EQ(std::sscanf(eval.output.c_str() + second, "estimate translation %lf +- %*f m, rotation %*f +- %*f deg over %zu",
                        &ours, &ours_relations),
            2)
      << eval.output;
  EXPECT_EQ(odometry_relations, ours_relations);
  EXPECT_GT(ours_relations, 299u);
  EXPECT_LT(ours, 0.5 * odometry) << eval.output;
  EXPECT_NE(eval.output.find("(0 unmatched)"), std::string::npos) << eval.output;
  // Usage errors: noise options belong to rbpf replays.
  EXPECT_EQ(Cli(server_url_ + " replay carmen " + log.string() + " --map 1 --seed 3").status, 2);
  EXPECT_EQ(Cli("eval relations").status, 2);
}

// `eval ate|rpe` print what the TUM benchmark's evaluate_ate.py / evaluate_rpe.py print; fr2/desk's ORB
// estimate gives the script's published 2223 pairs and 0.008144 m (the data's SOURCE.md).
TEST(CliEvalTest, AteAndRpeOnTheTumTrajectories) {
  const std::filesystem::path gt = MAPFUSE_REQUIRE_DATA("tum-rgbd-trajectories/fr2_desk_groundtruth.txt");
  const std::filesystem::path orb = MAPFUSE_REQUIRE_DATA("tum-rgbd-trajectories/fr2_desk_ORB.txt");
  const std::filesystem::path xyz = MAPFUSE_REQUIRE_DATA("tum-rgbd-trajectories/freiburg1_xyz-groundtruth.txt");
  const std::filesystem::path slam = MAPFUSE_REQUIRE_DATA("tum-rgbd-trajectories/freiburg1_xyz-rgbdslam.txt");
  const CliRun ate = Cli("eval ate " + gt.string() + " " + orb.string(), /*stdout_only=*/true);
  ASSERT_EQ(ate.status, 0) << ate.output;
  EXPECT_NE(ate.output.find("compared_pose_pairs 2223 pairs\n"), std::string::npos) << ate.output;
  EXPECT_NE(ate.output.find("absolute_translational_error.rmse 0.008144 m\n"), std::string::npos) << ate.output;

  const CliRun sim3 = Cli("eval ate " + xyz.string() + " " + slam.string() + " --align sim3 --json", true);
  ASSERT_EQ(sim3.status, 0) << sim3.output;
  const json report = json::parse(sim3.output);
  EXPECT_EQ(report["compared_pose_pairs"], 786);
  EXPECT_NEAR(report["absolute_translational_error_m"]["rmse"].get<double>(), 0.013394, 1e-6);
  EXPECT_NEAR(report["scale"].get<double>(), 1.0079, 5e-5);

  const CliRun rpe = Cli("eval rpe " + xyz.string() + " " + slam.string() + " --json", true);
  ASSERT_EQ(rpe.status, 0) << rpe.output;
  const json drift = json::parse(rpe.output);
  EXPECT_EQ(drift["compared_pose_pairs"], 753);
  EXPECT_NEAR(drift["translational_error_m"]["rmse"].get<double>(), 0.021217, 1e-6);
  EXPECT_NEAR(drift["rotational_error_deg"]["rmse"].get<double>(), 0.934480, 1e-6);
  // Per metre of the estimate's path: fewer pairs (fr1/xyz moves ~0.2 m/s), larger errors per pair.
  const CliRun per_metre = Cli("eval rpe " + xyz.string() + " " + slam.string() + " --delta-unit m --json", true);
  ASSERT_EQ(per_metre.status, 0) << per_metre.output;
  EXPECT_LT(json::parse(per_metre.output)["compared_pose_pairs"].get<int>(), 753);

  // Nothing associates (fr1 against fr2 stamps): a clear input error, exit 1; bad options: usage, exit 2.
  const CliRun none = Cli("eval ate " + xyz.string() + " " + orb.string());
  EXPECT_EQ(none.status, 1) << none.output;
  EXPECT_NE(none.output.find("too_few_matches"), std::string::npos) << none.output;
  EXPECT_EQ(Cli("eval ate " + gt.string()).status, 2);
  EXPECT_EQ(Cli("eval ate " + gt.string() + " " + orb.string() + " --align affine").status, 2);
  EXPECT_EQ(Cli("eval rpe " + gt.string() + " " + orb.string() + " --delta 0").status, 2);
  EXPECT_EQ(Cli("eval rpe " + gt.string() + " " + orb.string() + " --delta-unit yards").status, 2);
  EXPECT_EQ(Cli("eval rpe " + gt.string() + " /nonexistent.txt").status, 1);
}

// A simulated TUM sequence folder (rgb/, depth/, rgb.txt, depth.txt, groundtruth.txt as the TUM
// benchmark lays them out) of the textured room's slow loop, replayed without poses: the server's
// RGB-D SLAM tracks it, and `eval ate` scores the downloaded trajectory against the ground truth.
TEST_F(CliTest, ReplayTumWithRgbdSlamAndEvalAte) {
  constexpr size_t kFrames = 60, kStride = 3;  // 60 frames 7.9 cm apart: 4.7 m of the loop
  const testing::RgbdSequence room = testing::MakeSlowRoomLoop();
  const testing::PinholeIntrinsics k = testing::CameraIntrinsics(room.camera);
  const std::filesystem::path seq = server_.dir() / "tum-sim";
  std::filesystem::create_directories(seq / "rgb");
  std::filesystem::create_directories(seq / "depth");
  std::ofstream rgb_txt(seq / "rgb.txt"), depth_txt(seq / "depth.txt"), gt(seq / "groundtruth.txt");
  rgb_txt << "# color images\n";
  depth_txt << "# depth images\n";
  gt << "# timestamp tx ty tz qx qy qz qw\n";
  for (size_t n = 0; n < kFrames; ++n) {
    const core::Pose3& pose = room.poses[n * kStride];
    const testing::RgbdFrame f = testing::RenderRgbdFrame(room.room, pose, room.camera, 100 + n, room.colour);
    cv::Mat rgb(f.height_px, f.width_px, CV_8UC3, const_cast<uint8_t*>(f.rgb.data())), bgr;
    cv::cvtColor(rgb, bgr, cv::COLOR_RGB2BGR);
    cv::Mat depth(f.height_px, f.width_px, CV_16UC1);
    for (int i = 0; i < f.width_px * f.height_px; ++i) {
      depth.at<uint16_t>(i / f.width_px, i % f.width_px) = static_cast<uint16_t>(std::lround(f.depth_m[i] * 5000));
    }
    char stamp[32];
    std::snprintf(stamp, sizeof stamp, "%.6f", 100.0 + n / 30.0);
    cv::imwrite((seq / "rgb" / (std::to_string(n) + ".png")).string(), bgr);
    cv::imwrite((seq / "depth" / (std::to_string(n) + ".png")).string(), depth);
    rgb_txt << stamp << " rgb/" << n << ".png\n";
    depth_txt << stamp << " depth/" << n << ".png\n";
    const Eigen::Quaterniond q(pose.linear());
    const Eigen::Vector3d t = pose.translation();
    gt << stamp << " " << t.x() << " " << t.y() << " " << t.z() << " " << q.x() << " " << q.y() << " " << q.z() << " "
       << q.w() << "\n";
  }
  rgb_txt.close();
  depth_txt.close();
  gt.close();
  const int64_t id = CreateMap("sim-room");
  char intrinsics[160];
  std::snprintf(intrinsics, sizeof intrinsics, " --fx %.6f --fy %.6f --cx %.6f --cy %.6f", k.fx, k.fy, k.cx, k.cy);
  const CliRun run = Cli(server_url_ + " replay tum " + seq.string() + " --map " + std::to_string(id) + intrinsics +
                         " --pose-source rgbd_slam --quiet");
  ASSERT_EQ(run.status, 0) << run.output;
  // Depth and colour frames: 120 acked, none refused.
  EXPECT_NE(run.output.find("frames 120, acked 120, errors 0"), std::string::npos) << run.output;

  const json sessions = json::parse(server_.Client().Get("/v1/maps/" + std::to_string(id) + "/sessions").body);
  const std::string sid = sessions["sessions"][0]["id"];
  const testing::HttpResponse tum =
      server_.Client().Get("/v1/maps/" + std::to_string(id) + "/sessions/" + sid + "/trajectory?format=tum");
  ASSERT_EQ(tum.status, 200);
  const std::filesystem::path estimate = server_.dir() / "estimate.tum";
  std::ofstream(estimate) << tum.body;
  const CliRun ate = Cli("eval ate " + (seq / "groundtruth.txt").string() + " " + estimate.string() + " --align none --json",
                         /*stdout_only=*/true);
  ASSERT_EQ(ate.status, 0) << ate.output;
  const json report = json::parse(ate.output);
  EXPECT_EQ(report["compared_pose_pairs"], kFrames);  // every frame tracked, at its depth image's stamp
  std::printf("replay tum --pose-source rgbd_slam: ATE rmse %.4f m over %zu frames\n",
              report["absolute_translational_error_m"]["rmse"].get<double>(), kFrames);
  EXPECT_LT(report["absolute_translational_error_m"]["rmse"].get<double>(), 0.03);
  // The tracked camera moved: an arc of 4.7 m, 4.0 m from its first pose to its last (an untracked
  // camera would stay at the initial pose and fail the ATE above too).
  std::istringstream lines(tum.body);
  std::string line;
  std::vector<Eigen::Vector3d> positions;
  while (std::getline(lines, line)) {
    double t, x, y, z;
    if (!line.empty() && line[0] != '#' && std::sscanf(line.c_str(), "%lf %lf %lf %lf", &t, &x, &y, &z) == 4) {
      positions.emplace_back(x, y, z);
    }
  }
  ASSERT_EQ(positions.size(), kFrames);
  EXPECT_GT((positions.back() - positions.front()).norm(), 3.5);
  EXPECT_EQ(Cli(server_url_ + " replay tum " + seq.string() + " --map 1 --pose-source odometry").status, 2);
  EXPECT_EQ(Cli(server_url_ + " replay tum " + seq.string() + " --map 1 --slam-options {}").status, 2);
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

// The mines rover through the server's RBPF against its wheel odometry alone (docs/rbpf.md, "BreezySLAM
// mines"): the filter's map is crisper, in mean and in total occupancy entropy of the 5 cm grid.
TEST_F(CliTest, ReplayBreezyWithRbpfGivesACrisperGridThanOdometry) {
  const std::filesystem::path log = MAPFUSE_REQUIRE_DATA(kBreezyExp1);
  struct Entropy {
    double mean = 0, sum = 0;
    size_t known = 0, occupied = 0;
  };
  auto replay = [&](const std::string& source, const std::string& extra) {
    const int64_t id = CreateMap("mines-" + source);
    const CliRun run = Cli(server_url_ + " replay breezy " + log.string() + " --map " + std::to_string(id) +
                           " --zeros no-return --fast --quiet --pose-source " + source + extra);
    EXPECT_EQ(run.status, 0) << run.output;
    EXPECT_NE(run.output.find("acked " + std::to_string(kBreezyFrames) + ", errors 0"), std::string::npos) << run.output;
    const CliRun eval = Cli(server_url_ + " eval entropy --map " + std::to_string(id), /*stdout_only=*/true);
    EXPECT_EQ(eval.status, 0) << eval.output;
    Entropy e;
    EXPECT_EQ(std::sscanf(eval.output.c_str(), "entropy %lf bits per known cell (%lf bits over %zu known cells, %zu occupied)",
                          &e.mean, &e.sum, &e.known, &e.occupied),
              4)
        << eval.output;
    return e;
  };
  const Entropy odometry = replay("odometry", "");
  const Entropy rbpf = replay("rbpf", " --rbpf-options '{\"match_gate_sigma\": 1000}'");
  EXPECT_GT(odometry.known, 50'000u);
  EXPECT_GT(odometry.mean, 0.3);  // probabilities, not a trinary grid's 0
  EXPECT_LT(rbpf.mean, odometry.mean);
  EXPECT_LT(rbpf.sum, 0.97 * odometry.sum);
  EXPECT_LT(rbpf.occupied, odometry.occupied);  // doubled walls in the odometry's map

  // Options the server does not know are its invalid_hello/unknown_field, not a crash; options are
  // for rbpf; entropy of a file, of nothing.
  const int64_t id = CreateMap("mines-bad");
  const CliRun unknown = Cli(server_url_ + " replay breezy " + log.string() + " --map " + std::to_string(id) +
                             " --quiet --pose-source rbpf --rbpf-options '{\"gate\": 1}'");
  EXPECT_EQ(unknown.status, 1) << unknown.output;
  EXPECT_NE(unknown.output.find("unknown_field"), std::string::npos) << unknown.output;
  EXPECT_EQ(Cli(server_url_ + " replay breezy " + log.string() + " --map 1 --rbpf-options '{}'").status, 2);
  EXPECT_EQ(Cli(server_url_ + " replay breezy " + log.string() + " --map 1 --pose-source rbpf --rbpf-options '[1]'").status, 2);
  EXPECT_EQ(Cli(server_url_ + " replay breezy " + log.string() + " --map 1 --pose-source client").status, 2);
  const std::filesystem::path file = std::filesystem::temp_directory_path() / "mapfuse-cli-grid.json";
  std::ofstream(file) << R"({"width":3,"height":1,"data":[0,100,-1]})";
  const CliRun trinary = Cli("eval entropy " + file.string());
  EXPECT_EQ(trinary.status, 0) << trinary.output;
  EXPECT_NE(trinary.output.find("entropy 0.0000 bits per known cell (0 bits over 2 known cells, 1 occupied)"),
            std::string::npos)
      << trinary.output;
  EXPECT_NE(trinary.output.find("trinary grid"), std::string::npos) << trinary.output;
  std::ofstream(file) << "not json";
  EXPECT_EQ(Cli("eval entropy " + file.string()).status, 1);
  std::filesystem::remove(file);
  const CliRun no_session = Cli(server_url_ + " eval entropy --map " + std::to_string(id) + " --session s-none");
  EXPECT_EQ(no_session.status, 1);
  EXPECT_NE(no_session.output.find("HTTP 404 session_not_found"), std::string::npos) << no_session.output;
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

// ---- agreement with the published map --------------------------------------------------------------

constexpr double kIntelResolutionM = 0.1;
constexpr double kLaserHeightM = 0.3;     // passed to the CLI explicitly, so that the slab follows it
constexpr double kSlabHalfHeightM = 0.1;  // the grid projects the slab [0.2, 0.4] m around the laser plane
// Grey levels of the picture (an 8-bit RGB picture with R = G = B): unknown is a plateau at 226–232 (7662 of
// its 39800 pixels are 230), free is near white, walls are dark anti-aliased lines; the levels between are
// the lines' fringes and count as neither.
constexpr int kPictureWallMax = 128;
constexpr int kPictureUnknownMin = 225;
constexpr int kPictureUnknownMax = 234;
constexpr int kPictureFreeMin = 240;
// The grid PGM's levels (docs/api/openapi.yaml, map_server trinary).
constexpr int kPgmOccupied = 0;
constexpr int kPgmFree = 254;
// Registration: the wall percentiles that give the first scale and offset; the coarse search window; the
// chamfer truncations (grid cells) of the coarse search and of the descent.
constexpr double kExtentPercentile = 0.01;
constexpr double kCoarseRotationDeg = 5.0;
constexpr double kCoarseRotationStepDeg = 0.5;
constexpr int kCoarseShiftCells = 8;
constexpr double kCoarseTruncationCells = 4.0;
constexpr double kFineTruncationCells = 3.0;
constexpr int kDescentRounds = 6;
// Agreement below these fails; measured with a 0.1 m grid and client poses, registration 1.452 × 1.449
// cells per pixel and -2.79°. Wrong maps measured by the same test (the log edited, then replayed through
// the CLI), as recall / free agreement / precision: beams turned by 3° 0.865 / 0.977 / 0.807; poses with
// 0.1 m and 1° of noise per scan 0.922 / 0.976 / 0.825; heading drifting 0.3° per scan (random walk)
// 0.820 / 0.956 / 0.709; ranges 5 % long 0.948 / 0.972 / 0.742; beams mirrored 0.145 / 0.880 / 0.203;
// every scan at the first pose 0.020 / 0.617 / 0.292; `--pose-source odometry` (the ODOM lines,
// interpolated at the scan stamps) 0.845 / 0.983 / 0.772. Rays that cleared nothing would leave no free
// cell: free agreement 0.
constexpr double kMinWallRecall = 0.96;     // measured 0.982 on 2026-12-12
constexpr double kMinFreeAgreement = 0.98;  // measured 0.988 on 2026-12-12
constexpr double kMinWallPrecision = 0.80;  // measured 0.827 on 2026-12-12

enum class Cell : uint8_t { kUnknown, kFree, kWall, kFringe };

// A picture or a grid as classes, row 0 at the top (the PGM export puts the highest y first, so both have
// their y axis pointing down).
struct Raster {
  int width = 0;
  int height = 0;
  std::vector<Cell> cells;

  Raster() = default;
  Raster(int w, int h, Cell fill) : width(w), height(h), cells(static_cast<size_t>(w) * h, fill) {}
  [[nodiscard]] bool Contains(int x, int y) const { return x >= 0 && y >= 0 && x < width && y < height; }
  [[nodiscard]] Cell At(int x, int y) const { return cells[static_cast<size_t>(y) * width + x]; }
  Cell& At(int x, int y) { return cells[static_cast<size_t>(y) * width + x]; }
  // Whether `what` is at (x, y) or one of its 8 neighbours.
  [[nodiscard]] bool Near(int x, int y, Cell what) const {
    for (int dy = -1; dy <= 1; ++dy) {
      for (int dx = -1; dx <= 1; ++dx) {
        if (Contains(x + dx, y + dy) && At(x + dx, y + dy) == what) return true;
      }
    }
    return false;
  }
};

// Reads an 8-bit image with `classify(level)` per pixel; an empty raster if it cannot be read.
template <typename Classify>
Raster ReadClasses(const std::filesystem::path& path, Classify classify) {
  const cv::Mat grey = cv::imread(path.string(), cv::IMREAD_GRAYSCALE);
  if (grey.empty()) return {};
  Raster raster(grey.cols, grey.rows, Cell::kUnknown);
  for (int y = 0; y < grey.rows; ++y) {
    for (int x = 0; x < grey.cols; ++x) raster.At(x, y) = classify(grey.at<uint8_t>(y, x));
  }
  return raster;
}

Raster ReadPicture(const std::filesystem::path& path) {
  return ReadClasses(path, [](int level) {
    if (level <= kPictureWallMax) return Cell::kWall;
    if (level >= kPictureFreeMin) return Cell::kFree;
    if (level >= kPictureUnknownMin && level <= kPictureUnknownMax) return Cell::kUnknown;
    return Cell::kFringe;
  });
}

Raster ReadGridPgm(const std::filesystem::path& path) {
  return ReadClasses(path, [](int level) {
    return level == kPgmOccupied ? Cell::kWall : level == kPgmFree ? Cell::kFree : Cell::kUnknown;
  });
}

// Picture pixel (u right, v down) to grid cell coordinates (x right, row down), pixel and cell centres at
// +0.5: grid = centre + R(theta) · diag(scale_x, scale_y) · (picture − the picture's centre).
struct PictureToGrid {
  double scale_x = 1;
  double scale_y = 1;
  double centre_x = 0;
  double centre_y = 0;
  double theta_rad = 0;
  double picture_centre_u = 0;
  double picture_centre_v = 0;

  [[nodiscard]] std::array<double, 2> Apply(double u, double v) const {
    const double a = scale_x * (u - picture_centre_u);
    const double b = scale_y * (v - picture_centre_v);
    const double c = std::cos(theta_rad);
    const double s = std::sin(theta_rad);
    return {centre_x + c * a - s * b, centre_y + s * a + c * b};
  }
  [[nodiscard]] std::array<double, 2> Invert(double x, double y) const {
    const double c = std::cos(theta_rad);
    const double s = std::sin(theta_rad);
    const double dx = x - centre_x;
    const double dy = y - centre_y;
    return {picture_centre_u + (c * dx + s * dy) / scale_x, picture_centre_v + (-s * dx + c * dy) / scale_y};
  }
};

std::vector<std::array<double, 2>> WallCentres(const Raster& raster) {
  std::vector<std::array<double, 2>> walls;
  for (int y = 0; y < raster.height; ++y) {
    for (int x = 0; x < raster.width; ++x) {
      if (raster.At(x, y) == Cell::kWall) walls.push_back({x + 0.5, y + 0.5});
    }
  }
  return walls;
}

double Percentile(const std::vector<std::array<double, 2>>& points, int axis, double q) {
  std::vector<double> values;
  values.reserve(points.size());
  for (const auto& p : points) values.push_back(p[axis]);
  const auto k = static_cast<size_t>(q * static_cast<double>(values.size() - 1));
  std::nth_element(values.begin(), values.begin() + static_cast<std::ptrdiff_t>(k), values.end());
  return values[k];
}

// Distance (cells) from each grid cell to the nearest wall cell: two-pass chamfer with 1 and √2.
std::vector<float> WallDistance(const Raster& grid) {
  constexpr float kFar = 1e9f;
  constexpr float kDiagonal = std::numbers::sqrt2_v<float>;
  std::vector<float> d(grid.cells.size(), kFar);
  const auto at = [&](int x, int y) -> float& { return d[static_cast<size_t>(y) * grid.width + x]; };
  for (int y = 0; y < grid.height; ++y) {
    for (int x = 0; x < grid.width; ++x) {
      float& v = at(x, y);
      if (grid.At(x, y) == Cell::kWall) v = 0;
      if (x > 0) v = std::min(v, at(x - 1, y) + 1);
      if (y > 0) {
        v = std::min(v, at(x, y - 1) + 1);
        if (x > 0) v = std::min(v, at(x - 1, y - 1) + kDiagonal);
        if (x + 1 < grid.width) v = std::min(v, at(x + 1, y - 1) + kDiagonal);
      }
    }
  }
  for (int y = grid.height - 1; y >= 0; --y) {
    for (int x = grid.width - 1; x >= 0; --x) {
      float& v = at(x, y);
      if (x + 1 < grid.width) v = std::min(v, at(x + 1, y) + 1);
      if (y + 1 < grid.height) {
        v = std::min(v, at(x, y + 1) + 1);
        if (x + 1 < grid.width) v = std::min(v, at(x + 1, y + 1) + kDiagonal);
        if (x > 0) v = std::min(v, at(x - 1, y + 1) + kDiagonal);
      }
    }
  }
  return d;
}

// Registers the picture to the grid by its walls (see the file's header comment).
PictureToGrid RegisterPicture(const Raster& picture, const Raster& grid) {
  const std::vector<std::array<double, 2>> picture_walls = WallCentres(picture);
  const std::vector<std::array<double, 2>> grid_walls = WallCentres(grid);
  PictureToGrid t;
  if (picture_walls.empty() || grid_walls.empty()) return t;
  t.picture_centre_u = picture.width / 2.0;
  t.picture_centre_v = picture.height / 2.0;
  // Percentiles, not bounding boxes: rays through windows reach walls outside the picture.
  for (int axis = 0; axis < 2; ++axis) {
    const double p0 = Percentile(picture_walls, axis, kExtentPercentile);
    const double p1 = Percentile(picture_walls, axis, 1 - kExtentPercentile);
    const double g0 = Percentile(grid_walls, axis, kExtentPercentile);
    const double g1 = Percentile(grid_walls, axis, 1 - kExtentPercentile);
    const double scale = (g1 - g0) / (p1 - p0);
    const double centre = g0 + scale * ((axis == 0 ? t.picture_centre_u : t.picture_centre_v) - p0);
    (axis == 0 ? t.scale_x : t.scale_y) = scale;
    (axis == 0 ? t.centre_x : t.centre_y) = centre;
  }

  const std::vector<float> distance = WallDistance(grid);
  const auto score = [&](const PictureToGrid& candidate, double truncation_cells) {
    double sum = 0;
    for (const auto& [u, v] : picture_walls) {
      const auto [x, y] = candidate.Apply(u, v);
      const int cx = static_cast<int>(std::floor(x));
      const int cy = static_cast<int>(std::floor(y));
      if (!grid.Contains(cx, cy)) continue;
      sum += std::max(0.0, truncation_cells - distance[static_cast<size_t>(cy) * grid.width + cx]);
    }
    return sum;
  };

  // The picture's heading is not the log's (measured: -2.8°), and a rotation left out shifts the walls of
  // opposite corners by several cells in opposite directions: search it with the translation.
  PictureToGrid best = t;
  double best_score = -1;
  for (double deg = -kCoarseRotationDeg; deg <= kCoarseRotationDeg + 1e-9; deg += kCoarseRotationStepDeg) {
    for (int dx = -kCoarseShiftCells; dx <= kCoarseShiftCells; ++dx) {
      for (int dy = -kCoarseShiftCells; dy <= kCoarseShiftCells; ++dy) {
        PictureToGrid c = t;
        c.theta_rad = deg * std::numbers::pi / 180;
        c.centre_x += dx;
        c.centre_y += dy;
        if (const double s = score(c, kCoarseTruncationCells); s > best_score) {
          best_score = s;
          best = c;
        }
      }
    }
  }

  // Coordinate descent: relative scale steps, cells for the centre, radians for the heading; halved each
  // round.
  t = best;
  best_score = score(t, kFineTruncationCells);
  std::array<double, 5> step = {0.01, 0.01, 1.0, 1.0, 0.25 * std::numbers::pi / 180};
  for (int round = 0; round < kDescentRounds; ++round) {
    for (bool improved = true; improved;) {
      improved = false;
      for (size_t k = 0; k < step.size(); ++k) {
        for (const double sign : {-1.0, 1.0}) {
          PictureToGrid c = t;
          std::array<double*, 5> parameter = {&c.scale_x, &c.scale_y, &c.centre_x, &c.centre_y, &c.theta_rad};
          *parameter[k] += sign * step[k] * (k < 2 ? *parameter[k] : 1.0);
          if (const double s = score(c, kFineTruncationCells); s > best_score) {
            best_score = s;
            t = c;
            improved = true;
          }
        }
      }
    }
    for (double& s : step) s /= 2;
  }
  return t;
}

// The grid seen in the picture's pixels: a pixel is a wall if an occupied cell's centre falls in it, free
// if a free one and no occupied one does, unknown otherwise (the grid is finer than the picture, so every
// pixel receives a cell).
Raster GridInPicture(const Raster& grid, const PictureToGrid& t, int width, int height) {
  Raster out(width, height, Cell::kUnknown);
  for (int y = 0; y < grid.height; ++y) {
    for (int x = 0; x < grid.width; ++x) {
      const Cell cell = grid.At(x, y);
      if (cell == Cell::kUnknown) continue;
      const auto [u, v] = t.Invert(x + 0.5, y + 0.5);
      const int pu = static_cast<int>(std::floor(u));
      const int pv = static_cast<int>(std::floor(v));
      if (!out.Contains(pu, pv)) continue;
      Cell& o = out.At(pu, pv);
      if (cell == Cell::kWall || o == Cell::kUnknown) o = cell;
    }
  }
  return out;
}

struct Agreement {
  double wall_recall = 0;     // picture walls with a grid wall within 1 pixel
  double free_agreement = 0;  // picture free pixels the grid calls free
  double wall_precision = 0;  // grid walls (in the picture) with a picture wall within 1 pixel
};

Agreement Measure(const Raster& picture, const Raster& grid) {
  int walls = 0, walls_found = 0, free = 0, free_found = 0, grid_walls = 0, grid_walls_confirmed = 0;
  for (int v = 0; v < picture.height; ++v) {
    for (int u = 0; u < picture.width; ++u) {
      if (picture.At(u, v) == Cell::kWall) {
        ++walls;
        walls_found += grid.Near(u, v, Cell::kWall) ? 1 : 0;
      }
      if (picture.At(u, v) == Cell::kFree) {
        ++free;
        free_found += grid.At(u, v) == Cell::kFree ? 1 : 0;
      }
      if (grid.At(u, v) == Cell::kWall) {
        ++grid_walls;
        grid_walls_confirmed += picture.Near(u, v, Cell::kWall) ? 1 : 0;
      }
    }
  }
  const auto share = [](int part, int whole) { return whole == 0 ? 0.0 : static_cast<double>(part) / whole; };
  return {share(walls_found, walls), share(free_found, free), share(grid_walls_confirmed, grid_walls)};
}

// Picture | registered grid | walls of both (black both, red picture only, blue grid only), 3× enlarged.
void SaveSideBySide(const Raster& picture, const Raster& grid, const std::filesystem::path& path) {
  constexpr int kZoom = 3;
  const auto colour = [](Cell c) {
    switch (c) {
      case Cell::kWall:
        return cv::Vec3b(0, 0, 0);
      case Cell::kFree:
        return cv::Vec3b(255, 255, 255);
      case Cell::kFringe:
        return cv::Vec3b(120, 170, 120);
      case Cell::kUnknown:
        break;
    }
    return cv::Vec3b(180, 180, 180);
  };
  const int w = picture.width;
  cv::Mat out(picture.height * kZoom, 3 * w * kZoom, CV_8UC3);
  for (int v = 0; v < picture.height; ++v) {
    for (int u = 0; u < w; ++u) {
      const bool in_picture = picture.At(u, v) == Cell::kWall;
      const bool in_grid = grid.At(u, v) == Cell::kWall;
      const cv::Vec3b overlay = in_picture && in_grid ? cv::Vec3b(0, 0, 0)
                                : in_picture          ? cv::Vec3b(0, 0, 255)
                                : in_grid             ? cv::Vec3b(255, 0, 0)
                                                      : cv::Vec3b(255, 255, 255);
      const std::array<cv::Vec3b, 3> panels = {colour(picture.At(u, v)), colour(grid.At(u, v)), overlay};
      for (int p = 0; p < 3; ++p) {
        for (int dy = 0; dy < kZoom; ++dy) {
          for (int dx = 0; dx < kZoom; ++dx) {
            out.at<cv::Vec3b>(v * kZoom + dy, (p * w + u) * kZoom + dx) = panels[p];
          }
        }
      }
    }
  }
  std::filesystem::create_directories(path.parent_path());
  cv::imwrite(path.string(), out);
}

TEST_F(CliTest, IntelReplayAgreesWithThePublishedMap) {
  const auto start = std::chrono::steady_clock::now();
  const std::filesystem::path log = MAPFUSE_REQUIRE_DATA(kIntelLog);
  const std::filesystem::path picture_path = MAPFUSE_REQUIRE_DATA(kIntelPicture);
  const int64_t id = CreateMap("intel-agreement", kIntelResolutionM);
  const CliRun run = Cli(server_url_ + " replay carmen " + log.string() + " --map " + std::to_string(id) +
                         " --laser-height " + std::to_string(kLaserHeightM) + " --quiet");
  ASSERT_EQ(run.status, 0) << run.output;
  const std::filesystem::path pgm = server_.dir() / "intel.pgm";
  const CliRun exported = Cli(server_url_ + " export grid-pgm --map " + std::to_string(id) + " -o " +
                              pgm.string() + " --z-min " + std::to_string(kLaserHeightM - kSlabHalfHeightM) +
                              " --z-max " + std::to_string(kLaserHeightM + kSlabHalfHeightM));
  ASSERT_EQ(exported.status, 0) << exported.output;

  const Raster picture = ReadPicture(picture_path);
  const Raster grid = ReadGridPgm(pgm);
  ASSERT_FALSE(picture.cells.empty()) << "cannot read " << picture_path;
  ASSERT_FALSE(grid.cells.empty()) << "cannot read " << pgm;
  const PictureToGrid t = RegisterPicture(picture, grid);
  const Raster grid_in_picture = GridInPicture(grid, t, picture.width, picture.height);
  const Agreement a = Measure(picture, grid_in_picture);

  const double elapsed_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  std::printf(
      "intel agreement: wall recall %.3f, free agreement %.3f, wall precision %.3f; picture → grid: %.4f × "
      "%.4f cells per pixel, %.2f°, centre (%.1f, %.1f) of a %d × %d grid; %.1f s\n",
      a.wall_recall, a.free_agreement, a.wall_precision, t.scale_x, t.scale_y,
      t.theta_rad * 180 / std::numbers::pi, t.centre_x, t.centre_y, grid.width, grid.height, elapsed_s);
  RecordProperty("wall_recall", std::to_string(a.wall_recall));
  RecordProperty("free_agreement", std::to_string(a.free_agreement));
  RecordProperty("wall_precision", std::to_string(a.wall_precision));
  if (const char* dir = std::getenv("MAPFUSE_TEST_ARTIFACTS"); dir != nullptr && *dir != '\0') {
    SaveSideBySide(picture, grid_in_picture, std::filesystem::path(dir) / "intel-agreement.png");
  }
  EXPECT_GE(a.wall_recall, kMinWallRecall);
  EXPECT_GE(a.free_agreement, kMinFreeAgreement);
  EXPECT_GE(a.wall_precision, kMinWallPrecision);
}

// ---- render ----------------------------------------------------------------------------------------

TEST_F(CliTest, RenderDrawsTheOccupiedVoxelsColouredByHeight) {
  const int64_t id = CreateMap("render", 0.1);
  // A floor strip at z = 0 and a post up to z = 2, seen from a sensor in the middle.
  json points = json::array();
  for (int i = 0; i < 20; ++i) points.push_back({1.0 + 0.1 * i, 0.0, 0.0});
  for (int k = 0; k <= 20; ++k) points.push_back({3.0, 0.0, 0.1 * k});
  const json scan = {{"origin", {2.0, -1.0, 1.0}}, {"points", points}};
  ASSERT_EQ(server_.Client().Post("/v1/maps/" + std::to_string(id) + "/scans", scan.dump()).status, 200);

  for (const std::string view : {"iso", "top", "front"}) {
    const std::filesystem::path png = server_.dir() / ("render-" + view + ".png");
    const CliRun run = Cli(server_url_ + " render --map " + std::to_string(id) + " -o " + png.string() +
                           " --view " + view + " --width 400 --height 300");
    ASSERT_EQ(run.status, 0) << run.output;
    EXPECT_NE(run.output.find("version 1"), std::string::npos) << run.output;
    const cv::Mat image = cv::imread(png.string(), cv::IMREAD_COLOR);
    ASSERT_FALSE(image.empty()) << png;
    EXPECT_EQ(image.cols, 400);
    EXPECT_EQ(image.rows, 300);
    int blue = 0, red = 0;
    for (int y = 0; y < image.rows; ++y) {
      for (int x = 0; x < image.cols * 2 / 3; ++x) {  // the scene, left of the legend
        const cv::Vec3b p = image.at<cv::Vec3b>(y, x);  // BGR
        blue += p[0] > 120 && p[2] < 40 ? 1 : 0;
        red += p[2] > 120 && p[0] < 40 ? 1 : 0;
      }
    }
    // The floor is blue and the top of the post red (from above, only the post's top shows red).
    EXPECT_GT(blue, 100) << view;
    EXPECT_GT(red, 20) << view;
    EXPECT_FALSE(std::filesystem::exists(png.string() + ".part"));
  }

  // A perspective picture of the floor alone (cut below 0.5 m), without legend, at version 1.
  const std::filesystem::path floor = server_.dir() / "floor.png";
  const CliRun cut = Cli(server_url_ + " render --map " + std::to_string(id) + " -o " + floor.string() +
                         " --z-max 0.5 --perspective --no-legend --azimuth 10 --elevation 50 --version 1");
  ASSERT_EQ(cut.status, 0) << cut.output;
  const cv::Mat image = cv::imread(floor.string(), cv::IMREAD_COLOR);
  ASSERT_FALSE(image.empty());
  EXPECT_EQ(image.cols, 1200);
  EXPECT_EQ(image.rows, 900);
}

TEST_F(CliTest, RenderFailsCleanly) {
  const int64_t id = CreateMap("empty");
  const std::filesystem::path png = server_.dir() / "empty.png";
  const CliRun empty = Cli(server_url_ + " render --map " + std::to_string(id) + " -o " + png.string());
  EXPECT_EQ(empty.status, 1) << empty.output;
  EXPECT_NE(empty.output.find("no occupied voxels"), std::string::npos) << empty.output;
  EXPECT_FALSE(std::filesystem::exists(png));
  const CliRun unknown = Cli(server_url_ + " render --map 999 -o " + png.string());
  EXPECT_EQ(unknown.status, 1) << unknown.output;
  EXPECT_NE(unknown.output.find("HTTP 404 map_not_found"), std::string::npos) << unknown.output;
  EXPECT_EQ(Cli(server_url_ + " render --map 1 -o x.png --view side").status, 2);
  EXPECT_EQ(Cli(server_url_ + " render --map 1 -o x.png --width 5").status, 2);
  EXPECT_EQ(Cli(server_url_ + " render --map 1 -o x.png --elevation 100").status, 2);
  EXPECT_EQ(Cli(server_url_ + " render --map 1 -o x.png --z-min 2 --z-max 1").status, 2);
  EXPECT_EQ(Cli(server_url_ + " render --map 1").status, 2);
}

// ---- malformed input and failures -------------------------------------------------------------------

TEST_F(CliTest, InitialGuessMergeAndCompare) {
  const auto cube = MAPFUSE_REQUIRE_DATA("meshes-box/cube_cgal.off");
  const int64_t id = CreateMap("room", 0.1);
  const std::string map = " --map " + std::to_string(id);
  // A wall seen from the room's centre, so that the map has a recorded scan.
  json points = json::array();
  for (int i = 0; i < 20; ++i) points.push_back({0.05, 0.05 + 0.1 * i, 1.25});
  ASSERT_EQ(server_.Client().Post("/v1/maps/" + std::to_string(id) + "/scans",
                                  json{{"origin", {1.25, 1.25, 1.25}}, {"points", points}}.dump()).status, 200);

  const CliRun upload = Cli(server_url_ + " initial-guess upload " + cube.string() + map +
                                " --scale 1.25 --translation 1.263,1.277,1.261 --name 'cube room'",
                            /*stdout_only=*/true);
  ASSERT_EQ(upload.status, 0) << upload.output;
  const std::string ig = std::to_string(std::stoll(upload.output));
  const CliRun list = Cli(server_url_ + " initial-guess list" + map, true);
  EXPECT_EQ(list.status, 0);
  EXPECT_NE(list.output.find(ig + "\tcube room\tmesh\toff"), std::string::npos) << list.output;

  // Alignment to the measured wall: a probe (not applied) leaves the stored placement as it was.
  const CliRun align = Cli(server_url_ + " initial-guess align" + map + " --ig " + ig + " --method icp", true);
  ASSERT_EQ(align.status, 0) << align.output;
  const json aligned = json::parse(align.output);
  EXPECT_EQ(aligned["applied"], false);
  EXPECT_EQ(aligned["method"], "icp");
  EXPECT_EQ(aligned["target_points"], 20);  // the wall's 20 voxels
  const json stored = json::parse(server_.Client().Get("/v1/maps/" + std::to_string(id) + "/initial-guess/" + ig).body);
  EXPECT_EQ(stored["T_map_model"], aligned["T_map_model_before"]);

  const CliRun merge =
      Cli(server_url_ + " merge" + map + " --ig " + ig + " --strategy prior --enclosed free", /*stdout_only=*/true);
  ASSERT_EQ(merge.status, 0) << merge.output;
  EXPECT_EQ(std::stoll(merge.output), 2);  // the scan was version 1
  const json source = json::parse(server_.Client().Get("/v1/maps/" + std::to_string(id) + "/versions").body)["versions"][2]["source"];
  EXPECT_EQ(source["strategy"], "prior");
  EXPECT_EQ(source["enclosed"], "free");
  EXPECT_EQ(source["measurements"], 1);

  // Against itself a map is perfect; an empty map against it finds nothing.
  const CliRun self = Cli(server_url_ + " compare" + map + " --reference " + std::to_string(id) + " --json", true);
  ASSERT_EQ(self.status, 0) << self.output;
  const json q = json::parse(self.output);
  EXPECT_EQ(q["completeness"], 1.0);
  EXPECT_EQ(q["precision"], 1.0);
  EXPECT_TRUE(q["openings_preserved"].is_null());
  const int64_t empty = CreateMap("empty", 0.1);
  const CliRun none = Cli(server_url_ + " compare --map " + std::to_string(empty) + " --reference " +
                              std::to_string(id) + " --interior 0.5,0.5,0.5,2,2,2",
                          true);
  ASSERT_EQ(none.status, 0) << none.output;
  EXPECT_NE(none.output.find("completeness\t0\n"), std::string::npos) << none.output;
  EXPECT_NE(none.output.find("unknown_inside\t1\n"), std::string::npos) << none.output;
  // The previous version (the scan alone) against the merge: it is less complete.
  const CliRun past = Cli(server_url_ + " compare" + map + " --version 1 --reference " + std::to_string(id) + " --json", true);
  ASSERT_EQ(past.status, 0) << past.output;
  EXPECT_LT(json::parse(past.output)["completeness"].get<double>(), 0.2);

  // Errors are the server's, exit 1; bad usage exits 2.
  const CliRun bad = Cli(server_url_ + " merge" + map + " --ig " + ig + " --strategy iterative --sequence ig,slam");
  EXPECT_EQ(bad.status, 1);
  EXPECT_NE(bad.output.find("invalid_sequence"), std::string::npos) << bad.output;
  EXPECT_EQ(Cli(server_url_ + " compare" + map).status, 2);  // no --reference
  EXPECT_EQ(Cli(server_url_ + " initial-guess upload /nonexistent.stl" + map).status, 2);
}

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

// Issue 9: a server with --auth on; tokens made by `mapfused token create` on its database.
std::string MakeToken(const testing::ServerProcess& server, const std::string& name, const std::string& scope) {
  const std::string command = std::string(MAPFUSE_MAPFUSED_PATH) + " token create --name " + name + " --scope " +
                              scope + " --db " + server.db_path().string() + " 2>/dev/null";
  std::string out;
  FILE* pipe = popen(command.c_str(), "r");
  if (pipe == nullptr) return out;
  std::array<char, 256> buffer;
  size_t n;
  while ((n = fread(buffer.data(), 1, buffer.size(), pipe)) > 0) out.append(buffer.data(), n);
  pclose(pipe);
  while (!out.empty() && out.back() == '\n') out.pop_back();
  return out;
}

TEST(CliAuthTest, TokenFromFlagOrEnvironmentOnRequestsAndStreams) {
  const std::filesystem::path log = MAPFUSE_REQUIRE_DATA(kBreezyExp1);
  testing::ServerProcess server({"--auth", "on"});
  const std::string url = "--server http://127.0.0.1:" + std::to_string(server.port());
  const std::string writer = MakeToken(server, "robot", "map:write");
  const std::string reader = MakeToken(server, "viewer", "map:read");
  ASSERT_EQ(writer.rfind("mf_", 0), 0u);

  const CliRun refused = Cli(url + " maps list");
  EXPECT_EQ(refused.status, 1);
  EXPECT_NE(refused.output.find("unauthorized"), std::string::npos) << refused.output;

  CliRun created;
  for (int attempt = 0; attempt < 50; ++attempt) {  // the server picks up new tokens within a second
    created = Cli(url + " --token " + writer + " maps create lab --resolution 0.1", /*stdout_only=*/true);
    if (created.status == 0) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
  }
  ASSERT_EQ(created.status, 0) << created.output;
  const std::string id = created.output.substr(0, created.output.find('\n'));

  // MAPFUSE_TOKEN instead of --token (Cli() puts the binary first, so through the shell here).
  const std::string env_command = "MAPFUSE_TOKEN=" + reader + " " + std::string(MAPFUSE_CLI_PATH) + " " + url +
                                  " maps list 2>&1";
  std::string env_out;
  FILE* pipe = popen(env_command.c_str(), "r");
  ASSERT_NE(pipe, nullptr);
  std::array<char, 4096> buffer;
  size_t n;
  while ((n = fread(buffer.data(), 1, buffer.size(), pipe)) > 0) env_out.append(buffer.data(), n);
  EXPECT_EQ(WEXITSTATUS(pclose(pipe)), 0) << env_out;
  EXPECT_NE(env_out.find("lab"), std::string::npos) << env_out;

  // The stream upgrade carries the token too; a read-only token may not stream.
  const CliRun streamed =
      Cli(url + " replay breezy " + log.string() + " --map " + id + " --max-frames 20 --quiet --token " + writer);
  EXPECT_EQ(streamed.status, 0) << streamed.output;
  const CliRun denied =
      Cli(url + " replay breezy " + log.string() + " --map " + id + " --max-frames 20 --quiet --token " + reader);
  EXPECT_EQ(denied.status, 1) << denied.output;
  EXPECT_NE(denied.output.find("403"), std::string::npos) << denied.output;
}

}  // namespace
}  // namespace mapfuse::tools
