// Binary frames of the streaming protocol (docs/protocol.md, api/src/stream_codec.h, private to
// mapfuse_api): the header as the connection checks it, then the pose block and the payload as the
// session's worker decodes them (depth raw / zstd / PNG, laser, cloud, odometry, colour,
// intrinsics; a colour image's size from its header and its decoding to grey as an rgbd_slam session
// does), and the sensor-frame points each gives (core/sensor.h) moved by the frame's pose.
// Input: one frame, exactly as sent on the WebSocket. The depth camera's intrinsics follow the image
// the frame announces (any size the protocol allows), so decoding reaches the pixels; the sensor's
// range limits come from the frame's sensor id.
#include <cmath>
#include <cstring>
#include <optional>
#include <string>

#include "fuzz_util.h"
#include "mapfuse/core/sensor.h"
#include "rgbd_slam_pose_source.h"
#include "stream_codec.h"

using namespace mapfuse;

namespace {

constexpr uint32_t kMaxImageSide = 4096;  // core::Validate(CameraIntrinsics)

core::CameraIntrinsics IntrinsicsFor(std::string_view payload) {
  core::CameraIntrinsics k;
  if (payload.size() >= 4) {
    uint16_t w = 0, h = 0;
    std::memcpy(&w, payload.data(), 2);
    std::memcpy(&h, payload.data() + 2, 2);
    if (w >= 1 && w <= kMaxImageSide && h >= 1 && h <= kMaxImageSide) {
      k.width = w;
      k.height = h;
      k.cx = (w - 1) / 2.0;
      k.cy = (h - 1) / 2.0;
    }
  }
  return k;
}

void CheckPoints(const core::Points3f& points_sensor, const std::optional<core::Pose3>& T_map_sensor) {
  for (const auto& p : points_sensor) {
    if (!p.allFinite()) fuzz::Fail("decoded a non-finite point");
  }
  if (T_map_sensor) (void)core::Transform(points_sensor, *T_map_sensor);
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string_view bytes = fuzz::AsView(data, size);
  std::string why;
  const std::optional<api::FrameHeader> header = api::ReadHeader(bytes, why);
  if (!header) {
    if (why.empty()) fuzz::Fail("a refused header without a reason");
    return 0;
  }
  // Sensor settings as a hello could give them, picked by the sensor id.
  const double min_range_m = (header->sensor_id & 1) ? 0.3 : 0.0;
  const double max_range_m = (header->sensor_id & 2) ? 4.0 : 0.0;
  fuzz::ExpectCleanRejection([&] {
    const std::optional<core::Pose3> pose = api::ReadPose(*header, bytes);
    if (pose && !pose->matrix().allFinite()) fuzz::Fail("decoded a non-finite pose");
    const std::string_view payload = api::Payload(*header, bytes);
    switch (header->type) {
      case api::FrameType::kDepth: {
        const core::CameraIntrinsics k = IntrinsicsFor(payload);
        const api::DepthImage depth = api::DecodeDepth(payload, k);
        if (depth.pixels.size() != size_t{depth.width} * depth.height)
          fuzz::Fail("depth pixels do not fill the image");
        core::DepthOptions options;
        options.min_range_m = min_range_m;
        options.max_range_m = max_range_m;
        CheckPoints(
            core::BackProject(depth.pixels.data(), depth.width, depth.height, k, depth.depth_scale, options),
            pose);
        break;
      }
      case api::FrameType::kLaser: {
        const core::ScanPoints scan = core::LaserToPoints(api::DecodeLaser(payload), max_range_m);
        CheckPoints(scan.points_sensor, pose);
        break;
      }
      case api::FrameType::kCloud:
        CheckPoints(api::DecodeCloud(payload), pose);
        break;
      case api::FrameType::kOdometry: {
        const core::Pose3 T_odom_base = api::DecodeOdometry(payload);
        if (!T_odom_base.matrix().allFinite()) fuzz::Fail("decoded non-finite odometry");
        break;
      }
      case api::FrameType::kColor: {
        api::ValidateColor(payload);
        // An rgbd_slam session's colour input (api/src/rgbd_slam_pose_source.h): the size from the
        // file's header, and where it is a small image, the decoding to grey.
        const auto size = api::ColorImageSize(payload.substr(4));
        if (size && size->first >= 16 && size->second >= 16 && size->first <= 256 && size->second <= 256) {
          core::CameraIntrinsics k;
          k.width = size->first;
          k.height = size->second;
          k.cx = (k.width - 1) / 2.0;
          k.cy = (k.height - 1) / 2.0;
          api::RgbdSlamPoseSource source({}, core::Pose3::Identity(), k);
          source.AddColor(header->stamp_ns, payload);
          if (source.FindColor(header->stamp_ns) != api::RgbdSlamPoseSource::ColorLookup::kFound) {
            fuzz::Fail("a decoded colour image is not found at its own stamp");
          }
        }
        break;
      }
      case api::FrameType::kIntrinsics:
        core::Validate(api::DecodeIntrinsics(payload));
        break;
      default:
        break;  // the session answers unknown_type
    }
  });
  return 0;
}
