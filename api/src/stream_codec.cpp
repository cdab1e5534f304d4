#include "stream_codec.h"

#include <zstd.h>

#include <cmath>
#include <cstring>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include "mapfuse/core/error.h"

namespace mapfuse::api {
namespace {

[[noreturn]] void Invalid(const std::string& message) { core::ThrowInvalid("invalid_frame", message); }

template <class T>
T Read(std::string_view bytes, size_t offset) {
  T v;
  std::memcpy(&v, bytes.data() + offset, sizeof(T));
  return v;
}

// Raw units per metre: 0.001 puts the largest raw depth (65535) at 65.5 km, still finite in float.
constexpr float kMinDepthScale = 0.001f;

void Need(std::string_view payload, size_t bytes, const char* what) {
  if (payload.size() < bytes) Invalid(std::string(what) + " payload is truncated");
}

}  // namespace

std::optional<FrameHeader> ReadHeader(std::string_view bytes, std::string& why) {
  if (bytes.size() < kFrameHeaderBytes) {
    why = "binary frame shorter than its 32-byte header";
    return std::nullopt;
  }
  if (bytes.substr(0, 4) != "MFS1") {
    why = "binary frame without the MFS1 magic";
    return std::nullopt;
  }
  const uint32_t length = Read<uint32_t>(bytes, 24);
  if (length != bytes.size() - kFrameHeaderBytes) {
    why = "binary frame payload length " + std::to_string(length) + " does not match its " +
          std::to_string(bytes.size() - kFrameHeaderBytes) + " bytes";
    return std::nullopt;
  }
  FrameHeader h;
  h.type = static_cast<FrameType>(Read<uint8_t>(bytes, 4));
  const uint8_t flags = Read<uint8_t>(bytes, 5);
  h.has_pose = flags & 1;
  if (h.has_pose && length < kPoseBlockBytes) {
    why = "binary frame announces a pose block but is shorter than one";
    return std::nullopt;
  }
  h.sensor_id = Read<uint16_t>(bytes, 6);
  h.seq = Read<uint64_t>(bytes, 8);
  h.stamp_ns = Read<int64_t>(bytes, 16);
  return h;
}

std::optional<core::Pose3> ReadPose(const FrameHeader& header, std::string_view bytes) {
  if (!header.has_pose) return std::nullopt;
  if (bytes.size() < kFrameHeaderBytes + kPoseBlockBytes) Invalid("pose block is truncated");
  std::array<double, 7> v;
  std::memcpy(v.data(), bytes.data() + kFrameHeaderBytes, kPoseBlockBytes);
  return core::PoseFromArray(v);
}

std::string_view Payload(const FrameHeader& header, std::string_view bytes) {
  return bytes.substr(kFrameHeaderBytes + (header.has_pose ? kPoseBlockBytes : 0));
}

DepthImage DecodeDepth(std::string_view payload, const core::CameraIntrinsics& k) {
  Need(payload, 12, "depth");
  DepthImage image;
  image.width = Read<uint16_t>(payload, 0);
  image.height = Read<uint16_t>(payload, 2);
  const uint8_t encoding = Read<uint8_t>(payload, 4);
  image.depth_scale = Read<float>(payload, 8);
  // A tiny positive scale (a denormal) passed the old "> 0" check and made every depth infinite, and
  // a pixel on the principal point then NaN (0 x inf): points no bounds check caught.
  if (!std::isfinite(image.depth_scale) || !(image.depth_scale >= kMinDepthScale)) {
    Invalid("depth_scale must be finite and >= 0.001 raw units per metre");
  }
  if (image.width != k.width || image.height != k.height) {
    core::ThrowInvalid("wrong_image_size", "depth image is " + std::to_string(image.width) + "x" +
                                               std::to_string(image.height) +
                                               ", the sensor's intrinsics say " + std::to_string(k.width) +
                                               "x" + std::to_string(k.height));
  }
  const std::string_view data = payload.substr(12);
  const size_t pixels = static_cast<size_t>(image.width) * image.height;
  image.pixels.resize(pixels);
  switch (encoding) {
    case 0:
      if (data.size() != pixels * 2) Invalid("raw depth data size does not match width x height x 2");
      std::memcpy(image.pixels.data(), data.data(), data.size());
      break;
    case 1: {
      const unsigned long long size = ZSTD_getFrameContentSize(data.data(), data.size());
      if (size != pixels * 2) Invalid("zstd depth data does not hold width x height x 2 bytes");
      const size_t n = ZSTD_decompress(image.pixels.data(), pixels * 2, data.data(), data.size());
      if (ZSTD_isError(n) || n != pixels * 2) Invalid("zstd depth data is corrupt");
      break;
    }
    case 2: {
      // Check the PNG's own size (IHDR) before decoding, so a small file cannot make us allocate a
      // huge image.
      if (data.size() < 24 || data.substr(0, 8) != std::string_view("\x89PNG\r\n\x1a\n", 8) ||
          data.substr(12, 4) != "IHDR") {
        Invalid("depth payload is not a PNG file");
      }
      auto be32 = [&](size_t at) {
        return (uint32_t{static_cast<uint8_t>(data[at])} << 24) |
               (uint32_t{static_cast<uint8_t>(data[at + 1])} << 16) |
               (uint32_t{static_cast<uint8_t>(data[at + 2])} << 8) |
               uint32_t{static_cast<uint8_t>(data[at + 3])};
      };
      if (be32(16) != image.width || be32(20) != image.height) {
        core::ThrowInvalid("wrong_image_size", "depth PNG size differs from its header");
      }
      std::vector<uchar> buffer(data.begin(), data.end());
      cv::Mat png;
      try {
        png = cv::imdecode(buffer, cv::IMREAD_UNCHANGED);
      } catch (const cv::Exception&) {
        png = cv::Mat();
      }
      if (png.empty() || png.type() != CV_16UC1) Invalid("depth PNG is not a readable 16-bit grey image");
      if (static_cast<uint32_t>(png.cols) != image.width || static_cast<uint32_t>(png.rows) != image.height) {
        core::ThrowInvalid("wrong_image_size", "depth PNG size differs from its header");
      }
      for (int r = 0; r < png.rows; ++r) {
        std::memcpy(image.pixels.data() + static_cast<size_t>(r) * image.width, png.ptr<uint16_t>(r),
                    image.width * 2);
      }
      break;
    }
    default:
      Invalid("unknown depth encoding " + std::to_string(encoding));
  }
  return image;
}

void ValidateColor(std::string_view payload) {
  Need(payload, 8, "colour");
  const uint8_t encoding = Read<uint8_t>(payload, 0);
  const std::string_view data = payload.substr(4);
  const bool png = data.size() >= 8 && data.substr(0, 8) == std::string_view("\x89PNG\r\n\x1a\n", 8);
  const bool jpeg =
      data.size() >= 3 && static_cast<uint8_t>(data[0]) == 0xFF && static_cast<uint8_t>(data[1]) == 0xD8;
  if ((encoding == 1 && !png) || (encoding == 2 && !jpeg) || (encoding != 1 && encoding != 2)) {
    Invalid("colour image is neither the PNG nor the JPEG its encoding says");
  }
}

core::LaserScan DecodeLaser(std::string_view payload) {
  Need(payload, 20, "laser");
  core::LaserScan scan;
  scan.angle_min = Read<float>(payload, 0);
  scan.angle_increment = Read<float>(payload, 4);
  scan.range_min = Read<float>(payload, 8);
  scan.range_max = Read<float>(payload, 12);
  const uint32_t count = Read<uint32_t>(payload, 16);
  if (count > 100000) Invalid("a scan has at most 100000 ranges");
  if (payload.size() != 20 + static_cast<size_t>(count) * 4)
    Invalid("laser payload size does not match its count");
  scan.ranges.resize(count);
  std::memcpy(scan.ranges.data(), payload.data() + 20, count * 4);
  return scan;
}

core::Pose3 DecodeOdometry(std::string_view payload) {
  Need(payload, 8, "odometry");
  const uint8_t kind = Read<uint8_t>(payload, 0);
  if (kind == 0) {
    if (payload.size() != 8 + 24) Invalid("planar odometry payload must be 8 + 3 x 8 bytes");
    const double x = Read<double>(payload, 8), y = Read<double>(payload, 16),
                 theta = Read<double>(payload, 24);
    if (!std::isfinite(x) || !std::isfinite(y) || !std::isfinite(theta)) Invalid("odometry is not finite");
    return core::PoseFromPlanar(x, y, theta);
  }
  if (kind == 1) {
    if (payload.size() != 8 + 56) Invalid("6-DoF odometry payload must be 8 + 7 x 8 bytes");
    std::array<double, 7> v;
    std::memcpy(v.data(), payload.data() + 8, 56);
    return core::PoseFromArray(v);
  }
  Invalid("unknown odometry kind " + std::to_string(kind));
}

core::Points3f DecodeCloud(std::string_view payload) {
  Need(payload, 8, "cloud");
  const uint32_t count = Read<uint32_t>(payload, 0);
  if (count > 4'000'000) Invalid("a cloud has at most 4000000 points");
  if (payload.size() != 8 + static_cast<size_t>(count) * 12)
    Invalid("cloud payload size does not match its count");
  core::Points3f points(count);
  for (uint32_t i = 0; i < count; ++i) {
    std::memcpy(points[i].data(), payload.data() + 8 + 12 * static_cast<size_t>(i), 12);
    if (!points[i].allFinite()) Invalid("cloud point " + std::to_string(i) + " is NaN or infinite");
  }
  return points;
}

core::CameraIntrinsics DecodeIntrinsics(std::string_view payload) {
  if (payload.size() != 40) Invalid("intrinsics payload must be 4 x 8 + 2 x 4 bytes");
  core::CameraIntrinsics k;
  k.fx = Read<double>(payload, 0);
  k.fy = Read<double>(payload, 8);
  k.cx = Read<double>(payload, 16);
  k.cy = Read<double>(payload, 24);
  k.width = Read<uint32_t>(payload, 32);
  k.height = Read<uint32_t>(payload, 36);
  core::Validate(k);
  return k;
}

}  // namespace mapfuse::api
