// The stored form of a RecordedScan ("MFS1"): magic, origin (3 x float32 LE), max range (float64 LE),
// end point count (varint), then the sorted Morton codes as varint deltas (the first from 0). Sorted
// codes of a scan's surface are close together, so most deltas take one or two bytes before zstd.
#include <cmath>
#include <cstring>
#include <string>

#include "codec_util.h"
#include "mapfuse/core/error.h"
#include "mapfuse/core/occupancy_map.h"

namespace mapfuse::core {
namespace {

constexpr char kMagic[4] = {'M', 'F', 'S', '1'};

[[noreturn]] void Corrupt(const char* what) {
  ThrowInvalid("invalid_measurement", std::string("corrupt recorded scan: ") + what);
}

uint64_t GetVarint(std::string_view in, size_t& pos) { return codec::GetVarint(in, pos, Corrupt); }
using codec::PutRaw;
using codec::PutVarint;
template <class T>
T GetRaw(std::string_view in, size_t& pos) {
  return codec::GetRaw<T>(in, pos, Corrupt);
}

}  // namespace

std::string EncodeRecordedScan(const RecordedScan& scan) {
  std::string out(kMagic, sizeof(kMagic));
  out.reserve(32 + 2 * scan.endpoints.size());
  for (int i = 0; i < 3; ++i) PutRaw(out, scan.origin_map[i]);
  PutRaw(out, scan.max_range_m);
  PutVarint(out, scan.endpoints.size());
  uint64_t previous = 0;
  for (uint64_t code : scan.endpoints) {
    PutVarint(out, code - previous);
    previous = code;
  }
  return out;
}

RecordedScan DecodeRecordedScan(std::string_view bytes) {
  if (bytes.size() < sizeof(kMagic) || std::memcmp(bytes.data(), kMagic, sizeof(kMagic)) != 0)
    Corrupt("bad magic");
  size_t pos = sizeof(kMagic);
  RecordedScan scan;
  for (int i = 0; i < 3; ++i) scan.origin_map[i] = GetRaw<float>(bytes, pos);
  scan.max_range_m = GetRaw<double>(bytes, pos);
  const uint64_t n = GetVarint(bytes, pos);
  if (n > bytes.size() - pos) Corrupt("count larger than the data");
  scan.endpoints.reserve(n);
  uint64_t code = 0;
  for (uint64_t i = 0; i < n; ++i) {
    const uint64_t delta = GetVarint(bytes, pos);
    if (i > 0 && delta == 0) Corrupt("codes not strictly increasing");
    if (delta >= (uint64_t{1} << 48) - code) Corrupt("code out of range");  // (also no wrap-around)
    code += delta;
    scan.endpoints.push_back(code);
  }
  if (pos != bytes.size()) Corrupt("trailing bytes");
  if (!scan.origin_map.allFinite()) Corrupt("non-finite origin");
  // -1 (or any negative value) means unlimited; NaN would silently mean the same.
  if (std::isnan(scan.max_range_m)) Corrupt("NaN max range");
  return scan;
}

}  // namespace mapfuse::core
