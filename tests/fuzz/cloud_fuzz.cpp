// Point cloud uploads (api/src/cloud_io.h, private to mapfuse_api): PCD (ascii, binary,
// binary_compressed) and PLY as POST /v1/maps/{id}/scans and initial-guess uploads read them: our
// header checks, then PCL's readers. Input: one selector byte (bit 0: PLY), then the file. The XYZ
// reader of initial-guess uploads is private to initial_guess.cpp; api_fuzz reaches it
// (POST .../initial-guess?format=xyz).
#include "cloud_io.h"
#include "fuzz_util.h"

using namespace mapfuse;

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size < 1) return 0;
  const api::CloudFormat format = (data[0] & 1) ? api::CloudFormat::kPly : api::CloudFormat::kPcd;
  const std::string bytes(fuzz::AsView(data + 1, size - 1));
  fuzz::ExpectCleanRejection([&] {
    const api::LoadedCloud cloud = api::ReadCloud(bytes, format);
    for (const auto& p : cloud.points) {
      if (!p.allFinite()) fuzz::Fail("accepted a non-finite point");
    }
  });
  return 0;
}
