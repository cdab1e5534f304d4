#include "mapfuse/storage/history.h"

namespace mapfuse::storage {

bool SnapshotDue(const SnapshotPolicy& policy, const HistorySinceSnapshot& since, uint64_t changed_leaves,
                 uint64_t map_leaves) {
  // The history a rebuild of the new version would read: everything since the snapshot, and it.
  const uint64_t versions = since.versions + 1;
  const uint64_t leaves = since.changed_leaves + changed_leaves;
  if (policy.every_changed_leaves > 0 && leaves >= policy.every_changed_leaves) return true;
  if (policy.history_ratio <= 0) return false;
  const double work =
      static_cast<double>(leaves) + static_cast<double>(policy.version_cost_leaves) * versions;
  return work >= policy.history_ratio * static_cast<double>(map_leaves);
}

}  // namespace mapfuse::storage
