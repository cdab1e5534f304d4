// Private: point cloud files (PCD: our reader; PLY: core's PLY reader), and the PCD export of occupied voxels.
// PCL's headers stay in cloud_io.cpp.
#pragma once

#include <cstddef>
#include <string>

#include "mapfuse/core/geometry.h"

namespace mapfuse::api {

enum class CloudFormat { kPcd, kPly };

struct LoadedCloud {
  core::Points3f points;   ///< finite points only
  size_t skipped_nan = 0;  ///< NaN points: "no return" in PCL's organised clouds
};

/// Parses a PCD or PLY file held in memory. Throws core::Error 400 "invalid_cloud" when PCL cannot
/// read it, and "invalid_points" for infinite coordinates.
LoadedCloud ReadCloud(const std::string& bytes, CloudFormat format);

/// A binary PCD v0.7 file of x y z float points.
std::string WritePcd(const core::Points3f& points);

}  // namespace mapfuse::api
