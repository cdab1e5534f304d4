// The measurement log's record codecs: map-frame records (core::DecodeRecordedScan, "MFS1") and the
// relative records of streamed frames (core::DecodeRelativeScan, "MFR1", docs/refusion.md). Hostile
// bytes, and for what is accepted the invariants replay relies on (sorted unique 48-bit Morton codes,
// finite origin and pose, Encode then Decode giving the same record), then a replay onto a small map
// (a relative record at a node pose taken from the input).
#include <cstring>
#include <memory>
#include <string>

#include "fuzz_util.h"
#include "mapfuse/core/occupancy_map.h"
#include "mapfuse/core/relative_scan.h"

using namespace mapfuse;

namespace {
// Each end point is a ray of up to 65536 voxels: keep inputs fast.
constexpr size_t kMaxReplayedEndpoints = 16;

void RelativeRecord(std::string_view bytes) {
  const core::RelativeScan scan = core::DecodeRelativeScan(bytes);
  if (!scan.T_base_sensor.matrix().allFinite()) fuzz::Fail("decoded a non-finite sensor pose");
  if (!(scan.quantum_m >= 1e-4f && scan.quantum_m <= 0.01f)) fuzz::Fail("decoded a quantum out of range");
  const core::RelativeScan again = core::DecodeRelativeScan(core::EncodeRelativeScan(scan));
  if (again.points != scan.points || again.quantum_m != scan.quantum_m ||
      again.T_base_sensor.matrix() != scan.T_base_sensor.matrix() ||
      std::memcmp(&again.max_range_m, &scan.max_range_m, sizeof(double)) != 0) {
    fuzz::Fail("DecodeRelativeScan(EncodeRelativeScan(scan)) != scan");
  }
  if (scan.points.size() <= kMaxReplayedEndpoints) {
    core::OccupancyMap::Options options;
    options.resolution_m = 0.5;
    core::OccupancyMap map(options);
    core::RecordedScan record;
    record.relative = std::make_shared<const core::RelativeScan>(scan);
    record.node = core::RecordedScan::Node{"s", 1, 0, scan.T_base_sensor};  // any finite pose will do
    (void)map.Replay(record);
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string_view bytes = fuzz::AsView(data, size);
  if (core::IsRelativeScan(bytes)) {
    fuzz::ExpectCleanRejection([&] { RelativeRecord(bytes); });
    return 0;
  }
  fuzz::ExpectCleanRejection([&] {
    const core::RecordedScan scan = core::DecodeRecordedScan(bytes);
    for (size_t i = 0; i < scan.endpoints.size(); ++i) {
      if (scan.endpoints[i] >= (uint64_t{1} << 48)) fuzz::Fail("decoded a Morton code beyond 48 bits");
      if (i > 0 && !(scan.endpoints[i - 1] < scan.endpoints[i])) fuzz::Fail("decoded codes not increasing");
    }
    if (!scan.origin_map.allFinite()) fuzz::Fail("decoded a non-finite origin");
    const core::RecordedScan again = core::DecodeRecordedScan(core::EncodeRecordedScan(scan));
    if (again.endpoints != scan.endpoints || again.origin_map != scan.origin_map ||
        std::memcmp(&again.max_range_m, &scan.max_range_m, sizeof(double)) != 0) {
      fuzz::Fail("Decode(Encode(scan)) != scan");
    }
    if (scan.endpoints.size() <= kMaxReplayedEndpoints) {
      // A stored record replays (merges, re-fusion) whatever its range: NaN or huge included.
      core::OccupancyMap::Options options;
      options.resolution_m = 0.5;
      core::OccupancyMap map(options);
      (void)map.Replay(scan);
    }
  });
  return 0;
}
