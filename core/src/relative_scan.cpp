// The relative record of a streamed frame ("MFR1"): magic, T_base_sensor as 12 float64 LE (its
// rotation matrix row-major, then its translation: exact, so a replay fuses the very points the
// original fusion did; a quaternion would round), max range (float64 LE), quantum (float32 LE), point count (varint), then
// per point the zigzag varint deltas of its quantised x, y, z from the previous point (the first
// from 0). Points are sorted by their thinning cell, so neighbours are close and most deltas take one
// byte before zstd.
#include "mapfuse/core/relative_scan.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <numeric>

#include "codec_util.h"
#include "mapfuse/core/error.h"

namespace mapfuse::core {
namespace {

constexpr char kMagic[4] = {'M', 'F', 'R', '1'};

[[noreturn]] void Corrupt(const char* what) {
  ThrowInvalid("invalid_measurement", std::string("corrupt relative record: ") + what);
}

uint64_t GetVarint(std::string_view in, size_t& pos) { return codec::GetVarint(in, pos, Corrupt); }
using codec::PutRaw;
using codec::PutVarint;
template <class T>
T GetRaw(std::string_view in, size_t& pos) {
  return codec::GetRaw<T>(in, pos, Corrupt);
}

uint64_t ZigZag(int64_t v) { return (static_cast<uint64_t>(v) << 1) ^ static_cast<uint64_t>(v >> 63); }
int64_t UnZigZag(uint64_t v) { return static_cast<int64_t>(v >> 1) ^ -static_cast<int64_t>(v & 1); }

constexpr double kMaxQuanta = 2147483647.0;

}  // namespace

RelativeScan MakeRelativeScan(const Points3f& points_sensor, const Pose3& T_base_sensor, double max_range_m,
                              const RelativeScanOptions& options) {
  if (!(options.quantum_m >= 1e-4 && options.quantum_m <= 0.01) || !(options.cell_m >= 0.0) ||
      !(options.cell_m <= 10.0)) {
    ThrowInvalid("invalid_options", "record quantum must be in [1e-4, 0.01] m and cell in [0, 10] m");
  }
  RelativeScan scan;
  scan.T_base_sensor = T_base_sensor;
  scan.max_range_m = max_range_m;
  scan.quantum_m = static_cast<float>(options.quantum_m);
  const double quantum = scan.quantum_m;
  const double cell = options.cell_m;
  struct Entry {
    std::array<int64_t, 3> key;
    std::array<int32_t, 3> q;
    uint32_t index;
  };
  std::vector<Entry> entries;
  entries.reserve(points_sensor.size());
  for (size_t i = 0; i < points_sensor.size(); ++i) {
    const Eigen::Vector3f& p = points_sensor[i];
    Entry e;
    for (int a = 0; a < 3; ++a) {
      const double v = p[a];
      const double q = std::round(v / quantum);
      if (!std::isfinite(v)) ThrowInvalid("invalid_points", "a point is not finite");
      // Beyond 2^31 quanta (2 147 km at 1 mm) a point is far outside any map's volume.
      if (!(std::abs(q) <= kMaxQuanta)) ThrowInvalid("out_of_bounds", "a point lies outside the map's representable volume");
      e.q[a] = static_cast<int32_t>(q);
      e.key[a] = cell > 0 ? static_cast<int64_t>(std::floor(v / cell)) : e.q[a];
    }
    e.index = static_cast<uint32_t>(i);
    entries.push_back(e);
  }
  // z, y, x order (runs along x); the first point in sensor order keeps its cell.
  auto less = [](const Entry& a, const Entry& b) {
    if (a.key[2] != b.key[2]) return a.key[2] < b.key[2];
    if (a.key[1] != b.key[1]) return a.key[1] < b.key[1];
    if (a.key[0] != b.key[0]) return a.key[0] < b.key[0];
    return a.index < b.index;
  };
  std::sort(entries.begin(), entries.end(), less);
  scan.points.reserve(entries.size());
  for (size_t i = 0; i < entries.size(); ++i) {
    if (i > 0 && entries[i].key == entries[i - 1].key) continue;
    scan.points.push_back(entries[i].q);
  }
  return scan;
}

Points3f PointsInMap(const RelativeScan& scan, const Pose3& T_map_base) {
  const Pose3 T_map_sensor = T_map_base * scan.T_base_sensor;
  const Eigen::Matrix3d R = T_map_sensor.linear();
  const Eigen::Vector3d t = T_map_sensor.translation();
  const double quantum = scan.quantum_m;
  Points3f out;
  out.reserve(scan.points.size());
  for (const auto& q : scan.points) {
    const Eigen::Vector3d p(q[0] * quantum, q[1] * quantum, q[2] * quantum);
    out.emplace_back((R * p + t).cast<float>());
  }
  return out;
}

Eigen::Vector3f OriginInMap(const RelativeScan& scan, const Pose3& T_map_base) {
  return (T_map_base * scan.T_base_sensor).translation().cast<float>();
}

bool IsRelativeScan(std::string_view bytes) {
  return bytes.size() >= sizeof(kMagic) && std::memcmp(bytes.data(), kMagic, sizeof(kMagic)) == 0;
}

std::string EncodeRelativeScan(const RelativeScan& scan) {
  std::string out(kMagic, sizeof(kMagic));
  out.reserve(80 + 3 * scan.points.size());
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) PutRaw(out, scan.T_base_sensor.linear()(r, c));
  for (int k = 0; k < 3; ++k) PutRaw(out, scan.T_base_sensor.translation()[k]);
  PutRaw(out, scan.max_range_m);
  PutRaw(out, scan.quantum_m);
  PutVarint(out, scan.points.size());
  std::array<int64_t, 3> previous{0, 0, 0};
  for (const auto& q : scan.points) {
    for (int a = 0; a < 3; ++a) {
      PutVarint(out, ZigZag(q[a] - previous[a]));
      previous[a] = q[a];
    }
  }
  return out;
}

