// Painter's-algorithm voxel renderer. Cubes are sorted by the depth of their centres, far to near,
// and each draws only its faces that look towards the camera (at most three, which never overlap
// one another); for cubes on one grid this order is exact, for leaves of mixed sizes it can misorder
// a few faces where a large leaf borders small ones.
#include "render.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <numbers>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <unordered_set>

#include "mapfuse/tools/text.h"

namespace mapfuse::tools {
namespace {

constexpr int kMinSidePx = 16;
constexpr int kMaxSidePx = 8192;
constexpr double kFillShare = 0.9;        ///< of the drawing area the scene's bounding box may take
constexpr double kFieldOfViewDeg = 40.0;  ///< perspective camera
constexpr double kEdgeMinPx = 10.0;       ///< voxels drawn at least this large get darker outlines
constexpr double kEdgeShade = 0.8;
constexpr int kSubpixelBits = 4;  ///< cv::fillConvexPoly shift
// Per-face shade by outward normal: light from above, a little from -x, -y.
constexpr double kShadeTop = 1.0, kShadeBottom = 0.55, kShadeX = 0.85, kShadeY = 0.7;

struct Vec3 {
  double x = 0, y = 0, z = 0;
  Vec3 operator+(const Vec3& o) const { return {x + o.x, y + o.y, z + o.z}; }
  Vec3 operator-(const Vec3& o) const { return {x - o.x, y - o.y, z - o.z}; }
  Vec3 operator*(double s) const { return {x * s, y * s, z * s}; }
  [[nodiscard]] double Dot(const Vec3& o) const { return x * o.x + y * o.y + z * o.z; }
  [[nodiscard]] double Norm() const { return std::sqrt(Dot(*this)); }
  [[nodiscard]] double operator[](int a) const { return a == 0 ? x : a == 1 ? y : z; }
};

Vec3 Axis(int a, double s) { return {a == 0 ? s : 0.0, a == 1 ? s : 0.0, a == 2 ? s : 0.0}; }

Vec3 Cross(const Vec3& a, const Vec3& b) {
  return {a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x};
}

/// Orthographic or perspective camera looking at `centre` from direction `towards_camera`.
class Camera {
 public:
  Camera(double azimuth_deg, double elevation_deg, const Vec3& centre, double radius, bool perspective)
      : centre_(centre), perspective_(perspective) {
    const double az = azimuth_deg * std::numbers::pi / 180.0;
    const double el = elevation_deg * std::numbers::pi / 180.0;
    back_ = {std::cos(el) * std::cos(az), std::cos(el) * std::sin(az), std::sin(el)};
    right_ = {-std::sin(az), std::cos(az), 0.0};
    up_ = Cross(back_, right_);
    // Far enough for the bounding sphere to fit the field of view.
    distance_ = std::max(radius, 1e-9) / std::sin(kFieldOfViewDeg * std::numbers::pi / 360.0);
    eye_ = centre_ + back_ * distance_;
  }

  /// Screen coordinates before fitting (metres at the scene's centre plane; y up).
  [[nodiscard]] std::array<double, 2> Project(const Vec3& p) const {
    const Vec3 q = p - centre_;
    double s = 1.0;
    if (perspective_) s = distance_ / std::max(distance_ - back_.Dot(q), 1e-9 * distance_);
    return {right_.Dot(q) * s, up_.Dot(q) * s};
  }

  /// Larger is nearer the camera.
  [[nodiscard]] double Nearness(const Vec3& p) const {
    return perspective_ ? -(eye_ - p).Norm() : back_.Dot(p - centre_);
  }

  /// Whether a face with this outward normal through `point` faces the camera.
  [[nodiscard]] bool Faces(const Vec3& normal, const Vec3& point) const {
    return perspective_ ? normal.Dot(eye_ - point) > 0.0 : normal.Dot(back_) > 1e-9;
  }

