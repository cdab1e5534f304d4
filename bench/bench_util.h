// Shared by the fusion benchmarks: the median of timed runs and node-for-node tree equality.
#pragma once

#include <octomap/OcTree.h>

#include <algorithm>
#include <chrono>
#include <functional>
#include <vector>

namespace mapfuse::bench {

/// Median wall time in ms of `repeats` runs of `run`, each after an untimed `setup`.
inline double MedianMs(int repeats, const std::function<void()>& setup, const std::function<void()>& run) {
  std::vector<double> ms;
  for (int i = 0; i < repeats; ++i) {
    setup();
    const auto t0 = std::chrono::steady_clock::now();
    run();
    ms.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
  }
  std::sort(ms.begin(), ms.end());
  return ms[ms.size() / 2];
}

/// Same nodes, depths and log-odds in the same order.
inline bool SameTree(const octomap::OcTree& a, const octomap::OcTree& b) {
  if (a.size() != b.size() || a.getNumLeafNodes() != b.getNumLeafNodes()) return false;
  auto ia = a.begin_tree(), ea = a.end_tree();
  auto ib = b.begin_tree(), eb = b.end_tree();
  for (; ia != ea && ib != eb; ++ia, ++ib) {
    if (ia.getKey() != ib.getKey() || ia.getDepth() != ib.getDepth() || ia->getLogOdds() != ib->getLogOdds())
      return false;
  }
  return ia == ea && ib == eb;
}

}  // namespace mapfuse::bench
