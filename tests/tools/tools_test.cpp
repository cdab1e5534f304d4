// Tests of mapfuse_tools: the mapfuse.v1 frame encoder (byte layout of docs/protocol.md), the TUM,
// CARMEN and BreezySLAM readers on the real data in shared/data, the replay's flow control against a
// scripted fake server, and malformed input.
#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <bit>
#include <chrono>
#include <cmath>
#include <cstring>
#include <deque>
#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <numbers>
#include <set>
#include <sstream>
#include <string>
#include <vector>

#include "mapfuse/tools/breezy.h"
#include "mapfuse/tools/carmen.h"
#include "mapfuse/tools/eval.h"
#include "mapfuse/tools/hello.h"
#include "mapfuse/tools/protocol.h"
#include "mapfuse/tools/replay.h"
#include "mapfuse/tools/text.h"
#include "mapfuse/tools/tum.h"
#include "testing/data_dir.h"

namespace mapfuse::tools {
namespace {

using nlohmann::json;

constexpr const char* kIntelLog = "carmen-corrected/intel-corrected.log.gz";
constexpr const char* kCsailLog = "carmen-corrected/csail-corrected.log.gz";
constexpr const char* kBreezyExp1 = "breezyslam-mines/exp1.dat";
constexpr const char* kTumDepth = "open3d-tum-frame/TUM_depth.png";
constexpr const char* kTumColor = "open3d-tum-frame/TUM_color.png";
constexpr const char* kPairDepth1 = "slambook2-rgbd/ch7_pair/1_depth.png";
constexpr const char* kPairDepth2 = "slambook2-rgbd/ch7_pair/2_depth.png";

constexpr size_t kIntelScans = 910;  // shared/data/carmen-corrected/SOURCE.md
constexpr size_t kIntelBeams = 180;
constexpr size_t kIntelOdom = 14541;
constexpr size_t kBreezyExp1Scans = 756;  // shared/data/breezyslam-mines/SOURCE.md
constexpr size_t kBreezyRanges = 682;

// ---- helpers ----------------------------------------------------------------------------------------

template <class T>
T Le(const std::string& bytes, size_t offset) {
  static_assert(std::is_trivially_copyable_v<T>);
  uint64_t raw = 0;
  for (size_t i = 0; i < sizeof(T); ++i)
    raw |= static_cast<uint64_t>(static_cast<uint8_t>(bytes[offset + i])) << (8 * i);
  if constexpr (sizeof(T) == 4) {
    return std::bit_cast<T>(static_cast<uint32_t>(raw));
  } else if constexpr (sizeof(T) == 8) {
    return std::bit_cast<T>(raw);
  } else if constexpr (sizeof(T) == 2) {
    return std::bit_cast<T>(static_cast<uint16_t>(raw));
  } else {
    return static_cast<T>(raw);
  }
}

// A fresh temporary directory per test, removed at the end.
class TempDir {
 public:
  TempDir() {
    const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
    path_ = std::filesystem::temp_directory_path() /
            ("mapfuse_tools_test_" + std::string(info->test_suite_name()) + "_" + info->name() + "_" +
             std::to_string(::getpid()));
    std::filesystem::remove_all(path_);
    std::filesystem::create_directories(path_);
  }
  ~TempDir() {
    std::error_code ec;
    std::filesystem::remove_all(path_, ec);
  }
  [[nodiscard]] const std::filesystem::path& path() const { return path_; }
  std::filesystem::path Write(const std::string& name, const std::string& text) const {
    const std::filesystem::path file = path_ / name;
    std::filesystem::create_directories(file.parent_path());
    std::ofstream(file, std::ios::binary) << text;
    return file;
  }

