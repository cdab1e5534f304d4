// The measurement log's record codec (core::DecodeRecordedScan): hostile bytes, and for what it
// accepts the invariants replay relies on (sorted unique 48-bit Morton codes, finite origin, Encode then
// Decode giving the same record), then a replay onto a small map.
#include <cstring>
#include <string>

#include "fuzz_util.h"
#include "mapfuse/core/occupancy_map.h"

using namespace mapfuse;

namespace {
// Each end point is a ray of up to 65536 voxels: keep inputs fast.
constexpr size_t kMaxReplayedEndpoints = 16;
}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string_view bytes = fuzz::AsView(data, size);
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
