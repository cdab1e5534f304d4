// Private: the binary frames of the streaming protocol (docs/protocol.md), parsed and validated.
#pragma once

#include <array>
#include <cstdint>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "mapfuse/core/pose.h"
#include "mapfuse/core/sensor.h"

namespace mapfuse::api {

enum class FrameType : uint8_t { kDepth = 1, kColor = 2, kLaser = 3, kOdometry = 4, kCloud = 5, kIntrinsics = 6 };

inline constexpr size_t kFrameHeaderBytes = 32;
inline constexpr size_t kPoseBlockBytes = 56;

struct FrameHeader {
  FrameType type = FrameType::kCloud;
  bool has_pose = false;
  uint16_t sensor_id = 0;
  uint64_t seq = 0;
  int64_t stamp_ns = 0;
};

/// A frame whose header was readable but whose content is not: the session answers an error for
/// `seq` and goes on.
struct FrameError {
  std::string code;
  std::string message;
};

/// Reads the header. nullopt if even the header is unusable (too short, bad magic, payload length
/// that does not match): a protocol error that closes the connection.
std::optional<FrameHeader> ReadHeader(std::string_view bytes, std::string& why);

/// The pose block (T_map_base), or nullopt if the frame has none. Throws core::Error.
std::optional<core::Pose3> ReadPose(const FrameHeader& header, std::string_view bytes);

/// The payload after the header and the pose block.
std::string_view Payload(const FrameHeader& header, std::string_view bytes);

/// Decodes a depth payload into a 16-bit image. Throws core::Error (invalid_frame, wrong_image_size).
struct DepthImage {
  uint32_t width = 0, height = 0;
  float depth_scale = 5000.0f;
  std::vector<uint16_t> pixels;
};
DepthImage DecodeDepth(std::string_view payload, const core::CameraIntrinsics& intrinsics);

/// Validates a colour payload (PNG or JPEG signature and decodable header).
void ValidateColor(std::string_view payload);

core::LaserScan DecodeLaser(std::string_view payload);

/// T_odom_base of an odometry payload.
core::Pose3 DecodeOdometry(std::string_view payload);

/// Points (sensor frame) of a cloud payload.
core::Points3f DecodeCloud(std::string_view payload);

core::CameraIntrinsics DecodeIntrinsics(std::string_view payload);

}  // namespace mapfuse::api
