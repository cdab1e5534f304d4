// Private: a strict reader of OctoMap's .bt and .ot files (see octomap_io.cpp for the format).
#pragma once

#include <cstdint>
#include <string_view>

#include "mapfuse/core/occupancy_map.h"
#include "tree.h"

namespace mapfuse::core::detail {

/// Reads a whole .bt or .ot file into `tree`, which must be empty and configured with the map's
/// resolution and sensor model (its clamping bounds give .bt leaves their values and bound .ot
/// values). Throws Error(kInvalidArgument, "invalid_octomap" | "resolution_mismatch") naming what is
/// wrong and the byte offset, or Error(kUnprocessable, "map_too_large") when the header declares
/// more than `max_nodes` nodes (checked before any node is built).
void ReadOctomap(std::string_view file, OctomapFormat format, uint64_t max_nodes, Tree& tree);

}  // namespace mapfuse::core::detail
