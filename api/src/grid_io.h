// Private: 2D occupancy grids in ROS map_server conventions (PGM + YAML), PNG and JSON.
#pragma once

#include <string>

#include "mapfuse/core/occupancy_map.h"

namespace mapfuse::api {

/// P5 PGM, top row = highest y: 0 occupied, 254 free, 205 unknown (map_server trinary, negate 0).
std::string GridToPgm(const core::Grid2d& grid);
/// 8-bit grey PNG with the PGM's pixel values (OpenCV's encoder).
std::string GridToPng(const core::Grid2d& grid);
/// map_server YAML metadata for `image_name`.
std::string GridToYaml(const core::Grid2d& grid, const std::string& image_name);

}  // namespace mapfuse::api
