// The relative record of a streamed frame ("MFR1"): magic, T_base_sensor as 12 float64 LE (its
// rotation matrix row-major, then its translation: exact, so a replay fuses the very points the
// original fusion did; a quaternion would round), max range (float64 LE), quantum (float32 LE), point count (varint), then
// per point the zigzag varint deltas of its quantised x, y, z from the previous point (the first
// from 0). Points are sorted by their thinning cell, so neighbours are close and most deltas take one
// byte before zstd.
#include "mapfuse/core/relative_scan.h"

#include <algorithm>
#include <climits>
#include <cstdint>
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

namespace {
// std::round and std::floor without the libm calls (a frame has 300 000 points): the same values
// for every finite double of magnitude below 2^52 (callers check the range first).
double RoundHalfAway(double x) {
  const double t = static_cast<double>(static_cast<int64_t>(x));
  const double f = x - t;  // exact
  if (f >= 0.5) return t + 1.0;
  if (f <= -0.5) return t - 1.0;
  return t;
}
int64_t FloorToInt(double x) {
  const int64_t i = static_cast<int64_t>(x);
  return static_cast<double>(i) > x ? i - 1 : i;
}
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
  if (points_sensor.empty()) return scan;
  // A point's cell is floor(v * (1 / cell)) per axis (a product: a division per coordinate had been
  // a third of a frame's recording).
  const double inv_cell = cell > 0 ? 1.0 / cell : 0.0;
  // Pass 1: finite, and the bounds (division and floor are monotonic, so the bounds of the quanta
  // and cells are those of the coordinates' bounds): no per-point memory.
  float lo_v[3], hi_v[3];
  for (int a = 0; a < 3; ++a) lo_v[a] = hi_v[a] = points_sensor.front()[a];
  for (const Eigen::Vector3f& p : points_sensor) {
    if (!p.allFinite()) ThrowInvalid("invalid_points", "a point is not finite");
    for (int a = 0; a < 3; ++a) {
      lo_v[a] = std::min(lo_v[a], p[a]);
      hi_v[a] = std::max(hi_v[a], p[a]);
    }
  }
  int64_t lo[3], hi[3];
  for (int a = 0; a < 3; ++a) {
    // Beyond 2^31 quanta (2 147 km at 1 mm) a point is far outside any map's volume.
    for (const double v : {double{lo_v[a]}, double{hi_v[a]}}) {
      if (!(std::abs(v / quantum) < kMaxQuanta + 0.5)) {
        ThrowInvalid("out_of_bounds", "a point lies outside the map's representable volume");
      }
      if (cell > 0 && !(std::abs(v * inv_cell) < 4e18)) {
        ThrowInvalid("out_of_bounds", "a point lies too far out for the record's cell size");
      }
    }
    lo[a] = cell > 0 ? FloorToInt(lo_v[a] * inv_cell) : 0;
    hi[a] = cell > 0 ? FloorToInt(hi_v[a] * inv_cell) : 0;
  }
  auto quantise = [&](const Eigen::Vector3f& p) {
    return std::array<int32_t, 3>{static_cast<int32_t>(RoundHalfAway(p[0] / quantum)),
                                  static_cast<int32_t>(RoundHalfAway(p[1] / quantum)),
                                  static_cast<int32_t>(RoundHalfAway(p[2] / quantum))};
  };
  // One point per cell, the first in sensor order; out in z, y, x order of the cells (runs along x).
  // Usually a dense bitmap over the cells' box does it in O(n): a bit per cell marks it taken, and a
  // kept point's place is the number of taken cells before its own (popcounts). A box too large for
  // it (cell 0, or points kilometres apart) is sorted instead.
  constexpr uint64_t kMaxCells = uint64_t{1} << 28;  // 32 MiB of bits
  uint64_t dim[3];
  uint64_t volume = 1;
  bool dense = cell > 0;
  for (int a = 0; a < 3 && dense; ++a) {
    const uint64_t extent = static_cast<uint64_t>(hi[a] - lo[a]);  // |keys| < 4e18: no overflow
    dim[a] = extent + 1;
    if (extent >= kMaxCells) dense = false;
    volume *= dim[a];
    if (volume > kMaxCells) dense = false;
  }
  if (dense) {
    std::vector<uint64_t> taken((volume + 63) / 64, 0);
    std::vector<std::pair<uint64_t, std::array<int32_t, 3>>> kept;  // cell index, quantised point
    kept.reserve(points_sensor.size() / 4);
    for (const Eigen::Vector3f& p : points_sensor) {
      const uint64_t cell_index =
          static_cast<uint64_t>(FloorToInt(p[0] * inv_cell) - lo[0]) +
          dim[0] * (static_cast<uint64_t>(FloorToInt(p[1] * inv_cell) - lo[1]) +
                    dim[1] * static_cast<uint64_t>(FloorToInt(p[2] * inv_cell) - lo[2]));
      uint64_t& word = taken[cell_index >> 6];
      const uint64_t bit = uint64_t{1} << (cell_index & 63);
      if ((word & bit) != 0) continue;
      word |= bit;
      kept.emplace_back(cell_index, quantise(p));
    }
    std::vector<uint32_t> rank(taken.size());
    uint32_t total = 0;
    for (size_t w = 0; w < taken.size(); ++w) {
      rank[w] = total;
      total += static_cast<uint32_t>(__builtin_popcountll(taken[w]));
    }
    scan.points.resize(kept.size());
    for (const auto& [cell_index, q] : kept) {
      const uint64_t below = taken[cell_index >> 6] & ((uint64_t{1} << (cell_index & 63)) - 1);
      scan.points[rank[cell_index >> 6] + static_cast<uint32_t>(__builtin_popcountll(below))] = q;
    }
    return scan;
  }
  struct Entry {
    std::array<int64_t, 3> key;
    std::array<int32_t, 3> q;
  };
  std::vector<Entry> entries(points_sensor.size());
  for (size_t i = 0; i < points_sensor.size(); ++i) {
    const Eigen::Vector3f& p = points_sensor[i];
    entries[i].q = quantise(p);
    for (int a = 0; a < 3; ++a) entries[i].key[a] = cell > 0 ? FloorToInt(p[a] * inv_cell) : entries[i].q[a];
  }
  std::vector<uint32_t> order(entries.size());
  std::iota(order.begin(), order.end(), 0u);
  auto less = [&](uint32_t ia, uint32_t ib) {
    const auto& a = entries[ia].key;
    const auto& b = entries[ib].key;
    if (a[2] != b[2]) return a[2] < b[2];
    if (a[1] != b[1]) return a[1] < b[1];
    if (a[0] != b[0]) return a[0] < b[0];
    return ia < ib;
  };
  std::sort(order.begin(), order.end(), less);
  scan.points.reserve(entries.size());
  for (size_t i = 0; i < order.size(); ++i) {
    if (i > 0 && entries[order[i]].key == entries[order[i - 1]].key) continue;
    scan.points.push_back(entries[order[i]].q);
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