RelativeScan DecodeRelativeScan(std::string_view bytes) {
  if (!IsRelativeScan(bytes)) Corrupt("bad magic");
  size_t pos = sizeof(kMagic);
  RelativeScan scan;
  Pose3 T = Pose3::Identity();
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) T.linear()(r, c) = GetRaw<double>(bytes, pos);
  for (int k = 0; k < 3; ++k) T.translation()[k] = GetRaw<double>(bytes, pos);
  if (!T.matrix().allFinite()) Corrupt("non-finite sensor pose");
  // A rotation: orthonormal with determinant 1 (to rounding).
  const Eigen::Matrix3d R = T.linear();
  if (!((R * R.transpose() - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff() < 1e-6) ||
      !(std::abs(R.determinant() - 1.0) < 1e-6)) {
    Corrupt("sensor pose is not a rotation");
  }
  if (!(T.translation().cwiseAbs().maxCoeff() < 1e6)) Corrupt("sensor offset out of range");
  scan.T_base_sensor = T;
  scan.max_range_m = GetRaw<double>(bytes, pos);
  if (std::isnan(scan.max_range_m)) Corrupt("NaN max range");
  scan.quantum_m = GetRaw<float>(bytes, pos);
  if (!(scan.quantum_m >= 1e-4f && scan.quantum_m <= 0.01f)) Corrupt("quantum out of range");
  const uint64_t n = GetVarint(bytes, pos);
  if (n > (bytes.size() - pos) / 3) Corrupt("count larger than the data");
  scan.points.reserve(n);
  std::array<int64_t, 3> previous{0, 0, 0};
  for (uint64_t i = 0; i < n; ++i) {
    std::array<int32_t, 3> q;
    for (int a = 0; a < 3; ++a) {
      const uint64_t raw = GetVarint(bytes, pos);
      if (raw > (uint64_t{1} << 33)) Corrupt("delta out of range");
      const int64_t v = previous[a] + UnZigZag(raw);
      if (v > INT32_MAX || v < -INT32_MAX) Corrupt("point out of range");
      q[a] = static_cast<int32_t>(v);
      previous[a] = v;
    }
    scan.points.push_back(q);
  }
  if (pos != bytes.size()) Corrupt("trailing bytes");
  return scan;
}

}  // namespace mapfuse::core
