#include "mapfuse/tools/protocol.h"

#include <bit>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <type_traits>

namespace mapfuse::tools {
namespace {

// Little-endian writer: byte by byte, so the layout does not depend on the host.
class Writer {
 public:
  explicit Writer(std::string& out) : out_(out) {}

  template <class T>
  void Uint(T value) {
    static_assert(std::is_unsigned_v<T>);
    for (size_t i = 0; i < sizeof(T); ++i) out_.push_back(static_cast<char>((value >> (8 * i)) & 0xff));
  }
  void Int64(int64_t value) { Uint(static_cast<uint64_t>(value)); }
  void F32(float value) { Uint(std::bit_cast<uint32_t>(value)); }
  void F64(double value) { Uint(std::bit_cast<uint64_t>(value)); }
  void Zeros(size_t count) { out_.append(count, '\0'); }
  void Bytes(std::string_view bytes) { out_.append(bytes); }

 private:
  std::string& out_;
};

template <class T>
T ReadUint(std::string_view bytes, size_t offset) {
  T value = 0;
  for (size_t i = 0; i < sizeof(T); ++i) {
    value |= static_cast<T>(static_cast<uint8_t>(bytes[offset + i])) << (8 * i);
  }
  return value;
}

constexpr uint8_t kFlagPose = 1;

// Starts a message: header with a payload length patched by Finish(), then the pose block.
std::string Begin(FrameType type, const FrameMeta& meta, size_t payload_reserve) {
  std::string out;
  out.reserve(kFrameHeaderBytes + kPoseBlockBytes + payload_reserve);
  Writer w(out);
  w.Bytes(kFrameMagic);
  w.Uint(static_cast<uint8_t>(type));
  w.Uint(static_cast<uint8_t>(meta.T_map_base ? kFlagPose : 0));
  w.Uint(meta.sensor_id);
  w.Uint(meta.seq);
  w.Int64(meta.stamp_ns);
  w.Uint(uint32_t{0});  // payload length, patched by Finish()
  w.Uint(uint32_t{0});  // reserved
  if (meta.T_map_base) {
    for (double v : *meta.T_map_base) w.F64(v);
  }
  return out;
}

std::string Finish(std::string out) {
  const size_t payload = out.size() - kFrameHeaderBytes;
  if (payload > std::numeric_limits<uint32_t>::max()) {
    throw std::invalid_argument("frame payload of " + std::to_string(payload) +
                                " bytes exceeds the 32-bit length");
  }
  const auto length = static_cast<uint32_t>(payload);
  for (size_t i = 0; i < 4; ++i) out[24 + i] = static_cast<char>((length >> (8 * i)) & 0xff);
  return out;
}

}  // namespace

Pose7 PlanarPose7(double x_m, double y_m, double theta_rad) {
  return {x_m, y_m, 0, 0, 0, std::sin(theta_rad / 2), std::cos(theta_rad / 2)};
}

std::string EncodeDepthImage(const FrameMeta& meta, const DepthImage& image) {
  std::string out = Begin(FrameType::kDepthImage, meta, 12 + image.data.size());
  Writer w(out);
  w.Uint(image.width);
  w.Uint(image.height);
  w.Uint(static_cast<uint8_t>(image.encoding));
  w.Zeros(3);
  w.F32(image.depth_scale);
  w.Bytes(image.data);
  return Finish(std::move(out));
}

std::string EncodeColorImage(const FrameMeta& meta, ColorEncoding encoding, std::string_view file_bytes) {
  std::string out = Begin(FrameType::kColorImage, meta, 4 + file_bytes.size());
  Writer w(out);
  w.Uint(static_cast<uint8_t>(encoding));
  w.Zeros(3);
  w.Bytes(file_bytes);
  return Finish(std::move(out));
}

std::string EncodeLaserScan(const FrameMeta& meta, const LaserScan& scan) {
  if (scan.ranges_m.size() > std::numeric_limits<uint32_t>::max())
    throw std::invalid_argument("too many ranges");
  std::string out = Begin(FrameType::kLaserScan, meta, 20 + 4 * scan.ranges_m.size());
  Writer w(out);
  w.F32(scan.angle_min_rad);
  w.F32(scan.angle_increment_rad);
  w.F32(scan.range_min_m);
  w.F32(scan.range_max_m);
  w.Uint(static_cast<uint32_t>(scan.ranges_m.size()));
  for (float r : scan.ranges_m) w.F32(r);
  return Finish(std::move(out));
}

std::string EncodeOdometry(const FrameMeta& meta, const PlanarPose& T_odom_base) {
  std::string out = Begin(FrameType::kOdometry, meta, 8 + 3 * 8);
  Writer w(out);
  w.Uint(static_cast<uint8_t>(OdometryKind::kPlanar));
  w.Zeros(7);
  w.F64(T_odom_base.x_m);
  w.F64(T_odom_base.y_m);
  w.F64(T_odom_base.theta_rad);
  return Finish(std::move(out));
}

std::string EncodeOdometry(const FrameMeta& meta, const Pose7& T_odom_base) {
  std::string out = Begin(FrameType::kOdometry, meta, 8 + 7 * 8);
  Writer w(out);
  w.Uint(static_cast<uint8_t>(OdometryKind::kFull));
  w.Zeros(7);
  for (double v : T_odom_base) w.F64(v);
  return Finish(std::move(out));
}

std::string EncodePointCloud(const FrameMeta& meta, const std::vector<std::array<float, 3>>& points_sensor) {
  if (points_sensor.size() > std::numeric_limits<uint32_t>::max())
    throw std::invalid_argument("too many points");
  std::string out = Begin(FrameType::kPointCloud, meta, 8 + 12 * points_sensor.size());
  Writer w(out);
  w.Uint(static_cast<uint32_t>(points_sensor.size()));
  w.Uint(uint32_t{0});
  for (const auto& p : points_sensor) {
    for (float v : p) w.F32(v);
  }
  return Finish(std::move(out));
}

std::string EncodeIntrinsics(const FrameMeta& meta, const Intrinsics& k) {
  std::string out = Begin(FrameType::kIntrinsics, meta, 4 * 8 + 2 * 4);
  Writer w(out);
  w.F64(k.fx);
  w.F64(k.fy);
  w.F64(k.cx);
  w.F64(k.cy);
  w.Uint(k.width);
  w.Uint(k.height);
  return Finish(std::move(out));
}

void SetSequence(std::string& message, uint64_t seq) {
  if (message.size() < kFrameHeaderBytes) throw std::invalid_argument("SetSequence: not a frame");
  for (size_t i = 0; i < 8; ++i) message[8 + i] = static_cast<char>((seq >> (8 * i)) & 0xff);
}

std::optional<DecodedHeader> DecodeHeader(std::string_view message) {
  if (message.size() < kFrameHeaderBytes || message.substr(0, 4) != kFrameMagic) return std::nullopt;
  DecodedHeader h;
  h.type = static_cast<FrameType>(static_cast<uint8_t>(message[4]));
  h.flags = static_cast<uint8_t>(message[5]);
  h.sensor_id = ReadUint<uint16_t>(message, 6);
  h.seq = ReadUint<uint64_t>(message, 8);
  h.stamp_ns = static_cast<int64_t>(ReadUint<uint64_t>(message, 16));
  h.payload_bytes = ReadUint<uint32_t>(message, 24);
  h.reserved = ReadUint<uint32_t>(message, 28);
  return h;
}

}  // namespace mapfuse::tools
