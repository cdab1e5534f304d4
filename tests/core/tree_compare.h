// Test helper: structural and value equality of two OctoMap trees, with a readable first difference.
#pragma once

#include <octomap/OcTree.h>

#include <sstream>
#include <string>

namespace mapfuse::testing {

inline bool CompareNodes(const octomap::OcTree& ta, const octomap::OcTreeNode* a, const octomap::OcTree& tb,
                         const octomap::OcTreeNode* b, int depth, std::string& why) {
  if ((a == nullptr) != (b == nullptr)) {
    why = "node presence differs at depth " + std::to_string(depth);
    return false;
  }
  if (a == nullptr) return true;
  if (a->getLogOdds() != b->getLogOdds()) {
    std::ostringstream s;
    s << "log-odds differ at depth " << depth << ": " << a->getLogOdds() << " vs " << b->getLogOdds();
    why = s.str();
    return false;
  }
  const bool ha = ta.nodeHasChildren(a), hb = tb.nodeHasChildren(b);
  if (ha != hb) {
    why = "leaf vs inner at depth " + std::to_string(depth);
    return false;
  }
  if (!ha) return true;
  for (unsigned i = 0; i < 8; ++i) {
    const auto* ca = ta.nodeChildExists(a, i) ? ta.getNodeChild(a, i) : nullptr;
    const auto* cb = tb.nodeChildExists(b, i) ? tb.getNodeChild(b, i) : nullptr;
    if (!CompareNodes(ta, ca, tb, cb, depth + 1, why)) return false;
  }
  return true;
}

/// Empty string when the trees are identical (structure, every node's log-odds, size); else the first difference.
inline std::string TreeDifference(const octomap::OcTree& a, const octomap::OcTree& b) {
  std::string why;
  if (!CompareNodes(a, a.getRoot(), b, b.getRoot(), 0, why)) return why;
  if (a.size() != b.size()) return "size " + std::to_string(a.size()) + " vs " + std::to_string(b.size());
  return {};
}

}  // namespace mapfuse::testing