 private:
  std::filesystem::path path_;
};

template <class F>
std::string ErrorOf(F&& f) {
  try {
    f();
  } catch (const InputError& e) {
    return e.what();
  }
  return "(no InputError)";
}

// ---- frame encoder ----------------------------------------------------------------------------------

constexpr Pose7 kSomePose = {1.5, -2.25, 0.5, 0.0, 0.0, 0.38268343236508978, 0.92387953251128674};

TEST(FrameEncoderTest, HeaderFieldsAreLittleEndianAtTheirOffsets) {
  FrameMeta meta;
  meta.sensor_id = 0x0102;
  meta.seq = 0x1122334455667788ull;
  meta.stamp_ns = -5;
  meta.T_map_base = kSomePose;
  LaserScan scan;
  scan.ranges_m = {1.0f, 2.0f};
  const std::string m = EncodeLaserScan(meta, scan);

  ASSERT_EQ(m.size(), kFrameHeaderBytes + kPoseBlockBytes + 20 + 2 * 4);
  EXPECT_EQ(m.substr(0, 4), "MFS1");
  EXPECT_EQ(static_cast<uint8_t>(m[4]), 3);  // laser scan
  EXPECT_EQ(static_cast<uint8_t>(m[5]), 1);  // pose block follows
  EXPECT_EQ(static_cast<uint8_t>(m[6]), 0x02);
  EXPECT_EQ(static_cast<uint8_t>(m[7]), 0x01);
  EXPECT_EQ(static_cast<uint8_t>(m[8]), 0x88);
  EXPECT_EQ(static_cast<uint8_t>(m[15]), 0x11);
  EXPECT_EQ(Le<int64_t>(m, 16), -5);
  EXPECT_EQ(Le<uint32_t>(m, 24), 56u + 20u + 8u);  // pose block included
  EXPECT_EQ(Le<uint32_t>(m, 28), 0u);
  for (size_t i = 0; i < 7; ++i) EXPECT_EQ(Le<double>(m, 32 + 8 * i), kSomePose[i]) << i;
}

TEST(FrameEncoderTest, NoPoseBlockWithoutAPose) {
  FrameMeta meta;
  meta.seq = 1;
  const std::string m = EncodeOdometry(meta, PlanarPose{1, 2, 0.5});
  EXPECT_EQ(static_cast<uint8_t>(m[4]), 4);
  EXPECT_EQ(static_cast<uint8_t>(m[5]), 0);
  EXPECT_EQ(Le<uint32_t>(m, 24), m.size() - kFrameHeaderBytes);
}

TEST(FrameEncoderTest, DepthImagePayload) {
  FrameMeta meta;
  meta.T_map_base = kIdentityPose7;
  DepthImage image;
  image.width = 640;
  image.height = 480;
  image.encoding = DepthEncoding::kPng16;
  image.depth_scale = 5000;
  image.data = "\x89PNG-bytes";
  const std::string m = EncodeDepthImage(meta, image);
  const size_t p = kFrameHeaderBytes + kPoseBlockBytes;
  ASSERT_EQ(m.size(), p + 12 + image.data.size());
  EXPECT_EQ(static_cast<uint8_t>(m[4]), 1);
  EXPECT_EQ(Le<uint16_t>(m, p), 640);
  EXPECT_EQ(Le<uint16_t>(m, p + 2), 480);
  EXPECT_EQ(static_cast<uint8_t>(m[p + 4]), 2);
  EXPECT_EQ(m.substr(p + 5, 3), std::string(3, '\0'));
  EXPECT_EQ(Le<float>(m, p + 8), 5000.0f);
  EXPECT_EQ(m.substr(p + 12), image.data);
}

TEST(FrameEncoderTest, ColorImagePayload) {
  const std::string m = EncodeColorImage(FrameMeta{}, ColorEncoding::kJpeg, "\xff\xd8jpeg");
  EXPECT_EQ(static_cast<uint8_t>(m[4]), 2);
  EXPECT_EQ(static_cast<uint8_t>(m[32]), 2);
  EXPECT_EQ(m.substr(33, 3), std::string(3, '\0'));
  EXPECT_EQ(m.substr(36), "\xff\xd8jpeg");
}

TEST(FrameEncoderTest, LaserScanPayload) {
  LaserScan scan;
  scan.angle_min_rad = -1.5f;
  scan.angle_increment_rad = 0.25f;
  scan.range_min_m = 0.1f;
  scan.range_max_m = 30.0f;
  scan.ranges_m = {1.0f, 0.0f, 31.5f};
  const std::string m = EncodeLaserScan(FrameMeta{}, scan);
  const size_t p = kFrameHeaderBytes;
  ASSERT_EQ(m.size(), p + 20 + 12);
  EXPECT_EQ(Le<float>(m, p), -1.5f);
  EXPECT_EQ(Le<float>(m, p + 4), 0.25f);
  EXPECT_EQ(Le<float>(m, p + 8), 0.1f);
  EXPECT_EQ(Le<float>(m, p + 12), 30.0f);
  EXPECT_EQ(Le<uint32_t>(m, p + 16), 3u);
  EXPECT_EQ(Le<float>(m, p + 20), 1.0f);
  EXPECT_EQ(Le<float>(m, p + 24), 0.0f);
  EXPECT_EQ(Le<float>(m, p + 28), 31.5f);
}

TEST(FrameEncoderTest, PlanarAndFullOdometryPayloads) {
  const std::string planar = EncodeOdometry(FrameMeta{}, PlanarPose{1.25, -3.5, 0.75});
  ASSERT_EQ(planar.size(), kFrameHeaderBytes + 8 + 24);
  EXPECT_EQ(static_cast<uint8_t>(planar[32]), 0);
  EXPECT_EQ(planar.substr(33, 7), std::string(7, '\0'));
  EXPECT_EQ(Le<double>(planar, 40), 1.25);
  EXPECT_EQ(Le<double>(planar, 48), -3.5);
  EXPECT_EQ(Le<double>(planar, 56), 0.75);

  const std::string full = EncodeOdometry(FrameMeta{}, kSomePose);
  ASSERT_EQ(full.size(), kFrameHeaderBytes + 8 + 56);
  EXPECT_EQ(static_cast<uint8_t>(full[32]), 1);
  for (size_t i = 0; i < 7; ++i) EXPECT_EQ(Le<double>(full, 40 + 8 * i), kSomePose[i]);
}

TEST(FrameEncoderTest, PointCloudPayloadMatchesTheProtocolExample) {
  // docs/protocol.md: MFS1 | 05 | 01 | 0000 | seq 1 | stamp | len 56+8+12 | 0 | pose | count 1 | 0 | 1.0 0.0
  // 0.0
  FrameMeta meta;
  meta.seq = 1;
  meta.stamp_ns = 42;
  meta.T_map_base = kIdentityPose7;
  const std::string m = EncodePointCloud(meta, {{1.0f, 0.0f, 0.0f}});
  ASSERT_EQ(m.size(), 32u + 56 + 8 + 12);
  EXPECT_EQ(static_cast<uint8_t>(m[4]), 5);
  EXPECT_EQ(static_cast<uint8_t>(m[5]), 1);
  EXPECT_EQ(Le<uint16_t>(m, 6), 0);
  EXPECT_EQ(Le<uint64_t>(m, 8), 1u);
  EXPECT_EQ(Le<uint32_t>(m, 24), 56u + 8 + 12);
  EXPECT_EQ(Le<double>(m, 32 + 48), 1.0);  // qw
  EXPECT_EQ(Le<uint32_t>(m, 88), 1u);
  EXPECT_EQ(Le<uint32_t>(m, 92), 0u);
  EXPECT_EQ(Le<float>(m, 96), 1.0f);
  EXPECT_EQ(Le<float>(m, 100), 0.0f);
  EXPECT_EQ(Le<float>(m, 104), 0.0f);
}

TEST(FrameEncoderTest, IntrinsicsPayload) {
  const Intrinsics k{520.9, 521.0, 325.1, 249.7, 640, 480};
  const std::string m = EncodeIntrinsics(FrameMeta{}, k);
  ASSERT_EQ(m.size(), kFrameHeaderBytes + 40);
  EXPECT_EQ(static_cast<uint8_t>(m[4]), 6);
  EXPECT_EQ(Le<double>(m, 32), 520.9);
  EXPECT_EQ(Le<double>(m, 40), 521.0);
  EXPECT_EQ(Le<double>(m, 48), 325.1);
  EXPECT_EQ(Le<double>(m, 56), 249.7);
  EXPECT_EQ(Le<uint32_t>(m, 64), 640u);
  EXPECT_EQ(Le<uint32_t>(m, 68), 480u);
}

TEST(FrameEncoderTest, SetSequenceRewritesOnlyTheSequence) {
  FrameMeta meta;
  meta.seq = 7;
  meta.stamp_ns = 123456789;
  std::string m = EncodeOdometry(meta, PlanarPose{});
  const std::string before = m;
  SetSequence(m, 0xabcdefull);
  const std::optional<DecodedHeader> h = DecodeHeader(m);
  ASSERT_TRUE(h);
  EXPECT_EQ(h->seq, 0xabcdefull);
  EXPECT_EQ(h->stamp_ns, 123456789);
  EXPECT_EQ(m.substr(0, 8), before.substr(0, 8));
  EXPECT_EQ(m.substr(16), before.substr(16));
}

TEST(FrameEncoderTest, PlanarPoseIsARotationAboutZ) {
  const Pose7 p = PlanarPose7(1, 2, std::numbers::pi / 2);
  EXPECT_DOUBLE_EQ(p[0], 1);
  EXPECT_DOUBLE_EQ(p[1], 2);
  EXPECT_DOUBLE_EQ(p[2], 0);
  EXPECT_DOUBLE_EQ(p[5], std::sqrt(0.5));
  EXPECT_DOUBLE_EQ(p[6], std::sqrt(0.5));
}

TEST(HelloTest, CarriesSensorsFiltersCommitAndQueue) {
  TumReplayOptions options;
  const Intrinsics k{525, 525, 319.5, 239.5, 640, 480};
  SessionConfig config = TumSession(options, k);
  config.voxel_grid_leaf_m = 0.05;
  config.commit_every_frames = 5;
  config.queue_max_frames = 32;
  const json hello = json::parse(BuildHello(config));
  EXPECT_EQ(hello["op"], "hello");
  EXPECT_EQ(hello["protocol"], 1);
  EXPECT_EQ(hello["pose_source"], "client");
  EXPECT_FALSE(hello.contains("T_map_odom"));
  ASSERT_EQ(hello["sensors"].size(), 1u);
  EXPECT_EQ(hello["sensors"][0]["type"], "depth");
  EXPECT_EQ(hello["sensors"][0]["T_base_sensor"], json::parse("[0,0,0,0,0,0,1]"));
  EXPECT_EQ(hello["sensors"][0]["intrinsics"]["width"], 640);
  EXPECT_EQ(hello["sensors"][0]["intrinsics"]["cx"], 319.5);
  EXPECT_EQ(hello["filters"]["voxel_grid"]["leaf_size_m"], 0.05);
  EXPECT_EQ(hello["commit"]["every_frames"], 5);
  EXPECT_EQ(hello["queue"]["max_frames"], 32);

  SessionConfig rbpf = BreezySession();
  rbpf.pose_source = PoseSource::kRbpf;
  rbpf.rbpf_particles = 12;
  rbpf.rbpf_options_json = R"({"match_gate_sigma": 20, "motion": {"alpha1": 0.05}})";
  const json with_options = json::parse(BuildHello(rbpf));
  EXPECT_EQ(with_options["pose_source"],
            json::parse(R"({"kind":"rbpf","particles":12,"seed":1,"match_gate_sigma":20,"motion":{"alpha1":0.05}})"));

  const json odometry = json::parse(BuildHello(BreezySession()));
  EXPECT_EQ(odometry["pose_source"], "odometry");
  EXPECT_EQ(odometry["T_map_odom"], json::parse("[0,0,0,0,0,0,1]"));
  EXPECT_EQ(odometry["sensors"][0]["T_base_sensor"][0], 0.145);
  EXPECT_EQ(odometry["sensors"][0]["max_range_m"], 4.0);
}

// ---- text -------------------------------------------------------------------------------------------

TEST(TextTest, SecondsToNanosecondsIsExactForDecimals) {
  EXPECT_EQ(ParseSecondsToNs("1305031102.175304"), 1305031102175304000);
  EXPECT_EQ(ParseSecondsToNs("32.9068"), 32906800000);
  EXPECT_EQ(ParseSecondsToNs("0"), 0);
  EXPECT_EQ(ParseSecondsToNs("-0.5"), -500000000);
  EXPECT_EQ(ParseSecondsToNs("1.13486e+09"), 1134860000000000000);
  EXPECT_EQ(ParseSecondsToNs("pippo"), std::nullopt);
  EXPECT_EQ(ParseSecondsToNs("1.2.3"), std::nullopt);
  EXPECT_EQ(ParseSecondsToNs(""), std::nullopt);
}

TEST(TextTest, Vec3AndServerUrl) {
  EXPECT_EQ(ParseVec3("0.5,-1e-3,2"), (std::array<double, 3>{0.5, -1e-3, 2}));
  const ServerAddress a = ParseServerUrl("http://127.0.0.1:8080");
  EXPECT_EQ(a.host, "127.0.0.1");
  EXPECT_EQ(a.port, "8080");
  EXPECT_EQ(a.base_path, "");
  const ServerAddress b = ParseServerUrl("http://maps.local/mapfuse/");
  EXPECT_EQ(b.host, "maps.local");
  EXPECT_EQ(b.port, "80");
  EXPECT_EQ(b.base_path, "/mapfuse");
}

// ---- CARMEN -----------------------------------------------------------------------------------------

TEST(CarmenTest, IntelLogHas910ScansOf180Beams) {
  const std::filesystem::path path = MAPFUSE_REQUIRE_DATA(kIntelLog);
  const CarmenLog log = ReadCarmenLog(path);
  EXPECT_EQ(log.laser_count, kIntelScans);
  EXPECT_EQ(log.odom_count, kIntelOdom);
  EXPECT_EQ(log.skipped_tags.at("NEFF"), kIntelScans);
  EXPECT_EQ(log.skipped_tags.at("PARAM"), 2u);
  size_t lasers = 0;
  for (const CarmenMessage& m : log.messages) {
    if (m.kind != CarmenMessage::Kind::kLaser) continue;
    ++lasers;
    EXPECT_EQ(m.laser.ranges_m.size(), kIntelBeams) << "line " << m.laser.line;
  }
  EXPECT_EQ(lasers, kIntelScans);
  EXPECT_TRUE(LogStampsUsable(log));
}

TEST(CarmenTest, CsailStampsWithSixDigitsAreUnusable) {
  const std::filesystem::path path = MAPFUSE_REQUIRE_DATA(kCsailLog);
  const CarmenLog log = ReadCarmenLog(path);
  EXPECT_FALSE(LogStampsUsable(log));
  const CarmenFrames frames = BuildCarmenFrames(log, CarmenReplayOptions{});
  EXPECT_FALSE(frames.log_stamps);
  ASSERT_GE(frames.frames.size(), 2u);
  EXPECT_EQ(frames.frames[0].stamp_ns, 0);
  EXPECT_EQ(frames.frames[1].stamp_ns, 100'000'000);  // 0.1 s per message
}

TEST(CarmenTest, BeamGeometrySpans180Degrees) {
  constexpr double kPi = std::numbers::pi;
  EXPECT_DOUBLE_EQ(CarmenBeamGeometry(180).angle_min_rad, -kPi / 2);
  EXPECT_DOUBLE_EQ(CarmenBeamGeometry(180).angle_increment_rad, kPi / 180);
  EXPECT_DOUBLE_EQ(CarmenBeamGeometry(181).angle_increment_rad, kPi / 180);
  EXPECT_DOUBLE_EQ(CarmenBeamGeometry(360).angle_increment_rad, kPi / 360);
  EXPECT_DOUBLE_EQ(CarmenBeamGeometry(361).angle_increment_rad, kPi / 360);
}

TEST(CarmenTest, ClientFramesCarryTheScanPose) {
  const std::filesystem::path path = MAPFUSE_REQUIRE_DATA(kIntelLog);
  const CarmenLog log = ReadCarmenLog(path);
  const CarmenFrames frames = BuildCarmenFrames(log, CarmenReplayOptions{});
  EXPECT_TRUE(frames.log_stamps);
  ASSERT_EQ(frames.frames.size(), kIntelScans);  // no odometry frames with client poses
  EXPECT_EQ(frames.scans, kIntelScans);

  const CarmenLaser* first = nullptr;
  for (const CarmenMessage& m : log.messages) {
    if (m.kind == CarmenMessage::Kind::kLaser) {
      first = &m.laser;
      break;
    }
  }
  ASSERT_NE(first, nullptr);
  const std::string& bytes = frames.frames[0].bytes;
  const std::optional<DecodedHeader> h = DecodeHeader(bytes);
  ASSERT_TRUE(h);
  EXPECT_EQ(h->type, FrameType::kLaserScan);
  EXPECT_EQ(h->flags, 1);
  EXPECT_EQ(h->stamp_ns, 32906800000);  // the first FLASER's logger stamp, 32.9068 s
  const Pose7 expected = PlanarPose7(first->x_m, first->y_m, first->theta_rad);
  for (size_t i = 0; i < 7; ++i) EXPECT_DOUBLE_EQ(Le<double>(bytes, 32 + 8 * i), expected[i]);
  const size_t p = kFrameHeaderBytes + kPoseBlockBytes;
  EXPECT_FLOAT_EQ(Le<float>(bytes, p), static_cast<float>(-std::numbers::pi / 2));
  EXPECT_FLOAT_EQ(Le<float>(bytes, p + 12), 30.0f);
  EXPECT_EQ(Le<uint32_t>(bytes, p + 16), kIntelBeams);
  EXPECT_EQ(Le<float>(bytes, p + 20), first->ranges_m[0]);
}

TEST(CarmenTest, MissesBecomeNoReturnWhenAsked) {
  const std::filesystem::path path = MAPFUSE_REQUIRE_DATA(kIntelLog);
  const CarmenLog log = ReadCarmenLog(path);
  CarmenReplayOptions options;
  options.misses_are_free = false;
  const CarmenFrames free_misses = BuildCarmenFrames(log, CarmenReplayOptions{});
  const CarmenFrames no_return = BuildCarmenFrames(log, options);
  ASSERT_EQ(free_misses.frames.size(), no_return.frames.size());
  const size_t p = kFrameHeaderBytes + kPoseBlockBytes + 20;
  size_t misses = 0;
  for (size_t f = 0; f < free_misses.frames.size(); ++f) {
    for (size_t b = 0; b < kIntelBeams; ++b) {
      const float a = Le<float>(free_misses.frames[f].bytes, p + 4 * b);
      const float c = Le<float>(no_return.frames[f].bytes, p + 4 * b);
      if (a >= 30.0f) {
        ++misses;
        ASSERT_EQ(c, 0.0f);  // below range_min: no return
      } else {
        ASSERT_EQ(c, a);
      }
    }
  }
  EXPECT_GT(misses, 100u);  // the log has max-range readings to begin with
}

TEST(CarmenTest, OdometryFramesNeverGoBackAndCoverEveryScan) {
  const std::filesystem::path path = MAPFUSE_REQUIRE_DATA(kIntelLog);
  CarmenReplayOptions options;
  options.pose_source = PoseSource::kOdometry;
  const CarmenFrames frames = BuildCarmenFrames(ReadCarmenLog(path), options);
  EXPECT_EQ(frames.scans, kIntelScans);
  EXPECT_GT(frames.odometry, kIntelOdom / 2);
  EXPECT_GT(frames.dropped_odometry, 0u);  // the stamp-0 ODOM lines after each FLASER
  int64_t last_odometry = INT64_MIN;
  std::vector<int64_t> scan_stamps;
  for (const OutgoingFrame& f : frames.frames) {
    const std::optional<DecodedHeader> h = DecodeHeader(f.bytes);
    ASSERT_TRUE(h);
    if (f.type == FrameType::kOdometry) {
      EXPECT_GE(h->stamp_ns, last_odometry);
      last_odometry = h->stamp_ns;
    } else {
      EXPECT_EQ(h->flags, 0) << "no pose block with pose_source odometry";
      scan_stamps.push_back(h->stamp_ns);
    }
  }
  for (int64_t stamp : scan_stamps) EXPECT_LE(stamp, last_odometry);
}

// ---- BreezySLAM -------------------------------------------------------------------------------------

TEST(BreezyTest, Exp1Has756ScansOf682Ranges) {
  const std::filesystem::path path = MAPFUSE_REQUIRE_DATA(kBreezyExp1);
  const std::vector<BreezyRecord> records = ReadBreezyLog(path);
  ASSERT_EQ(records.size(), kBreezyExp1Scans);
  for (const BreezyRecord& r : records) EXPECT_EQ(r.ranges_mm.size(), kBreezyRanges);
  EXPECT_EQ(records.front().stamp_us, 212387282);
  EXPECT_EQ(records.back().stamp_us, 287007421);
  EXPECT_EQ(records.front().left_ticks, 29221);
  EXPECT_EQ(records.front().right_ticks, 25178);

  const std::vector<OutgoingFrame> frames = BuildBreezyFrames(records);
  ASSERT_EQ(frames.size(), 2 * kBreezyExp1Scans);
  EXPECT_EQ(frames[0].type, FrameType::kOdometry);
  EXPECT_EQ(frames[1].type, FrameType::kLaserScan);
  EXPECT_EQ(DecodeHeader(frames[1].bytes)->stamp_ns, 212387282000);
  EXPECT_EQ(Le<uint32_t>(frames[1].bytes, kFrameHeaderBytes + 16), kBreezyRanges);

  // The final heading depends only on the tick totals: r/half_axle · (ΔR − ΔL) · π/2000, with
  // ΔR − ΔL = (210289 − 25178) − (211786 − 29221) = 2546 ticks.
  const std::vector<PlanarPose> odometry = BreezyOdometry(records);
  const double heading_rad = 0.077 / 0.165 * 2546 * std::numbers::pi / 2000;
  EXPECT_NEAR(odometry.back().theta_rad, std::remainder(heading_rad, 2 * std::numbers::pi), 1e-9);
  // The path is at least the net wheel travel r · (ΔL + ΔR) · π/2000 = 44.5 m, with no jumps.
  double path_m = 0;
  for (size_t i = 1; i < odometry.size(); ++i) {
    const double step =
        std::hypot(odometry[i].x_m - odometry[i - 1].x_m, odometry[i].y_m - odometry[i - 1].y_m);
    EXPECT_LT(step, 0.5) << "record " << i;
    path_m += step;
  }
  EXPECT_GT(path_m, 0.077 * (182565 + 185111) * std::numbers::pi / 2000 - 1e-6);
  EXPECT_LT(path_m, 50);
}

TEST(BreezyTest, WheelOdometryFollowsTheMinesRover) {
  // 2000 ticks = 180° of wheel = π rad, so both wheels forward 2000 ticks: r·(π + π) straight ahead.
  BreezyRecord a, b, c;
  a.stamp_us = 0;
  b.stamp_us = 100000;
  b.left_ticks = b.right_ticks = 2000;
  c.stamp_us = 200000;
  c.left_ticks = 2000 - 1000;
  c.right_ticks = 2000 + 1000;
  const std::vector<PlanarPose> poses = BreezyOdometry({a, b, c});
  ASSERT_EQ(poses.size(), 3u);
  EXPECT_DOUBLE_EQ(poses[0].x_m, 0);
  EXPECT_NEAR(poses[1].x_m, 0.077 * 2 * std::numbers::pi, 1e-12);
  EXPECT_NEAR(poses[1].y_m, 0, 1e-12);
  EXPECT_NEAR(poses[1].theta_rad, 0, 1e-12);
  // Turning on the spot: Δθ = r/half_axle · (π/2 − (−π/2)).
  EXPECT_NEAR(poses[2].x_m, poses[1].x_m, 1e-12);
  EXPECT_NEAR(poses[2].theta_rad, 0.077 / 0.165 * std::numbers::pi, 1e-12);
}

TEST(BreezyTest, ScanAnglesMissesAndMargins) {
  BreezyRecord r;
  r.ranges_mm.assign(kBreezyRanges, 1000);
  r.ranges_mm[0] = 1500;  // in the 70-beam margin: the rover itself, no return
  r.ranges_mm[100] = 0;   // no detection → a free ray of 4 m
  r.ranges_mm[101] = 7;   // an URG error code → no return
  r.ranges_mm[102] = 2229;
  r.ranges_mm[681 - 69] = 1500;  // in the far margin
  r.ranges_mm[681 - 70] = 1500;  // just outside it
  const LaserScan scan = BreezyScan(r);
  EXPECT_FLOAT_EQ(scan.angle_min_rad, static_cast<float>(-2 * std::numbers::pi / 3));
  EXPECT_NEAR(scan.angle_min_rad + 681 * scan.angle_increment_rad, 2 * std::numbers::pi / 3, 1e-5);
  EXPECT_FLOAT_EQ(scan.range_max_m, 4.0f);
  ASSERT_EQ(scan.ranges_m.size(), kBreezyRanges);
  EXPECT_LT(scan.ranges_m[0], scan.range_min_m);
  EXPECT_FLOAT_EQ(scan.ranges_m[70], 1.0f);
  EXPECT_FLOAT_EQ(scan.ranges_m[100], 4.0f);
  EXPECT_LT(scan.ranges_m[101], scan.range_min_m);
  EXPECT_FLOAT_EQ(scan.ranges_m[102], 2.229f);
  EXPECT_LT(scan.ranges_m[681 - 69], scan.range_min_m);
  EXPECT_FLOAT_EQ(scan.ranges_m[681 - 70], 1.5f);

  BreezyModel no_return;
  no_return.zero_is_miss = false;
  EXPECT_LT(BreezyScan(r, no_return).ranges_m[100], scan.range_min_m);

  // --beam-order cw: range 0 at +120°, the same ranges walking clockwise.
  BreezyModel clockwise;
  clockwise.clockwise = true;
  const LaserScan cw = BreezyScan(r, clockwise);
  EXPECT_FLOAT_EQ(cw.angle_min_rad, -scan.angle_min_rad);
  EXPECT_FLOAT_EQ(cw.angle_increment_rad, -scan.angle_increment_rad);
  EXPECT_EQ(cw.ranges_m, scan.ranges_m);
}

// ---- grid entropy -----------------------------------------------------------------------------------

TEST(GridEntropyTest, BitsPerKnownCell) {
  // p = 0.5: 1 bit; 0 and 1: 0 bits; 0.7: 0.881291 bits; unknown cells do not count.
  const GridEntropy e = ComputeGridEntropy({-1, 50, 0, 100, 70, -1});
  EXPECT_EQ(e.known_cells, 4u);
  EXPECT_EQ(e.occupied_cells, 2u);
  EXPECT_NEAR(e.sum_bits, 1.0 + 0.8812908992306927, 1e-12);
  EXPECT_NEAR(e.mean_bits, (1.0 + 0.8812908992306927) / 4, 1e-12);
  EXPECT_FALSE(e.trinary);
  const GridEntropy t = ComputeGridEntropy({0, 100, -1});
  EXPECT_TRUE(t.trinary);
  EXPECT_EQ(t.sum_bits, 0.0);
  EXPECT_EQ(ComputeGridEntropy({-1, -1}).mean_bits, 0.0);
  EXPECT_NE(ErrorOf([] { (void)ComputeGridEntropy({101}); }).find("outside -1..100"), std::string::npos);
}

TEST(GridEntropyTest, ReadsTheServersGridJsonAndRefusesOthers) {
  EXPECT_EQ(ReadGridJson(R"({"width":2,"height":1,"resolution_m":0.05,"data":[-1,70]})", "g"), (std::vector<int>{-1, 70}));
  EXPECT_EQ(ReadGridJson(R"({"width":0,"height":0,"data":[]})", "g"), std::vector<int>{});
  EXPECT_NE(ErrorOf([] { (void)ReadGridJson("[1,2]", "g.json"); }).find("g.json: not a JSON object"), std::string::npos);
  EXPECT_NE(ErrorOf([] { (void)ReadGridJson("{", "g"); }).find("not a JSON object"), std::string::npos);
  EXPECT_NE(ErrorOf([] { (void)ReadGridJson(R"({"width":2,"data":[1,2]})", "g"); }).find("not a grid"), std::string::npos);
  EXPECT_NE(ErrorOf([] { (void)ReadGridJson(R"({"width":1,"height":1,"data":[1,2]})", "g"); }).find("not width x height"),
            std::string::npos);
  // width x height overflowing 64 bits must not pass as a match.
  EXPECT_NE(ErrorOf([] { (void)ReadGridJson(R"({"width":4294967296,"height":4294967296,"data":[]})", "g"); })
                .find("fewer than width x height"),
            std::string::npos);
  EXPECT_NE(ErrorOf([] { (void)ReadGridJson(R"({"width":1,"height":1,"data":[1.5]})", "g"); }).find("not an integer"),
            std::string::npos);
  EXPECT_NE(ErrorOf([] { (void)ReadGridJson(R"({"width":1,"height":1,"data":[-2]})", "g"); }).find("outside -1..100"),
            std::string::npos);
}

// ---- TUM --------------------------------------------------------------------------------------------

// A sequence folder with three depth images (one before the trajectory), two colour images and three
// poses: identity at t=1, (1,2,3) rotated 90° about z at t=1.5, the same at t=2.
class TumFolderTest : public ::testing::Test {
 protected:
  void SetUp() override {
    const std::filesystem::path depth0 = MAPFUSE_REQUIRE_DATA(kTumDepth);
    const std::filesystem::path depth1 = MAPFUSE_REQUIRE_DATA(kPairDepth1);
    const std::filesystem::path depth2 = MAPFUSE_REQUIRE_DATA(kPairDepth2);
    const std::filesystem::path color = MAPFUSE_REQUIRE_DATA(kTumColor);
    std::filesystem::create_directories(dir_.path() / "depth");
    std::filesystem::create_directories(dir_.path() / "rgb");
    std::filesystem::copy_file(depth0, dir_.path() / "depth/0.9.png");
    std::filesystem::copy_file(depth1, dir_.path() / "depth/1.25.png");
    std::filesystem::copy_file(depth2, dir_.path() / "depth/2.0.png");
    std::filesystem::copy_file(color, dir_.path() / "rgb/1.26.png");
    dir_.Write("depth.txt",
               "# depth maps\n# file: 'test'\n# timestamp filename\n"
               "0.900000 depth/0.9.png\n1.250000 depth/1.25.png\n2.000000 depth/2.0.png\n");
    dir_.Write("rgb.txt", "# color images\n1.260000 rgb/1.26.png\n1.900000 rgb/1.9.png\n");
    dir_.Write("groundtruth.txt",
               "# ground truth trajectory\n# timestamp tx ty tz qx qy qz qw\n"
               "1.0000 0 0 0 0 0 0 1\n"
               "1.5000 1 2 3 0 0 0.7071067811865476 0.7071067811865476\n"
               "2.0000 1 2 3 0 0 0.7071067811865476 0.7071067811865476\n");
  }

