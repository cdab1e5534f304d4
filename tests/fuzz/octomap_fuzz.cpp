// OctoMap .bt / .ot import as POST /v1/maps/{id}/octomap runs it: OccupancyMap::ChangesToReplaceWith
// (the public entry point, whatever reader sits behind it), then Apply. Input: one selector byte
// (bit 0: .bt, bits 1-2: the map's resolution), then the file. An accepted file must give a change
// set that the store can keep and read back (the NaN / 17-level imports were accepted and
// then refused at the next start).
#include <array>
#include <sstream>
#include <string>

#include "fuzz_util.h"
#include "mapfuse/core/change_set.h"
#include "mapfuse/core/occupancy_map.h"

namespace {

using namespace mapfuse;

// The resolutions of the seeds (tests/fuzz/make_seeds.cpp; geb079.bt is 0.08 m).
constexpr std::array<double, 4> kResolutions = {0.1, 0.08, 0.05, 0.2};

void CheckAccepted(const core::OccupancyMap::Options& options, const core::ChangeSet& changes) {
  for (const core::LeafChange& c : changes.changes) {
    if (c.address.depth > core::kTreeDepth) fuzz::Fail("imported leaf deeper than the tree");
    if (c.before.is_leaf) fuzz::Fail("a replacement of the empty map has a leaf before");
    if (c.after.is_leaf && !std::isfinite(c.after.log_odds))
      fuzz::Fail("imported leaf with a non-finite value");
  }
  // What Store::CommitVersion writes and the next start decodes.
  try {
    if (!(core::Decode(core::Encode(changes)) == changes))
      fuzz::Fail("imported change set does not round trip");
  } catch (const core::Error& e) {
    fuzz::Fail("imported change set cannot be decoded again", e.what());
  }
  core::OccupancyMap map(options);
  map.Apply(changes);
  if (map.NumLeaves() > changes.size()) fuzz::Fail("Apply made more leaves than the change set holds");
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size < 1) return 0;
  const bool binary = data[0] & 1;
  core::OccupancyMap::Options options;
  options.resolution_m = kResolutions[(data[0] >> 1) & 3];
  const core::OccupancyMap empty(options);
  std::istringstream in(std::string(fuzz::AsView(data + 1, size - 1)));
  fuzz::ExpectCleanRejection([&] {
    const core::ChangeSet changes = empty.ChangesToReplaceWith(in, binary);
    CheckAccepted(options, changes);
  });
  return 0;
}
