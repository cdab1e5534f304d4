// Client-side encoder of the binary sensor frames of the streaming protocol mapfuse.v1
// (docs/protocol.md, "Binary sensor frames"): a 32-byte little-endian header, an optional 56-byte pose
// block, then the payload. Pure functions; thread safe.
#pragma once

#include <array>
#include <cstdint>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

namespace mapfuse::tools {

/// A pose as the protocol writes it: [tx, ty, tz, qx, qy, qz, qw] (metres; unit quaternion, vector first).
using Pose7 = std::array<double, 7>;

/// The identity pose.
inline constexpr Pose7 kIdentityPose7 = {0, 0, 0, 0, 0, 0, 1};

/// A pose in the x-y plane (z = 0, rotation theta_rad about z) as a Pose7.
[[nodiscard]] Pose7 PlanarPose7(double x_m, double y_m, double theta_rad);

/// Header `type` field.
enum class FrameType : uint8_t {
  kDepthImage = 1,
  kColorImage = 2,
  kLaserScan = 3,
  kOdometry = 4,
  kPointCloud = 5,
  kIntrinsics = 6,
};

inline constexpr size_t kFrameHeaderBytes = 32;
inline constexpr size_t kPoseBlockBytes = 56;
inline constexpr std::string_view kFrameMagic = "MFS1";
/// Largest binary message the server accepts (larger: close 1009).
inline constexpr size_t kMaxFrameBytes = 64u << 20;

/// What the header says about a frame besides its type and payload length.
struct FrameMeta {
  uint16_t sensor_id = 0;           ///< from hello.sensors; ignored by the server for odometry
  uint64_t seq = 0;                 ///< starts at 1, +1 per frame of the session (see SetSequence)
  int64_t stamp_ns = 0;             ///< sensor time
  std::optional<Pose7> T_map_base;  ///< written as the pose block (flags bit 0) when set
};

/// Depth image payload encodings.
enum class DepthEncoding : uint8_t { kRaw16 = 0, kZstd16 = 1, kPng16 = 2 };

struct DepthImage {
  uint16_t width = 0;
  uint16_t height = 0;
  DepthEncoding encoding = DepthEncoding::kPng16;
  float depth_scale = 5000;  ///< raw units per metre (TUM: 5000)
  std::string data;          ///< the encoded pixels (for kPng16: the PNG file's bytes)
};

/// Colour image payload encodings.
enum class ColorEncoding : uint8_t { kPng = 1, kJpeg = 2 };

/// A planar scan in the sensor's x-y plane, angle 0 along x. Ranges >= range_max_m are free rays of
/// that length; ranges < range_min_m are no return.
struct LaserScan {
  float angle_min_rad = 0;
  float angle_increment_rad = 0;
  float range_min_m = 0;
  float range_max_m = 0;
  std::vector<float> ranges_m;
};

/// Odometry payload kinds.
enum class OdometryKind : uint8_t { kPlanar = 0, kFull = 1 };

/// T_odom_base in the plane.
struct PlanarPose {
  double x_m = 0;
  double y_m = 0;
  double theta_rad = 0;
};

struct Intrinsics {
  double fx = 525;
  double fy = 525;
  double cx = 319.5;
  double cy = 239.5;
  uint32_t width = 640;
  uint32_t height = 480;
};

/// Whole binary messages (header, pose block if meta.T_map_base, payload). Throw std::invalid_argument
/// if the message would exceed the protocol's 32-bit payload length.
[[nodiscard]] std::string EncodeDepthImage(const FrameMeta& meta, const DepthImage& image);
[[nodiscard]] std::string EncodeColorImage(const FrameMeta& meta, ColorEncoding encoding,
                                           std::string_view file_bytes);
[[nodiscard]] std::string EncodeLaserScan(const FrameMeta& meta, const LaserScan& scan);
/// Planar odometry (kind 0: x, y, theta).
[[nodiscard]] std::string EncodeOdometry(const FrameMeta& meta, const PlanarPose& T_odom_base);
/// Full odometry (kind 1: the 7 values of a Pose7).
[[nodiscard]] std::string EncodeOdometry(const FrameMeta& meta, const Pose7& T_odom_base);
/// A point cloud in the sensor frame.
[[nodiscard]] std::string EncodePointCloud(const FrameMeta& meta,
                                           const std::vector<std::array<float, 3>>& points_sensor);
[[nodiscard]] std::string EncodeIntrinsics(const FrameMeta& meta, const Intrinsics& intrinsics);

/// Rewrites the sequence number of an encoded message in place (senders number frames when they send
/// them). `message` must hold at least a header.
void SetSequence(std::string& message, uint64_t seq);

/// The header fields of an encoded message, for tests and diagnostics.
struct DecodedHeader {
  FrameType type{};
  uint8_t flags = 0;
  uint16_t sensor_id = 0;
  uint64_t seq = 0;
  int64_t stamp_ns = 0;
  uint32_t payload_bytes = 0;
  uint32_t reserved = 0;
};

/// Reads the header of `message`; nullopt if it is shorter than a header or lacks the magic.
[[nodiscard]] std::optional<DecodedHeader> DecodeHeader(std::string_view message);

}  // namespace mapfuse::tools
