// Private: the stored form of a trajectory node's pose (schema 4).
#pragma once

#include <cmath>
#include <cstring>
#include <string>

#include "mapfuse/core/error.h"
#include "mapfuse/core/pose.h"

namespace mapfuse::storage {
/// A node pose as stored (schema 4): the rotation matrix row-major, then the translation, 12 float64
/// LE: exact, so a replay at the stored pose fuses the same points as the original fusion.
inline std::string EncodeNodePose(const core::Pose3& T) {
  double v[12];
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) v[3 * r + c] = T.linear()(r, c);
  for (int k = 0; k < 3; ++k) v[9 + k] = T.translation()[k];
  return std::string(reinterpret_cast<const char*>(v), sizeof v);
}
inline core::Pose3 DecodeNodePose(const std::string& bytes) {
  if (bytes.size() != 96) {
    throw core::Error(core::ErrorCode::kStorage, "storage_error", "a stored trajectory node is corrupt");
  }
  double v[12];
  std::memcpy(v, bytes.data(), sizeof v);
  core::Pose3 T = core::Pose3::Identity();
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) T.linear()(r, c) = v[3 * r + c];
  for (int k = 0; k < 3; ++k) T.translation()[k] = v[9 + k];
  for (double x : v) {
    if (!std::isfinite(x)) throw core::Error(core::ErrorCode::kStorage, "storage_error", "a stored trajectory node is corrupt");
  }
  return T;
}
}  // namespace mapfuse::storage