  TempDir dir_;
};

TEST_F(TumFolderTest, AssociatesDepthImagesWithInterpolatedPoses) {
  const TumAssociation a = AssociateTum(dir_.path());
  EXPECT_EQ(a.depth_images, 3u);
  EXPECT_EQ(a.without_pose, 1u);  // 0.9 s is before the trajectory
  ASSERT_EQ(a.frames.size(), 2u);

  const TumFrame& mid = a.frames[0];
  EXPECT_EQ(mid.stamp_ns, 1'250'000'000);
  EXPECT_EQ(mid.depth_path, dir_.path() / "depth/1.25.png");
  // Half way: translation (0.5, 1, 1.5); rotation 45° about z.
  EXPECT_NEAR(mid.T_map_camera[0], 0.5, 1e-12);
  EXPECT_NEAR(mid.T_map_camera[1], 1.0, 1e-12);
  EXPECT_NEAR(mid.T_map_camera[2], 1.5, 1e-12);
  EXPECT_NEAR(mid.T_map_camera[3], 0, 1e-12);
  EXPECT_NEAR(mid.T_map_camera[4], 0, 1e-12);
  EXPECT_NEAR(mid.T_map_camera[5], std::sin(std::numbers::pi / 8), 1e-12);
  EXPECT_NEAR(mid.T_map_camera[6], std::cos(std::numbers::pi / 8), 1e-12);
  ASSERT_TRUE(mid.color_path);  // 1.26 s is within 0.02 s
  EXPECT_EQ(*mid.color_path, dir_.path() / "rgb/1.26.png");

  const TumFrame& last = a.frames[1];
  EXPECT_EQ(last.stamp_ns, 2'000'000'000);
  EXPECT_NEAR(last.T_map_camera[0], 1, 1e-12);
  EXPECT_NEAR(last.T_map_camera[5], std::sqrt(0.5), 1e-12);
  EXPECT_FALSE(last.color_path);  // 1.9 s is 0.1 s away
}

TEST_F(TumFolderTest, ExactStampTakesThatPoseAndGapsAreSkipped) {
  const std::vector<TumPose> trajectory = ReadTumTrajectory(dir_.path() / "groundtruth.txt");
  ASSERT_EQ(trajectory.size(), 3u);
  const std::optional<Pose7> at_start = InterpolatePose(trajectory, 1'000'000'000, 0.5);
  ASSERT_TRUE(at_start);
  EXPECT_EQ(*at_start, kIdentityPose7);
  EXPECT_FALSE(InterpolatePose(trajectory, 2'000'000'001, 0.5));  // after the last pose
  EXPECT_FALSE(InterpolatePose(trajectory, 1'250'000'000, 0.4));  // poses 0.5 s apart: a gap
}

TEST_F(TumFolderTest, FrameSourceSendsThePngBytesUnchangedWithThePose) {
  const TumAssociation a = AssociateTum(dir_.path());
  TumReplayOptions options;
  options.send_color = true;
  const std::vector<TumFrame> frames = SelectTumFrames(a, options);
  const DepthImage first = LoadDepthPng(frames[0].depth_path, options.depth_scale);
  EXPECT_EQ(first.width, 640);
  EXPECT_EQ(first.height, 480);
  EXPECT_EQ(first.data, ReadFileBytes(frames[0].depth_path));
  Intrinsics k = options.intrinsics;
  k.width = first.width;
  k.height = first.height;

  std::ostringstream warnings;
  FrameSource source = TumFrameSource(frames, options, k, warnings);
  const std::optional<OutgoingFrame> depth = source();
  ASSERT_TRUE(depth);
  EXPECT_EQ(depth->type, FrameType::kDepthImage);
  const std::optional<DecodedHeader> h = DecodeHeader(depth->bytes);
  ASSERT_TRUE(h);
  EXPECT_EQ(h->flags, 1);
  EXPECT_EQ(h->sensor_id, 0);
  EXPECT_EQ(h->stamp_ns, 1'250'000'000);
  for (size_t i = 0; i < 7; ++i) EXPECT_EQ(Le<double>(depth->bytes, 32 + 8 * i), frames[0].T_map_camera[i]);
  const size_t p = kFrameHeaderBytes + kPoseBlockBytes;
  EXPECT_EQ(Le<uint16_t>(depth->bytes, p), 640);
  EXPECT_EQ(static_cast<uint8_t>(depth->bytes[p + 4]), 2);  // PNG
  EXPECT_EQ(Le<float>(depth->bytes, p + 8), 5000.0f);
  EXPECT_EQ(depth->bytes.substr(p + 12), first.data);

  const std::optional<OutgoingFrame> color = source();
  ASSERT_TRUE(color);
  EXPECT_EQ(color->type, FrameType::kColorImage);
  EXPECT_EQ(DecodeHeader(color->bytes)->sensor_id, 1);

  const std::optional<OutgoingFrame> second = source();
  ASSERT_TRUE(second);
  EXPECT_EQ(second->type, FrameType::kDepthImage);
  EXPECT_FALSE(source());
  EXPECT_EQ(warnings.str(), "");

  const json hello = json::parse(BuildHello(TumSession(options, k)));
  EXPECT_EQ(hello["sensors"][0]["intrinsics"]["fx"], 525.0);
  EXPECT_EQ(hello["sensors"][0]["intrinsics"]["cy"], 239.5);
  EXPECT_EQ(hello["sensors"][1]["type"], "color");
}

TEST_F(TumFolderTest, StrideAndMaxFrames) {
  const TumAssociation a = AssociateTum(dir_.path());
  TumReplayOptions options;
  options.stride = 2;
  EXPECT_EQ(SelectTumFrames(a, options).size(), 1u);
  options.stride = 1;
  options.max_frames = 1;
  EXPECT_EQ(SelectTumFrames(a, options).size(), 1u);
}

// ---- replay flow control against a scripted fake server ---------------------------------------------

// A server in a box: answers hello, acks binary frames after a delay of a few Receive() calls (so the
// window fills), and follows a script of per-sequence answers.
class FakeServer final : public StreamTransport {
 public:
  std::map<uint64_t, std::string> once;  // seq → error code for its first arrival ("drop": no answer)
  std::optional<std::string> refuse_hello;
  std::optional<uint64_t> close_after_seq;
  std::vector<std::string> after_welcome;  // extra messages the server sends after welcome
  size_t ack_delay = 3;                    // acks held back for this many Receive() calls

  std::vector<uint64_t> received;  // every binary frame's seq, in arrival order
  std::vector<std::string> texts;  // every text message
  size_t max_outstanding = 0;

  void SendText(const std::string& text) override {
    if (closed_) throw std::runtime_error("closed");
    texts.push_back(text);
    const json m = json::parse(text);
    if (m["op"] == "hello") {
      if (refuse_hello) {
        inbox_.push_back(json{{"op", "error"}, {"code", *refuse_hello}, {"message", "bad"}}.dump());
        close_pending_ = true;
      } else {
        inbox_.push_back(
            R"({"op":"welcome","protocol":1,"session":"s-fake","map_id":1,"version":0,"next_seq":1})");
        inbox_.insert(inbox_.end(), after_welcome.begin(), after_welcome.end());
      }
    } else if (m["op"] == "stats") {
      inbox_.push_back(json{{"op", "stats"}, {"queued", outstanding_.size()}, {"version", version_}}.dump());
    } else if (m["op"] == "bye") {
      FlushAcks();
      inbox_.push_back(json{{"op", "bye"}, {"version", version_}}.dump());
      close_pending_ = true;
    }
  }

  void SendBinary(const std::string& bytes) override {
    if (closed_) throw std::runtime_error("closed");
    const std::optional<DecodedHeader> h = DecodeHeader(bytes);
    ASSERT_TRUE(h);
    ASSERT_EQ(h->payload_bytes, bytes.size() - kFrameHeaderBytes);
    received.push_back(h->seq);
    if (close_after_seq && h->seq > *close_after_seq) {
      closed_ = true;
      return;
    }
    if (const auto it = once.find(h->seq); it != once.end()) {
      const std::string code = it->second;
      once.erase(it);
      if (code == "drop") return;
      inbox_.push_back(
          json{{"op", "error"}, {"seq", h->seq}, {"code", code}, {"message", "scripted"}}.dump());
      return;
    }
    outstanding_.push_back(h->seq);
    max_outstanding = std::max(max_outstanding, outstanding_.size());
  }

  std::optional<std::string> Receive(std::chrono::milliseconds) override {
    if (++calls_ % ack_delay == 0 && !outstanding_.empty()) {
      inbox_.push_back(json{{"op", "ack"}, {"seq", outstanding_.front()}, {"version", ++version_}}.dump());
      outstanding_.pop_front();
    }
    if (!inbox_.empty()) {
      std::string m = inbox_.front();
      inbox_.pop_front();
      return m;
    }
    if (close_pending_ || closed_) {
      closed_ = true;
      throw std::runtime_error("the server closed the stream (1000)");
    }
    return std::nullopt;
  }

  void Close() override { closed_ = true; }

 private:
  void FlushAcks() {
    while (!outstanding_.empty()) {
      inbox_.push_back(json{{"op", "ack"}, {"seq", outstanding_.front()}, {"version", ++version_}}.dump());
      outstanding_.pop_front();
    }
  }

  std::deque<std::string> inbox_;
  std::deque<uint64_t> outstanding_;
  size_t calls_ = 0;
  int64_t version_ = 0;
  bool close_pending_ = false;
  bool closed_ = false;
};

FrameSource CountingSource(size_t count) {
  auto next = std::make_shared<size_t>(0);
  return [count, next]() -> std::optional<OutgoingFrame> {
    if (*next >= count) return std::nullopt;
    FrameMeta meta;
    meta.stamp_ns = static_cast<int64_t>(*next) * 1000;
    ++*next;
    return OutgoingFrame{FrameType::kOdometry, meta.stamp_ns, EncodeOdometry(meta, PlanarPose{})};
  };
}

ReplayOptions QuietOptions(int window) {
  ReplayOptions options;
  options.window_frames = window;
  options.progress = false;
  options.stats_period_s = 0.01;
  options.ack_timeout_s = 0.5;
  options.bye_timeout_s = 2;
  options.queue_full_retry_s = 0.001;
  return options;
}

std::string Hello(int queue) {
  SessionConfig config;
  config.queue_max_frames = queue;
  return BuildHello(config);
}

TEST(ReplayTest, AcksEveryFrameWithinTheWindow) {
  FakeServer server;
  std::ostringstream log;
  const ReplayResult r = RunReplay(server, Hello(64), CountingSource(100), QuietOptions(8), log);
  EXPECT_TRUE(r.ok()) << r.failure << log.str();
  EXPECT_EQ(r.frames, 100u);
  EXPECT_EQ(r.acked, 100u);
  EXPECT_EQ(r.errors, 0u);
  EXPECT_EQ(r.final_version, 100);
  EXPECT_EQ(r.session, "s-fake");
  EXPECT_LE(server.max_outstanding, 8u);
  EXPECT_EQ(server.max_outstanding, 8u) << "the window should fill when acks lag";
  for (size_t i = 0; i < server.received.size(); ++i) EXPECT_EQ(server.received[i], i + 1);
  EXPECT_EQ(json::parse(server.texts.front())["op"], "hello");
  EXPECT_EQ(json::parse(server.texts.back())["op"], "bye");
}

TEST(ReplayTest, WindowIsCappedAtTheQueueSize) {
  FakeServer server;
  std::ostringstream log;
  const ReplayResult r = RunReplay(server, Hello(4), CountingSource(30), QuietOptions(64), log);
  EXPECT_TRUE(r.ok());
  EXPECT_LE(server.max_outstanding, 4u);
}

TEST(ReplayTest, QueueFullFramesAreSentAgainWithTheirSequenceNumber) {
  FakeServer server;
  server.once[3] = "queue_full";
  std::ostringstream log;
  const ReplayResult r = RunReplay(server, Hello(64), CountingSource(10), QuietOptions(1), log);
  EXPECT_TRUE(r.ok()) << r.failure;
  EXPECT_EQ(r.frames, 10u);
  EXPECT_EQ(r.acked, 10u);
  EXPECT_EQ(r.resent, 1u);
  EXPECT_EQ(r.errors, 0u);
  EXPECT_EQ(std::count(server.received.begin(), server.received.end(), 3u), 2);
  EXPECT_EQ(log.str(), "");  // queue_full is flow control, not an error to print
}

TEST(ReplayTest, OtherFrameErrorsArePrintedCountedAndTheReplayGoesOn) {
  FakeServer server;
  server.once[5] = "invalid_frame";
  std::ostringstream log;
  const ReplayResult r = RunReplay(server, Hello(64), CountingSource(10), QuietOptions(4), log);
  EXPECT_TRUE(r.ok()) << r.failure;
  EXPECT_EQ(r.acked, 9u);
  EXPECT_EQ(r.errors, 1u);
  EXPECT_NE(log.str().find("frame 5: invalid_frame"), std::string::npos) << log.str();
}

TEST(ReplayTest, AFrameNeverAnsweredFailsTheReplay) {
  FakeServer server;
  server.once[7] = "drop";
  std::ostringstream log;
  const ReplayResult r = RunReplay(server, Hello(64), CountingSource(10), QuietOptions(64), log);
  EXPECT_FALSE(r.ok());
  EXPECT_EQ(r.unanswered, 1u);
  EXPECT_EQ(r.acked, 9u);
}

TEST(ReplayTest, MalformedServerMessagesAreIgnored) {
  FakeServer server;
  server.after_welcome = {"not json", R"({"op":"ack","seq":"seven"})", R"({"op":"error","code":"x"})",
                          R"([1,2])"};
  std::ostringstream log;
  const ReplayResult r = RunReplay(server, Hello(64), CountingSource(10), QuietOptions(4), log);
  EXPECT_TRUE(r.ok()) << r.failure;
  EXPECT_EQ(r.acked, 10u);
  EXPECT_NE(log.str().find("ignored a malformed message"), std::string::npos) << log.str();
  EXPECT_NE(log.str().find("server error: x"), std::string::npos) << log.str();
}

TEST(ReplayTest, RefusedHelloFails) {
  FakeServer server;
  server.refuse_hello = "invalid_hello";
  std::ostringstream log;
  const ReplayResult r = RunReplay(server, Hello(64), CountingSource(3), QuietOptions(8), log);
  EXPECT_FALSE(r.ok());
  EXPECT_TRUE(r.failed);
  EXPECT_NE(r.failure.find("invalid_hello"), std::string::npos) << r.failure;
  EXPECT_EQ(r.frames, 0u);
}

TEST(ReplayTest, ALostConnectionFails) {
  FakeServer server;
  server.close_after_seq = 5;
  std::ostringstream log;
  const ReplayResult r = RunReplay(server, Hello(64), CountingSource(20), QuietOptions(64), log);
  EXPECT_FALSE(r.ok());
  EXPECT_TRUE(r.failed);
}

// ---- replay carmen --pose-source rbpf, eval relations ---------------------------------------------

TEST(CarmenTest, RbpfFramesAreNoisyOdometryThenAScanWithoutAPose) {
  const std::filesystem::path intel = MAPFUSE_REQUIRE_DATA(kIntelLog);
  CarmenReplayOptions options;
  options.pose_source = PoseSource::kRbpf;
  options.max_scans = 20;
  const CarmenLog log = ReadCarmenLog(intel);
  const CarmenFrames frames = BuildCarmenFrames(log, options);
  const std::vector<CarmenScanPose> poses = CarmenScanPoses(log, options);
  ASSERT_EQ(poses.size(), 20u);
  ASSERT_EQ(frames.frames.size(), 40u);
  EXPECT_EQ(frames.scans, 20u);
  EXPECT_EQ(frames.odometry, 20u);
  ASSERT_TRUE(frames.first_pose);
  EXPECT_EQ(frames.first_pose->x_m, poses[0].x_m);
  const std::vector<CarmenScanPose> odometry = NoisyOdometry(poses, options);
  double moved = 0;
  for (size_t i = 0; i < poses.size(); ++i) {
    const OutgoingFrame& odom = frames.frames[2 * i];
    const OutgoingFrame& scan = frames.frames[2 * i + 1];
    EXPECT_EQ(odom.type, FrameType::kOdometry);
    EXPECT_EQ(scan.type, FrameType::kLaserScan);
    EXPECT_EQ(odom.stamp_ns, poses[i].stamp_ns);
    EXPECT_EQ(scan.stamp_ns, poses[i].stamp_ns);
    EXPECT_EQ(static_cast<uint8_t>(scan.bytes[5]) & 1u, 0u) << "no pose block: the server must find the pose";
    moved = std::max(moved, std::hypot(odometry[i].x_m - poses[i].x_m, odometry[i].y_m - poses[i].y_m));
  }
  EXPECT_GT(moved, 0.0) << "the odometry sent is not the log's poses";
  // The same seed gives the same odometry; another seed another.
  EXPECT_EQ(NoisyOdometry(poses, options).back().x_m, odometry.back().x_m);
  options.seed = 2;
  EXPECT_NE(NoisyOdometry(poses, options).back().x_m, odometry.back().x_m);
}

TEST(EvalTest, TumTrajectoryGivesPlanarPosesAndScoresItselfZero) {
  TempDir dir;
  // A quarter turn about z: qz = qw = sqrt(1/2).
  const auto tum = dir.Write("t.tum", "# timestamp tx ty tz qx qy qz qw\n"
                                      "1.0 0 0 0 0 0 0 1\n"
                                      "1.5 1 0 0.3 0 0 0.70710678 0.70710678\n"
                                      "2.25 1 1 0.3 0 0 1 0\n");
  const std::vector<StampedPlanar> poses = ReadTumPlanar(tum.string());
  ASSERT_EQ(poses.size(), 3u);
  EXPECT_EQ(poses[1].stamp_ns, 1'500'000'000);
  EXPECT_NEAR(poses[1].theta_rad, std::numbers::pi / 2, 1e-6);
  EXPECT_NEAR(std::abs(poses[2].theta_rad), std::numbers::pi, 1e-6);
  const RelationReport self = RelationError(poses, poses, {});
  EXPECT_EQ(self.unmatched, 0u);
  EXPECT_GT(self.relations, 2u);
  EXPECT_LT(self.translation_mean_m, 1e-12);  // rounding of composed increments
  // One pose moved by 10 cm: the relations through it see it.
  std::vector<StampedPlanar> moved = poses;
  moved[1].x_m += 0.1;
  EXPECT_GT(RelationError(poses, moved, {}).translation_mean_m, 0.01);
}

// ---- malformed input --------------------------------------------------------------------------------

TEST(MalformedInputTest, TumTrajectoryLinesNameTheLine) {
  TempDir dir;
  const auto short_line = dir.Write("short.tum", "1.0 0 0 0 0 0 0 1\n2.0 0 0 0\n");
  std::string error = ErrorOf([&] { (void)ReadTumPlanar(short_line.string()); });
  EXPECT_NE(error.find("short.tum:2"), std::string::npos) << error;
  EXPECT_NE(error.find("8 fields"), std::string::npos) << error;
  const auto nan = dir.Write("nan.tum", "1.0 nan 0 0 0 0 0 1\n");
  error = ErrorOf([&] { (void)ReadTumPlanar(nan.string()); });
  EXPECT_NE(error.find("nan.tum:1: field 2 is not a finite number"), std::string::npos) << error;
  const auto stamp = dir.Write("stamp.tum", "x 0 0 0 0 0 0 1\n");
  error = ErrorOf([&] { (void)ReadTumPlanar(stamp.string()); });
  EXPECT_NE(error.find("timestamp"), std::string::npos) << error;
  EXPECT_NE(ErrorOf([&] { (void)ReadTumPlanar((dir.path() / "missing.tum").string()); }), "");
}

TEST(MalformedInputTest, FlaserWithAWrongCountNamesTheLine) {
  TempDir dir;
  const auto log =
      dir.Write("bad.log", "# a comment\nPARAM x 1 nohost 0\nFLASER 3 1.0 2.0 0 0 0 0 0 0 1.0 pippo 1.0\n");
  const std::string error = ErrorOf([&] { (void)ReadCarmenLog(log); });
  EXPECT_NE(error.find("bad.log:3"), std::string::npos) << error;
  EXPECT_NE(error.find("FLASER says 3 ranges"), std::string::npos) << error;
}

TEST(MalformedInputTest, TruncatedAndGarbageCarmenLines) {
  EXPECT_NE(
      ErrorOf([] { (void)ParseCarmenLine("ODOM 1 2", "x.log:1"); }).find("x.log:1: ODOM needs 10 fields"),
      std::string::npos);
  EXPECT_NE(ErrorOf([] { (void)ParseCarmenLine("FLASER", "x.log:2"); }).find("without a range count"),
            std::string::npos);
  EXPECT_NE(ErrorOf([] { (void)ParseCarmenLine("FLASER abc 1 2", "x.log:3"); }).find("not an integer"),
            std::string::npos);
  EXPECT_NE(
      ErrorOf([] { (void)ParseCarmenLine("FLASER 2 1.0 zz 0 0 0 0 0 0 1 h 1", "x.log:4"); }).find("'zz'"),
      std::string::npos);
  EXPECT_NE(ErrorOf([] { (void)ParseCarmenLine("ODOM 1 nan 0 0 0 0 1 h 1", "x.log:5"); }).find("ODOM y"),
            std::string::npos);
  // Unknown tags and comments are no error.
  std::string tag;
  EXPECT_FALSE(ParseCarmenLine("NEFF 15", "x.log:6", &tag));
  EXPECT_EQ(tag, "NEFF");
  EXPECT_FALSE(ParseCarmenLine("#PARAM x", "x.log:7"));
  EXPECT_FALSE(ParseCarmenLine("   ", "x.log:8"));
}

TEST(MalformedInputTest, TruncatedGzipIsAReadError) {
  const std::filesystem::path intel = MAPFUSE_REQUIRE_DATA(kIntelLog);
  TempDir dir;
  const std::string bytes = ReadFileBytes(intel);
  const auto cut = dir.Write("cut.log.gz", bytes.substr(0, bytes.size() / 2));
  const std::string error = ErrorOf([&] { (void)ReadCarmenLog(cut); });
  EXPECT_NE(error.find("read failed"), std::string::npos) << error;
}

TEST(MalformedInputTest, LogWithoutScansIsRefused) {
  TempDir dir;
  const auto log = dir.Write("empty.log", "# nothing\nODOM 0 0 0 0 0 0 1 h 1\n");
  EXPECT_NE(ErrorOf([&] { (void)ReadCarmenLog(log); }).find("no FLASER line"), std::string::npos);
}

TEST(MalformedInputTest, MissingFilesAreNamed) {
  const std::string carmen = ErrorOf([] { (void)ReadCarmenLog("/nonexistent/intel.log.gz"); });
  EXPECT_NE(carmen.find("cannot open /nonexistent/intel.log.gz"), std::string::npos) << carmen;
  const std::string breezy = ErrorOf([] { (void)ReadBreezyLog("/nonexistent/exp1.dat"); });
  EXPECT_NE(breezy.find("/nonexistent/exp1.dat"), std::string::npos) << breezy;
  TempDir dir;
  dir.Write("depth.txt", "1.0 depth/1.png\n");
  const std::string tum = ErrorOf([&] { (void)AssociateTum(dir.path()); });
  EXPECT_NE(tum.find("groundtruth.txt"), std::string::npos) << tum;
  EXPECT_NE(ErrorOf([] { (void)AssociateTum("/nonexistent/seq"); }).find("not a TUM sequence folder"),
            std::string::npos);
}

TEST(MalformedInputTest, BadTumLines) {
  TempDir dir;
  const auto gt7 = dir.Write("gt7.txt", "1.0 0 0 0 0 0 1\n");
  EXPECT_NE(ErrorOf([&] { (void)ReadTumTrajectory(gt7); }).find("gt7.txt:1: expected"), std::string::npos);
  const auto zero_q = dir.Write("zero.txt", "# x\n1.0 0 0 0 0 0 0 0\n");
  EXPECT_NE(ErrorOf([&] { (void)ReadTumTrajectory(zero_q); }).find("zero.txt:2: the quaternion is zero"),
            std::string::npos);
  const auto empty = dir.Write("empty.txt", "# only comments\n");
  EXPECT_NE(ErrorOf([&] { (void)ReadTumTrajectory(empty); }).find("no pose"), std::string::npos);
  const auto bad_stamp = dir.Write("list.txt", "abc depth/1.png\n");
  EXPECT_NE(ErrorOf([&] { (void)ReadTumFileList(bad_stamp); }).find("list.txt:1: timestamp 'abc'"),
            std::string::npos);
  const auto three = dir.Write("three.txt", "1.0 a.png b.png\n");
  EXPECT_NE(ErrorOf([&] { (void)ReadTumFileList(three); }).find("three.txt:1"), std::string::npos);
}

TEST(MalformedInputTest, DepthImagesMustBe16BitPngs) {
  TempDir dir;
  const auto text = dir.Write("not_an_image.png", "hello");
  EXPECT_NE(ErrorOf([&] { (void)LoadDepthPng(text, 5000); }).find("not an image"), std::string::npos);
  const std::filesystem::path color = MAPFUSE_REQUIRE_DATA(kTumColor);
  EXPECT_NE(ErrorOf([&] { (void)LoadDepthPng(color, 5000); }).find("not a 16-bit"), std::string::npos);
  EXPECT_NE(ErrorOf([&] { (void)LoadDepthPng(dir.path() / "missing.png", 5000); }).find("cannot open"),
            std::string::npos);
}

TEST(MalformedInputTest, TumSourceSkipsUnreadableImages) {
  TempDir dir;
  TumFrame bad;
  bad.depth_path = dir.Write("bad.png", "garbage");
  std::ostringstream warnings;
  FrameSource source = TumFrameSource({bad}, TumReplayOptions{}, Intrinsics{}, warnings);
  EXPECT_FALSE(source());
  EXPECT_NE(warnings.str().find("skipped"), std::string::npos);
}

TEST(MalformedInputTest, ShortAndGarbageBreezyLines) {
  EXPECT_NE(ErrorOf([] {
              (void)ParseBreezyLine("212387282 14710 29221 25178 0", "exp1.dat:1");
            }).find("exp1.dat:1: expected at least 706 fields"),
            std::string::npos);
  std::string line = "212387282 14710 x 25178";
  for (int i = 0; i < 703; ++i) line += " 0";
  EXPECT_NE(ErrorOf([&] { (void)ParseBreezyLine(line, "exp1.dat:2"); }).find("left wheel ticks 'x'"),
            std::string::npos);
  TempDir dir;
  const auto blank = dir.Write("blank.dat", "\n\n");
  EXPECT_NE(ErrorOf([&] { (void)ReadBreezyLog(blank); }).find("no scan line"), std::string::npos);
}

TEST(MalformedInputTest, BadPointsAndUrls) {
  EXPECT_NE(ErrorOf([] { (void)ParseVec3("1,2"); }).find("is not x,y,z"), std::string::npos);
  EXPECT_NE(ErrorOf([] { (void)ParseVec3("1,2,3,4"); }).find("is not x,y,z"), std::string::npos);
  EXPECT_NE(ErrorOf([] { (void)ParseVec3("1,nan,3"); }).find("bad number"), std::string::npos);
  EXPECT_NE(ErrorOf([] { (void)ParseVec3("1, 2,3"); }).find("bad number"), std::string::npos);
  EXPECT_NE(ErrorOf([] { (void)ParseServerUrl("https://x:1"); }).find("only http"), std::string::npos);
  EXPECT_NE(ErrorOf([] { (void)ParseServerUrl("http://x:99999"); }).find("not http://host:port"),
            std::string::npos);
}

}  // namespace
}  // namespace mapfuse::tools
