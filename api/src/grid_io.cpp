#include "grid_io.h"

#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include <cstdio>

namespace mapfuse::api {
namespace {

unsigned char Pixel(int8_t cell) {
  if (cell < 0) return 205;
  return cell >= 50 ? 0 : 254;
}

}  // namespace

std::string GridToPgm(const core::Grid2d& g) {
  std::string out = "P5\n" + std::to_string(g.width) + " " + std::to_string(g.height) + "\n255\n";
  const size_t header = out.size();
  out.resize(header + static_cast<size_t>(g.width) * g.height);
  for (uint32_t row = 0; row < g.height; ++row) {
    const uint32_t src_row = g.height - 1 - row;
    for (uint32_t col = 0; col < g.width; ++col) {
      out[header + static_cast<size_t>(row) * g.width + col] =
          static_cast<char>(Pixel(g.cells[static_cast<size_t>(src_row) * g.width + col]));
    }
  }
  return out;
}

std::string GridToPng(const core::Grid2d& grid) {
  // PNG has no empty image: an empty map is one unknown pixel.
  core::Grid2d one_unknown;
  if (grid.width == 0 || grid.height == 0) {
    one_unknown = grid;
    one_unknown.width = one_unknown.height = 1;
    one_unknown.cells = {-1};
  }
  const core::Grid2d& g = grid.width == 0 || grid.height == 0 ? one_unknown : grid;
  cv::Mat image(static_cast<int>(g.height), static_cast<int>(g.width), CV_8UC1);
  for (uint32_t row = 0; row < g.height; ++row) {
    const uint32_t src_row = g.height - 1 - row;
    auto* dst = image.ptr<unsigned char>(static_cast<int>(row));
    for (uint32_t col = 0; col < g.width; ++col) dst[col] = Pixel(g.cells[static_cast<size_t>(src_row) * g.width + col]);
  }
  std::vector<unsigned char> buffer;
  cv::imencode(".png", image, buffer);
  return std::string(buffer.begin(), buffer.end());
}

std::string GridToYaml(const core::Grid2d& g, const std::string& image_name) {
  char text[512];
  std::snprintf(text, sizeof text,
                "image: %s\nmode: trinary\nresolution: %.9g\norigin: [%.9g, %.9g, 0.0]\nnegate: 0\n"
                "occupied_thresh: 0.65\nfree_thresh: 0.196\n",
                image_name.c_str(), g.resolution_m, g.origin_m.x(), g.origin_m.y());
  return text;
}

}  // namespace mapfuse::api