 private:
  Vec3 centre_;
  bool perspective_;
  Vec3 back_, right_, up_, eye_;
  double distance_ = 1.0;
};

struct CellKey {
  int64_t i, j, k;
  double size;
  bool operator==(const CellKey&) const = default;
};

struct CellKeyHash {
  size_t operator()(const CellKey& c) const {
    uint64_t bits = 0;
    std::memcpy(&bits, &c.size, sizeof bits);
    uint64_t h = bits;
    for (const int64_t v : {c.i, c.j, c.k}) h = h * 1000003u ^ static_cast<uint64_t>(v);
    return static_cast<size_t>(h);
  }
};

CellKey KeyOf(const Vec3& centre, double size) {
  return {std::llround(centre.x / size - 0.5), std::llround(centre.y / size - 0.5),
          std::llround(centre.z / size - 0.5), size};
}

void Validate(const std::vector<RenderVoxel>& voxels, const RenderOptions& o) {
  if (voxels.empty()) throw InputError("nothing to render: no voxels");
  for (const RenderVoxel& v : voxels) {
    if (!(v.size_m > 0.0) || !std::isfinite(v.size_m) || !std::isfinite(v.center_m[0]) ||
        !std::isfinite(v.center_m[1]) || !std::isfinite(v.center_m[2])) {
      throw InputError("a voxel has a non-finite centre or a size that is not > 0");
    }
  }
  if (o.width_px < kMinSidePx || o.width_px > kMaxSidePx || o.height_px < kMinSidePx ||
      o.height_px > kMaxSidePx)
    throw InputError("image width and height must be in 16..8192 pixels");
  if (o.azimuth_deg && !std::isfinite(*o.azimuth_deg)) throw InputError("azimuth must be finite");
  if (o.elevation_deg && !(*o.elevation_deg >= -90.0 && *o.elevation_deg <= 90.0))
    throw InputError("elevation must be in -90..90 degrees");
  if ((o.z_min_m && !std::isfinite(*o.z_min_m)) || (o.z_max_m && !std::isfinite(*o.z_max_m)))
    throw InputError("z range must be finite");
  if (o.z_min_m && o.z_max_m && *o.z_max_m < *o.z_min_m) throw InputError("z max must be >= z min");
}

cv::Scalar Shaded(const std::array<uint8_t, 3>& bgr, double shade) {
  return cv::Scalar(bgr[0] * shade, bgr[1] * shade, bgr[2] * shade);
}

std::string Metres(double z) {
  char buffer[32];
  std::snprintf(buffer, sizeof buffer, "%.2f m", z);
  return buffer;
}

void DrawLegend(cv::Mat& image, int left, double z_min, double z_max) {
  const int top = image.rows / 10, bottom = image.rows - image.rows / 10;
  const int bar_left = left + 12, bar_right = bar_left + std::max(8, image.cols / 60);
  for (int y = top; y <= bottom; ++y) {
    const double t = bottom == top ? 0.0 : static_cast<double>(bottom - y) / (bottom - top);
    const std::array<uint8_t, 3> c = RainbowBgr(t);
    cv::line(image, {bar_left, y}, {bar_right, y}, cv::Scalar(c[0], c[1], c[2]));
  }
  cv::rectangle(image, {bar_left, top}, {bar_right, bottom}, cv::Scalar(0, 0, 0));
  const double font = std::clamp(image.rows / 1800.0, 0.35, 0.8);
  const int text_left = bar_right + 6;
  const auto label = [&](double z, int y) {
    cv::putText(image, Metres(z), {text_left, y + 4}, cv::FONT_HERSHEY_SIMPLEX, font, cv::Scalar(0, 0, 0), 1,
                cv::LINE_AA);
  };
  label(z_max, top);
  label((z_min + z_max) / 2, (top + bottom) / 2);
  label(z_min, bottom);
  cv::putText(image, "z", {bar_left, top - 8}, cv::FONT_HERSHEY_SIMPLEX, font, cv::Scalar(0, 0, 0), 1,
              cv::LINE_AA);
}

}  // namespace

std::array<uint8_t, 3> RainbowBgr(double t) {
  t = std::isfinite(t) ? std::clamp(t, 0.0, 1.0) : 0.0;
  const double h = (1.0 - t) * 4.0;  // hue / 60 deg: 4 = blue, 0 = red
  double r = 0, g = 0, b = 0;
  if (h < 1.0) {
    r = 1, g = h;  // red -> yellow
  } else if (h < 2.0) {
    r = 2.0 - h, g = 1;  // yellow -> green
  } else if (h < 3.0) {
    g = 1, b = h - 2.0;  // green -> cyan
  } else {
    g = 4.0 - h, b = 1;  // cyan -> blue
  }
  const auto byte = [](double v) { return static_cast<uint8_t>(std::lround(255.0 * v)); };
  return {byte(b), byte(g), byte(r)};
}

cv::Mat RenderVoxels(const std::vector<RenderVoxel>& voxels, const RenderOptions& options) {
  Validate(voxels, options);
  double default_azimuth = -135.0, default_elevation = 35.0;
  if (options.view == RenderView::kTop) default_azimuth = -90.0, default_elevation = 90.0;
  if (options.view == RenderView::kFront) default_azimuth = -90.0, default_elevation = 0.0;

  Vec3 lo{INFINITY, INFINITY, INFINITY}, hi{-INFINITY, -INFINITY, -INFINITY};
  double z_lo = INFINITY, z_hi = -INFINITY;
  std::unordered_set<CellKey, CellKeyHash> cells;
  cells.reserve(voxels.size());
  for (const RenderVoxel& v : voxels) {
    const Vec3 c{v.center_m[0], v.center_m[1], v.center_m[2]};
    const double h = v.size_m / 2;
    lo = {std::min(lo.x, c.x - h), std::min(lo.y, c.y - h), std::min(lo.z, c.z - h)};
    hi = {std::max(hi.x, c.x + h), std::max(hi.y, c.y + h), std::max(hi.z, c.z + h)};
    z_lo = std::min(z_lo, c.z);
    z_hi = std::max(z_hi, c.z);
    cells.insert(KeyOf(c, v.size_m));
  }
  const double z_min = options.z_min_m.value_or(options.z_max_m ? std::min(z_lo, *options.z_max_m) : z_lo);
  const double z_max = options.z_max_m.value_or(std::max(z_hi, z_min));
  const Vec3 centre = (lo + hi) * 0.5;
  const Camera camera(options.azimuth_deg.value_or(default_azimuth),
                      options.elevation_deg.value_or(default_elevation), centre, (hi - lo).Norm() / 2,
                      options.perspective);

  // Fit the projected bounding box into the drawing area (left of the legend).
  const int legend_px = options.legend ? std::min(170, options.width_px / 3) : 0;
  const int draw_w = options.width_px - legend_px, draw_h = options.height_px;
  double sx_lo = INFINITY, sx_hi = -INFINITY, sy_lo = INFINITY, sy_hi = -INFINITY;
  for (int corner = 0; corner < 8; ++corner) {
    const auto s =
        camera.Project({corner & 1 ? hi.x : lo.x, corner & 2 ? hi.y : lo.y, corner & 4 ? hi.z : lo.z});
    sx_lo = std::min(sx_lo, s[0]), sx_hi = std::max(sx_hi, s[0]);
    sy_lo = std::min(sy_lo, s[1]), sy_hi = std::max(sy_hi, s[1]);
  }
  const double scale = std::min(kFillShare * draw_w / std::max(sx_hi - sx_lo, 1e-12),
                                kFillShare * draw_h / std::max(sy_hi - sy_lo, 1e-12));
  const double sx_mid = (sx_lo + sx_hi) / 2, sy_mid = (sy_lo + sy_hi) / 2;
  const double subpixel = 1 << kSubpixelBits;
  const auto pixel = [&](const Vec3& p) {
    const auto s = camera.Project(p);
    return cv::Point(static_cast<int>(std::lround((draw_w / 2.0 + scale * (s[0] - sx_mid)) * subpixel)),
                     static_cast<int>(std::lround((draw_h / 2.0 - scale * (s[1] - sy_mid)) * subpixel)));
  };

  std::vector<std::pair<double, size_t>> order;
  order.reserve(voxels.size());
  for (size_t i = 0; i < voxels.size(); ++i) {
    const auto& c = voxels[i].center_m;
    order.emplace_back(camera.Nearness({c[0], c[1], c[2]}), i);
  }
  std::sort(order.begin(), order.end());

  cv::Mat image(options.height_px, options.width_px, CV_8UC3, cv::Scalar(255, 255, 255));
  const double z_range = z_max - z_min;
  for (const auto& [nearness, index] : order) {
    const RenderVoxel& v = voxels[index];
    const Vec3 c{v.center_m[0], v.center_m[1], v.center_m[2]};
    const double h = v.size_m / 2;
    const std::array<uint8_t, 3> colour = RainbowBgr(z_range > 0 ? (c.z - z_min) / z_range : 0.0);
    const bool outline = scale * v.size_m >= kEdgeMinPx;
    const CellKey key = KeyOf(c, v.size_m);
    for (int axis = 0; axis < 3; ++axis) {
      for (const int sign : {-1, 1}) {
        const Vec3 normal = Axis(axis, sign);
        const Vec3 face_centre = c + normal * h;
        if (!camera.Faces(normal, face_centre)) continue;
        CellKey neighbour = key;
        (axis == 0 ? neighbour.i : axis == 1 ? neighbour.j : neighbour.k) += sign;
        if (cells.count(neighbour) != 0) continue;  // hidden by the neighbour's cube
        const Vec3 u = Axis((axis + 1) % 3, h), w = Axis((axis + 2) % 3, h);
        const std::array<cv::Point, 4> corners = {pixel(face_centre - u - w), pixel(face_centre + u - w),
                                                  pixel(face_centre + u + w), pixel(face_centre - u + w)};
        const double shade = axis == 2   ? (sign > 0 ? kShadeTop : kShadeBottom)
                             : axis == 0 ? kShadeX
                                         : kShadeY;
        cv::fillConvexPoly(image, corners.data(), 4, Shaded(colour, shade), cv::LINE_8, kSubpixelBits);
        if (outline) {
          const cv::Point* polygon = corners.data();
          const int count = 4;
          cv::polylines(image, &polygon, &count, 1, true, Shaded(colour, shade * kEdgeShade), 1, cv::LINE_8,
                        kSubpixelBits);
        }
      }
    }
  }
  if (options.legend) DrawLegend(image, draw_w, z_min, z_max);
  return image;
}

std::string EncodePng(const cv::Mat& image) {
  std::vector<uint8_t> bytes;
  if (!cv::imencode(".png", image, bytes)) throw InputError("PNG encoding failed");
  return std::string(bytes.begin(), bytes.end());
}

}  // namespace mapfuse::tools
