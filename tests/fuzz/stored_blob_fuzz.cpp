// What the store reads back from SQLite: zstd blobs (storage::Store::Decompress) holding a change
// set (versions, snapshots) or a recorded scan (the measurement log). A damaged database must give
// an error, never a crash or an allocation far beyond the blob. Input: one selector byte (bit 0:
// recorded scan), then the blob.
#include <string>

#include "fuzz_util.h"
#include "mapfuse/core/change_set.h"
#include "mapfuse/core/occupancy_map.h"
#include "mapfuse/storage/store.h"

using namespace mapfuse;

namespace {
// The store's default limit is 4 GiB (a snapshot of a very large map); the decoder's logic is the
// same under a smaller one, and libFuzzer's memory limit stays meaningful.
constexpr uint64_t kMaxDecompressedBytes = 64ull << 20;
}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size < 1) return 0;
  const bool recorded_scan = data[0] & 1;
  const std::string blob(fuzz::AsView(data + 1, size - 1));
  fuzz::ExpectCleanRejection([&] {
    const std::string raw = storage::Store::Decompress(blob, kMaxDecompressedBytes);
    if (raw.size() > kMaxDecompressedBytes) fuzz::Fail("Decompress returned more than its limit");
    if (recorded_scan) {
      (void)core::DecodeRecordedScan(raw);
    } else {
      (void)core::Decode(raw);
    }
  });
  return 0;
}
