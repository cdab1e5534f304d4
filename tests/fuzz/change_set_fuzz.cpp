// The change-set codec (core/change_set.h, docs/formats/diff.md): Decode on hostile bytes, and for
// what it accepts the invariants the rest of the code relies on (sorted unique addresses, no no-op
// change, Encode giving the same bytes back, Inverse and Compose well defined).
#include <cmath>
#include <string>

#include "fuzz_util.h"
#include "mapfuse/core/change_set.h"

using namespace mapfuse;

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string_view bytes = fuzz::AsView(data, size);
  fuzz::ExpectCleanRejection([&] {
    const core::ChangeSet changes = core::Decode(bytes);
    for (size_t i = 1; i < changes.size(); ++i) {
      if (!(changes.changes[i - 1].address.Packed() < changes.changes[i].address.Packed())) {
        fuzz::Fail("decoded addresses not strictly increasing");
      }
    }
    for (const auto& c : changes.changes) {
      if (c.before == c.after) fuzz::Fail("decoded a no-op change");
      if (c.address.depth > core::kTreeDepth) fuzz::Fail("decoded an address deeper than the tree");
      if ((c.before.is_leaf && !std::isfinite(c.before.log_odds)) ||
          (c.after.is_leaf && !std::isfinite(c.after.log_odds))) {
        fuzz::Fail("decoded a non-finite log-odds");
      }
    }
    // Byte equality would be too strict (an overlong varint decodes to the same value); the values must.
    if (!(core::Decode(core::Encode(changes)) == changes)) fuzz::Fail("Decode(Encode(changes)) != changes");
    const core::ChangeSet inverse = core::Inverse(changes);
    if (!(core::Inverse(inverse) == changes)) fuzz::Fail("Inverse is not an involution");
    if (!core::Compose(changes, inverse).empty())
      fuzz::Fail("a change composed with its inverse is not empty");
  });
  return 0;
}
