// Helpers for the streaming tests: frame encoding after docs/protocol.md and a synthetic depth
// camera moving through a box room.
#pragma once

#include <array>
#include <cstring>
#include <string>

#include "e2e_fixture.h"
#include "mapfuse/core/pose.h"
#include "mapfuse/core/sensor.h"
#include "testing/ws_client.h"

namespace mapfuse::e2e {

enum : uint8_t { kDepth = 1, kColor = 2, kLaser = 3, kOdometry = 4, kCloud = 5, kIntrinsics = 6 };

template <class T>
void Put(std::string& out, T v) {
  char b[sizeof(T)];
  std::memcpy(b, &v, sizeof(T));
  out.append(b, sizeof(T));
}

/// A binary frame: header, optional pose block (T_map_base), payload.
inline std::string Frame(uint8_t type, uint64_t seq, int64_t stamp_ns, uint16_t sensor, const std::string& payload,
                         const core::Pose3* pose = nullptr) {
  std::string f = "MFS1";
  Put<uint8_t>(f, type);
  Put<uint8_t>(f, pose ? 1 : 0);
  Put<uint16_t>(f, sensor);
  Put<uint64_t>(f, seq);
  Put<int64_t>(f, stamp_ns);
  Put<uint32_t>(f, static_cast<uint32_t>(payload.size() + (pose ? 56 : 0)));
  Put<uint32_t>(f, 0);
  if (pose) {
    for (double v : core::PoseToArray(*pose)) Put<double>(f, v);
  }
  return f + payload;
}

inline std::string CloudPayload(const core::Points3f& points) {
  std::string p;
  Put<uint32_t>(p, static_cast<uint32_t>(points.size()));
  Put<uint32_t>(p, 0);
  for (const auto& q : points) {
    Put<float>(p, q.x());
    Put<float>(p, q.y());
    Put<float>(p, q.z());
  }
  return p;
}

inline std::string DepthPayload(const std::vector<uint16_t>& depth, uint16_t w, uint16_t h, float scale) {
  std::string p;
  Put<uint16_t>(p, w);
  Put<uint16_t>(p, h);
  Put<uint8_t>(p, 0);
  p.append(3, '\0');
  Put<float>(p, scale);
  p.append(reinterpret_cast<const char*>(depth.data()), depth.size() * 2);
  return p;
}

inline std::string PlanarOdometry(double x, double y, double theta) {
  std::string p;
  Put<uint8_t>(p, 0);
  p.append(7, '\0');
  Put<double>(p, x);
  Put<double>(p, y);
  Put<double>(p, theta);
  return p;
}

inline std::string LaserPayload(float angle_min, float increment, float range_min, float range_max,
                                const std::vector<float>& ranges) {
  std::string p;
  Put<float>(p, angle_min);
  Put<float>(p, increment);
  Put<float>(p, range_min);
  Put<float>(p, range_max);
  Put<uint32_t>(p, static_cast<uint32_t>(ranges.size()));
  for (float r : ranges) Put<float>(p, r);
  return p;
}

/// Renders a depth image (units of 1/5000 m) of a 6 x 5 x 3 m room with a 1 m box, seen by a camera
/// (optical frame: z forward, x right, y down) at T_map_camera.
inline std::vector<uint16_t> RenderDepth(const core::CameraIntrinsics& k, const core::Pose3& T_map_camera) {
  std::vector<uint16_t> depth(static_cast<size_t>(k.width) * k.height, 0);
  const Eigen::Vector3d lo(-3, -2.5, -0.5), hi(3, 2.5, 2.5);
  const Eigen::Vector3d box_lo(1, -0.5, -0.5), box_hi(2, 0.5, 0.5);
  const Eigen::Vector3d o = T_map_camera.translation();
  for (uint32_t v = 0; v < k.height; ++v) {
    for (uint32_t u = 0; u < k.width; ++u) {
      const Eigen::Vector3d ray_camera((u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0);
      const Eigen::Vector3d d = T_map_camera.linear() * ray_camera;  // z-component of ray_camera is 1
      double t = 1e9;
      for (int a = 0; a < 3; ++a) {
        if (d[a] > 1e-9) t = std::min(t, (hi[a] - o[a]) / d[a]);
        if (d[a] < -1e-9) t = std::min(t, (lo[a] - o[a]) / d[a]);
      }
      // Slab test against the box.
      double t0 = 0, t1 = 1e9;
      bool hit = true;
      for (int a = 0; a < 3 && hit; ++a) {
        if (std::abs(d[a]) < 1e-12) {
          hit = o[a] >= box_lo[a] && o[a] <= box_hi[a];
          continue;
        }
        double ta = (box_lo[a] - o[a]) / d[a], tb = (box_hi[a] - o[a]) / d[a];
        if (ta > tb) std::swap(ta, tb);
        t0 = std::max(t0, ta);
        t1 = std::min(t1, tb);
        hit = t0 <= t1;
      }
      if (hit && t0 > 0) t = std::min(t, t0);
      // t is along d whose camera z is 1: t is the depth.
      if (t > 0.3 && t < 7.0 && (u * 7 + v * 13) % 29 != 0) depth[v * k.width + u] = static_cast<uint16_t>(std::lround(t * 5000));
    }
  }
  return depth;
}

/// Camera pose i of a trajectory through the room: moving along x, turning about the vertical.
inline core::Pose3 CameraPose(int i) {
  // Optical frame looking along +x of the map: z_cam = x_map, x_cam = -y_map, y_cam = -z_map.
  Eigen::Matrix3d look;
  look << 0, 0, 1, -1, 0, 0, 0, -1, 0;
  core::Pose3 T = core::Pose3::Identity();
  T.linear() = Eigen::AngleAxisd(0.35 * i, Eigen::Vector3d::UnitZ()).toRotationMatrix() * look;
  T.translation() = Eigen::Vector3d(-1.5 + 0.2 * i, -0.5 + 0.1 * i, 1.0);
  return T;
}

/// Reads messages until a JSON one with `op`; fails the test on close.
inline json ReceiveOp(testing::WsClient& ws, const std::string& op) {
  for (;;) {
    auto m = ws.Receive();
    if (!m) {
      ADD_FAILURE() << "connection closed (" << ws.close_code() << ") waiting for " << op;
      return {};
    }
    json j = json::parse(m->data, nullptr, false);
    if (j.is_object() && j.value("op", "") == op) return j;
    if (j.is_object() && j.value("op", "") == "error" && op != "error") {
      ADD_FAILURE() << "error while waiting for " << op << ": " << j.dump();
      return j;
    }
  }
}

}  // namespace mapfuse::e2e
