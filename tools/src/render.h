// A small software renderer for `mapfuse render`: occupied leaves drawn as cubes, coloured by height.
// Private to the tools (it exposes cv::Mat); network-free so that it is unit-tested on its own.
#pragma once

#include <array>
#include <cstdint>
#include <opencv2/core.hpp>
#include <optional>
#include <string>
#include <vector>

namespace mapfuse::tools {

/// One leaf to draw: an axis-aligned cube in the map frame.
struct RenderVoxel {
  std::array<double, 3> center_m{};
  double size_m = 0.0;  ///< > 0 and finite
};

/// Preset camera directions; azimuth_deg / elevation_deg override them.
enum class RenderView : uint8_t {
  kIso,    ///< from the -x, -y, +z octant (azimuth -135 deg, elevation 35 deg)
  kTop,    ///< straight down, +x right, +y up (azimuth -90 deg, elevation 90 deg)
  kFront,  ///< horizontal, looking along +y, +x right, +z up (azimuth -90 deg, elevation 0 deg)
};

/// How to draw; checked by RenderVoxels.
struct RenderOptions {
  int width_px = 1200;  ///< 16..8192
  int height_px = 900;  ///< 16..8192
  RenderView view = RenderView::kIso;
  /// Camera direction: the camera sits towards (cos el cos az, cos el sin az, sin el) from the scene,
  /// in degrees; unset takes the view's value. Elevation in -90..90.
  std::optional<double> azimuth_deg;
  std::optional<double> elevation_deg;
  bool perspective = false;  ///< false: orthographic
  /// Colour scale (RViz-style rainbow, blue at z_min to red at z_max; voxel centres outside are
  /// clamped); unset ends come from the voxels' centres.
  std::optional<double> z_min_m;
  std::optional<double> z_max_m;
  bool legend = true;  ///< a colour bar with the z range in metres on the right
};

/// The rainbow colour of t in [0, 1] (clamped) as 8-bit BGR: hue 240 deg (blue) at 0 down to 0 deg (red)
/// at 1 through cyan, green and yellow, at full saturation and value (RViz's palette without its magenta
/// end).
[[nodiscard]] std::array<uint8_t, 3> RainbowBgr(double t);

/// Draws `voxels` on a white CV_8UC3 (BGR) image of the given size: each a cube of its size, faces
/// facing the camera painted far to near (painter's algorithm) with a fixed shade per face direction,
/// faces between two same-size neighbours skipped; the camera frames the voxels' bounding box. Throws
/// InputError for no voxels, a voxel with a bad size or centre, or bad options. Pure function, thread safe.
[[nodiscard]] cv::Mat RenderVoxels(const std::vector<RenderVoxel>& voxels, const RenderOptions& options);

/// The image as PNG bytes. Throws InputError if OpenCV cannot encode it.
[[nodiscard]] std::string EncodePng(const cv::Mat& image);

}  // namespace mapfuse::tools
