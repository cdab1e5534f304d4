#include "testing/room_sim.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <map>
#include <optional>
#include <random>
#include <utility>

#include "mapfuse/core/change_set.h"
#include "mapfuse/core/sensor_model.h"

namespace mapfuse::testing {
namespace {

using core::Box3d;

bool Overlaps(const Box3d& a, const Box3d& b) {
  return (a.min.array() < b.max.array()).all() && (b.min.array() < a.max.array()).all();
}

bool Contains(const Box3d& b, const Eigen::Vector3d& p) {
  return (p.array() >= b.min.array()).all() && (p.array() <= b.max.array()).all();
}

/// `box` minus `hole` as up to 6 disjoint boxes (slabs below/above the hole on each axis in turn).
std::vector<Box3d> Subtract(const Box3d& box, const Box3d& hole) {
  if (!Overlaps(box, hole)) return {box};
  std::vector<Box3d> out;
  Box3d rest = box;
  for (int a = 0; a < 3; ++a) {
    if (rest.min[a] < hole.min[a]) {
      Box3d below = rest;
      below.max[a] = hole.min[a];
      out.push_back(below);
      rest.min[a] = hole.min[a];
    }
    if (rest.max[a] > hole.max[a]) {
      Box3d above = rest;
      above.min[a] = hole.max[a];
      out.push_back(above);
      rest.max[a] = hole.max[a];
    }
  }
  return out;  // `rest` is inside the hole
}

std::vector<Box3d> ClosedShell(const Eigen::Vector3d& lo, const Eigen::Vector3d& hi, double t);

/// The room's shell in the room frame, split around the openings.
std::vector<Box3d> Shell(const RoomSpec& room) {
  std::vector<Box3d> shell = ClosedShell(Eigen::Vector3d::Zero(), room.size_m, room.wall_thickness_m);
  for (const Box3d& hole : {room.door, room.window}) {
    std::vector<Box3d> cut;
    for (const Box3d& b : shell) {
      for (const Box3d& piece : Subtract(b, hole)) cut.push_back(piece);
    }
    shell = std::move(cut);
  }
  return shell;
}

void AppendBox(const Box3d& b, core::TriangleMesh& mesh) {
  const auto base = static_cast<uint32_t>(mesh.vertices.size());
  for (int i = 0; i < 8; ++i) {
    mesh.vertices.emplace_back(i & 1 ? b.max.x() : b.min.x(), i & 2 ? b.max.y() : b.min.y(),
                               i & 4 ? b.max.z() : b.min.z());
  }
  constexpr uint32_t kFaces[12][3] = {{0, 2, 3}, {0, 3, 1}, {4, 5, 7}, {4, 7, 6}, {0, 1, 5}, {0, 5, 4},
                                      {2, 6, 7}, {2, 7, 3}, {0, 4, 6}, {0, 6, 2}, {1, 3, 7}, {1, 7, 5}};
  for (const auto& f : kFaces) mesh.triangles.push_back({base + f[0], base + f[1], base + f[2]});
}

/// Where a ray enters a box: the distance along the ray and the axis of the face it crosses.
struct FaceHit {
  double t = 0.0;
  int axis = 0;
};

/// Slab test: the entry into the box, if it enters at t > 0.
std::optional<FaceHit> IntersectFace(const Box3d& b, const Eigen::Vector3d& origin,
                                     const Eigen::Vector3d& dir) {
  double t_near = -std::numeric_limits<double>::infinity();
  double t_far = std::numeric_limits<double>::infinity();
  int axis = 0;
  for (int a = 0; a < 3; ++a) {
    if (dir[a] == 0.0) {
      if (origin[a] < b.min[a] || origin[a] > b.max[a]) return std::nullopt;
      continue;
    }
    double t0 = (b.min[a] - origin[a]) / dir[a];
    double t1 = (b.max[a] - origin[a]) / dir[a];
    if (t0 > t1) std::swap(t0, t1);
    if (t_near < t0) {  // t_near = max(t_near, t0), remembering the axis
      t_near = t0;
      axis = a;
    }
    t_far = std::min(t_far, t1);
  }
  if (t_near > t_far || t_near <= 0.0) return std::nullopt;
  return FaceHit{t_near, axis};
}

/// Slab test: the entry distance of the ray into the box, if it enters at t > 0.
std::optional<double> Intersect(const Box3d& b, const Eigen::Vector3d& origin, const Eigen::Vector3d& dir) {
  if (const std::optional<FaceHit> hit = IntersectFace(b, origin, dir)) return hit->t;
  return std::nullopt;
}

Box3d Moved(Box3d b, const Eigen::Vector3d& offset) {
  b.min += offset;
  b.max += offset;
  return b;
}

std::vector<Box3d> Moved(std::vector<Box3d> boxes, const Eigen::Vector3d& offset) {
  for (Box3d& b : boxes) b = Moved(b, offset);
  return boxes;
}

/// The shell in the room frame, without openings.
std::vector<Box3d> ClosedShell(const Eigen::Vector3d& lo, const Eigen::Vector3d& hi, double t) {
  return {
      {{lo.x() - t, lo.y() - t, lo.z() - t}, {hi.x() + t, hi.y() + t, lo.z()}},  // floor
      {{lo.x() - t, lo.y() - t, hi.z()}, {hi.x() + t, hi.y() + t, hi.z() + t}},  // ceiling
      {{lo.x() - t, lo.y() - t, lo.z()}, {lo.x(), hi.y() + t, hi.z()}},          // x = lo wall
      {{hi.x(), lo.y() - t, lo.z()}, {hi.x() + t, hi.y() + t, hi.z()}},          // x = hi wall
      {{lo.x(), lo.y() - t, lo.z()}, {hi.x(), lo.y(), hi.z()}},                  // y = lo wall
      {{lo.x(), hi.y(), lo.z()}, {hi.x(), hi.y() + t, hi.z()}},                  // y = hi wall
  };
}

}  // namespace

Box3d Interior(const RoomSpec& room) {
  return Moved(Box3d{Eigen::Vector3d::Zero(), room.size_m}, room.origin_m);
}

std::vector<Box3d> Openings(const RoomSpec& room) { return Moved({room.door, room.window}, room.origin_m); }

std::vector<Box3d> SolidBoxes(const RoomSpec& room) {
  std::vector<Box3d> solids = Shell(room);
  solids.insert(solids.end(), room.furniture.begin(), room.furniture.end());
  return Moved(std::move(solids), room.origin_m);
}

std::vector<Box3d> SurroundingBoxes(const RoomSpec& room) {
  if (room.surroundings_gap_m <= 0.0) return {};
  const double reach = room.wall_thickness_m + room.surroundings_gap_m;
  // The outer floor continues the room's floor level so that the door opens onto a floor.
  Eigen::Vector3d lo = Eigen::Vector3d::Constant(-reach);
  Eigen::Vector3d hi = room.size_m + Eigen::Vector3d::Constant(reach);
  lo.z() = 0.0;
  std::vector<Box3d> outer = ClosedShell(lo, hi, room.wall_thickness_m);
  // The room's own floor slab already covers the part under the room; the outer floor is its ring.
  return Moved(std::move(outer), room.origin_m);
}

core::TriangleMesh RoomMesh(const RoomSpec& room, double offset_error_m) {
  core::TriangleMesh mesh;
  const Eigen::Vector3d offset = room.origin_m + offset_error_m * Eigen::Vector3d(0.8, 0.6, 0.0);
  for (const Box3d& b : Shell(room)) AppendBox(Moved(b, offset), mesh);
  return mesh;
}

RoomSpec LargeFurnishedRoom() {
  RoomSpec room;
  room.size_m = {7.0, 7.0, 3.8};
  room.door = {{1.0, -0.2, 0.0}, {2.0, 0.0, 2.1}};
  room.window = {{7.0, 2.0, 1.0}, {7.2, 4.5, 2.4}};
  room.furniture = {
      {{0.0, 0.8, 0.0}, {0.4, 3.2, 2.2}},   // shelves along the x = 0 wall
      {{0.0, 4.2, 0.0}, {0.6, 6.0, 0.9}},   // a sideboard
      {{2.5, 6.2, 0.0}, {5.5, 7.0, 0.75}},  // a desk row against the y = 7 wall
      {{3.0, 5.4, 0.0}, {3.5, 5.9, 0.9}},   // chairs at the desks
      {{4.5, 5.4, 0.0}, {5.0, 5.9, 0.9}},
      {{4.2, 2.6, 0.0}, {5.6, 3.6, 0.75}},  // a table
      {{4.0, 1.8, 0.0}, {4.5, 2.3, 0.9}},   // and its chairs
      {{5.3, 1.8, 0.0}, {5.8, 2.3, 0.9}},
      {{1.2, 5.0, 0.0}, {2.4, 5.8, 0.8}},   // a sofa
      {{3.3, 3.3, 0.0}, {3.7, 3.7, 3.8}},   // a pillar
      {{6.4, 0.2, 0.0}, {7.0, 1.4, 1.8}},   // a cabinet in the corner
  };
  return room;
}

std::vector<Eigen::Isometry3d> RoomTrajectory(const RoomSpec& room, int loop_poses, int turn_poses,
                                              double height_m, double pitch_rad) {
  constexpr double kTwoPi = 2.0 * 3.14159265358979323846;
  const Eigen::Vector2d centre = room.origin_m.head<2>() + room.size_m.head<2>() / 2;
  const Eigen::Vector2d radii = (centre.array() - 1.0).max(0.1).matrix();
  auto pose = [&](const Eigen::Vector2d& xy, double yaw) {
    // Optical frame: z forward = (cos yaw, sin yaw, 0) tilted down by the pitch, x right, y down.
    const double cp = std::cos(pitch_rad), sp = std::sin(pitch_rad);
    Eigen::Matrix3d R;
    R.col(2) = Eigen::Vector3d(std::cos(yaw) * cp, std::sin(yaw) * cp, -sp);
    R.col(0) = Eigen::Vector3d(std::sin(yaw), -std::cos(yaw), 0.0);
    R.col(1) = Eigen::Vector3d(-sp * std::cos(yaw), -sp * std::sin(yaw), -cp);
    Eigen::Isometry3d T_map_camera = Eigen::Isometry3d::Identity();
    T_map_camera.linear() = R;
    T_map_camera.translation() = Eigen::Vector3d(xy.x(), xy.y(), room.origin_m.z() + height_m);
    return T_map_camera;
  };
  std::vector<Eigen::Isometry3d> poses;
  for (int i = 0; i < loop_poses; ++i) {
    const double a = kTwoPi * i / loop_poses;
    poses.push_back(pose(centre + Eigen::Vector2d(radii.x() * std::cos(a), radii.y() * std::sin(a)), a));
  }
  for (int i = 0; i < turn_poses; ++i) poses.push_back(pose(centre, kTwoPi * i / turn_poses));
  return poses;
}

RoomScaleSequence MakeRoomScaleSequence() {
  RoomScaleSequence seq;
  seq.room = LargeFurnishedRoom();
  seq.camera.width_px = 640;
  seq.camera.height_px = 480;
  seq.poses = RoomTrajectory(seq.room, 144, 72, 1.2, 20.0 * 3.14159265358979323846 / 180.0);
  return seq;
}

namespace {

// The random numbers of a rendering, kept across poses (the normal distribution caches a value).
struct Noise {
  explicit Noise(uint64_t seed) : rng(seed) {}
  std::mt19937_64 rng;
  std::normal_distribution<double> gauss{0.0, 1.0};
  std::uniform_real_distribution<double> uniform{0.0, 1.0};
};

// The nearest box a ray hits: distance along the ray (infinite if none), box index, face axis.
struct RayHit {
  double t = std::numeric_limits<double>::infinity();
  int box = -1;
  int axis = 0;
};

// Ray casts every pixel of one pose against `solids`, drawing a drop-out and a noise number per
// pixel (both for every pixel, so the sequence does not depend on what is hit), and calls
// on_pixel(u, v, hit, dir_map, depth) for every pixel: the noise-free hit and the depth along the
// optical axis of the return kept, or nullopt (no hit, dropped, out of range).
template <class OnPixel>
void CastPixels(const std::vector<Box3d>& solids, const Eigen::Isometry3d& T_map_camera,
                const DepthCameraSpec& camera, Noise& noise, OnPixel&& on_pixel) {
  const double fx = (camera.width_px / 2.0) / std::tan(camera.horizontal_fov_rad / 2);
  const double fy = (camera.height_px / 2.0) / std::tan(camera.vertical_fov_rad / 2);
  const Eigen::Vector3d origin = T_map_camera.translation();
  for (int v = 0; v < camera.height_px; ++v) {
    for (int u = 0; u < camera.width_px; ++u) {
      const double drop = noise.uniform(noise.rng);
      const double n = noise.gauss(noise.rng);
      // Ray with unit depth (z = 1) in the optical frame.
      const Eigen::Vector3d ray_camera((u + 0.5 - camera.width_px / 2.0) / fx,
                                       (v + 0.5 - camera.height_px / 2.0) / fy, 1.0);
      const Eigen::Vector3d dir_map = T_map_camera.linear() * ray_camera;
      RayHit hit;
      for (size_t i = 0; i < solids.size(); ++i) {
        if (const std::optional<FaceHit> f = IntersectFace(solids[i], origin, dir_map)) {
          if (f->t < hit.t) hit = {f->t, static_cast<int>(i), f->axis};  // depth = min(depth, t)
        }
      }
      std::optional<double> kept;
      if (std::isfinite(hit.t) && drop >= camera.missing_fraction) {
        double depth = hit.t;
        if (camera.noise) depth += n * (0.0012 + 0.0019 * (depth - 0.4) * (depth - 0.4));
        if (depth >= camera.min_depth_m && depth <= camera.max_depth_m) kept = depth;
      }
      on_pixel(u, v, hit, dir_map, kept);
    }
  }
}

// CastPixels, calling on_return(u, v, depth, dir_map) for each return kept (the point is
// origin + depth * dir_map).
template <class OnReturn>
void RenderPose(const std::vector<Box3d>& solids, const Eigen::Isometry3d& T_map_camera,
                const DepthCameraSpec& camera, Noise& noise, OnReturn&& on_return) {
  CastPixels(solids, T_map_camera, camera, noise,
             [&](int u, int v, const RayHit&, const Eigen::Vector3d& dir_map, std::optional<double> depth) {
               if (depth) on_return(u, v, *depth, dir_map);
             });
}

std::vector<Box3d> RenderedBoxes(const RoomSpec& room) {
  std::vector<Box3d> solids = SolidBoxes(room);
  for (const Box3d& b : SurroundingBoxes(room)) solids.push_back(b);
  return solids;
}

}  // namespace

std::vector<float> RenderDepthImage(const RoomSpec& room, const Eigen::Isometry3d& T_map_camera,
                                    const DepthCameraSpec& camera, uint64_t rng_seed) {
  Noise noise(rng_seed);
  std::vector<float> image(static_cast<size_t>(camera.width_px) * camera.height_px, 0.0f);
  RenderPose(RenderedBoxes(room), T_map_camera, camera, noise, [&](int u, int v, double depth, const Eigen::Vector3d&) {
    image[static_cast<size_t>(v) * camera.width_px + u] = static_cast<float>(depth);
  });
  return image;
}

std::vector<SimulatedFrame> RenderDepth(const RoomSpec& room,
                                        const std::vector<Eigen::Isometry3d>& trajectory,
                                        const DepthCameraSpec& camera) {
  const std::vector<Box3d> solids = RenderedBoxes(room);
  Noise noise(camera.seed);  // one sequence over all poses
  std::vector<SimulatedFrame> frames;
  for (const Eigen::Isometry3d& T_map_camera : trajectory) {
    SimulatedFrame frame;
    frame.T_map_camera = T_map_camera;
    frame.origin_map = T_map_camera.translation().cast<float>();
    const Eigen::Vector3d origin = T_map_camera.translation();
    RenderPose(solids, T_map_camera, camera, noise, [&](int, int, double depth, const Eigen::Vector3d& dir_map) {
      frame.points_map.push_back((origin + depth * dir_map).cast<float>());
    });
    frames.push_back(std::move(frame));
  }
  return frames;
}

core::LaserScan RenderLaserScan(const RoomSpec& room, const Eigen::Isometry3d& T_map_laser, int beams, double fov_rad,
                                float range_max_m, double sigma_m, uint64_t seed) {
  const std::vector<Box3d> solids = RenderedBoxes(room);
  Noise noise(seed);
  core::LaserScan scan;
  scan.angle_min = static_cast<float>(-fov_rad / 2);
  scan.angle_increment = static_cast<float>(fov_rad / (beams - 1));
  scan.range_min = 0.02f;
  scan.range_max = range_max_m;
  const Eigen::Vector3d origin = T_map_laser.translation();
  for (int i = 0; i < beams; ++i) {
    const double a = scan.angle_min + i * static_cast<double>(scan.angle_increment);
    const Eigen::Vector3d dir = T_map_laser.linear() * Eigen::Vector3d(std::cos(a), std::sin(a), 0.0);
    double range = std::numeric_limits<double>::infinity();
    for (const Box3d& b : solids) {
      if (const std::optional<double> t = Intersect(b, origin, dir)) range = std::min(range, *t);
    }
    const double n = noise.gauss(noise.rng);  // drawn for every beam: the sequence does not depend on hits
    scan.ranges.push_back(range < range_max_m ? static_cast<float>(range + sigma_m * n) : range_max_m);
  }
  return scan;
}

core::OccupancyMap GroundTruth(const RoomSpec& room, const GroundTruthOptions& truth) {
  core::OccupancyMap::Options options;
  options.resolution_m = truth.resolution_m;
  const double resolution_m = truth.resolution_m;
  core::OccupancyMap map(options);
  const float occupied = core::LogOdds(options.sensor_model.clamp_max);
  const float free = core::LogOdds(options.sensor_model.clamp_min);
  std::vector<Box3d> solids = SolidBoxes(room);
  if (truth.include_surroundings) {
    for (const Box3d& b : SurroundingBoxes(room)) solids.push_back(b);
  }
  std::vector<Box3d> open = Openings(room);
  open.push_back(Interior(room));
  // OctoMap's key arithmetic: floor(x * (1 / resolution)).
  const double factor = 1.0 / resolution_m;
  auto key = [&](double x) { return static_cast<int>(std::floor(x * factor)); };
  std::map<std::array<int, 3>, bool> voxels;  // true = occupied
  for (const Box3d& b : solids) {
    for (int i = key(b.min.x()); i <= key(b.max.x()); ++i) {
      for (int j = key(b.min.y()); j <= key(b.max.y()); ++j) {
        for (int k = key(b.min.z()); k <= key(b.max.z()); ++k) voxels[{i, j, k}] = true;
      }
    }
  }
  std::vector<std::array<int, 3>> hidden;  // solid voxels left unknown (surfaces_only)
  std::vector<Box3d> furniture = room.furniture;
  for (Box3d& b : furniture) {
    b.min += room.origin_m;
    b.max += room.origin_m;
  }
  auto in_furniture = [&](const std::array<int, 3>& k) {
    const Eigen::Vector3d c = resolution_m * (Eigen::Vector3d(k[0], k[1], k[2]) + Eigen::Vector3d::Constant(0.5));
    for (const Box3d& b : furniture) {
      if (Contains(b, c)) return true;
    }
    return false;
  };
  if (truth.surfaces_only || truth.furniture_interior_unknown) {
    for (const auto& [k, is_occupied] : voxels) {
      if (!truth.surfaces_only && !in_furniture(k)) continue;
      bool exposed = false;
      for (int a = 0; a < 3 && !exposed; ++a) {
        for (int d : {-1, 1}) {
          std::array<int, 3> n = k;
          n[a] += d;
          exposed = exposed || !voxels.contains(n);
        }
      }
      if (!exposed) hidden.push_back(k);
    }
    for (const auto& k : hidden) voxels.erase(k);
    std::sort(hidden.begin(), hidden.end());
  }
  for (const Box3d& b : open) {
    for (int i = key(b.min.x()); i <= key(b.max.x()); ++i) {
      for (int j = key(b.min.y()); j <= key(b.max.y()); ++j) {
        for (int k = key(b.min.z()); k <= key(b.max.z()); ++k) {
          const Eigen::Vector3d c =
              resolution_m * (Eigen::Vector3d(i, j, k) + Eigen::Vector3d::Constant(0.5));
          if (Contains(b, c) &&
              !std::binary_search(hidden.begin(), hidden.end(), std::array<int, 3>{i, j, k})) {
            voxels.try_emplace({i, j, k}, false);
          }
        }
      }
    }
  }
  constexpr int kKeyOffset = 32768;
  core::ChangeSet changes;
  changes.changes.reserve(voxels.size());
  for (const auto& [k, is_occupied] : voxels) {
    const uint64_t morton =
        core::MortonEncode(static_cast<uint16_t>(k[0] + kKeyOffset), static_cast<uint16_t>(k[1] + kKeyOffset),
                           static_cast<uint16_t>(k[2] + kKeyOffset));
    changes.changes.push_back({{morton, core::kTreeDepth}, {}, {true, is_occupied ? occupied : free}});
  }
  core::Normalize(changes);
  map.Apply(changes);
  return map;
}

// ---- RGB-D (issue 13) ---------------------------------------------------------------------------

Eigen::Matrix3d PinholeIntrinsics::Matrix() const {
  Eigen::Matrix3d K;
  K << fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0;
  return K;
}

PinholeIntrinsics CameraIntrinsics(const DepthCameraSpec& camera) {
  // CastPixels' ray for pixel (u, v) is ((u + 0.5 - w / 2) / fx, (v + 0.5 - h / 2) / fy, 1).
  PinholeIntrinsics k;
  k.fx = (camera.width_px / 2.0) / std::tan(camera.horizontal_fov_rad / 2);
  k.fy = (camera.height_px / 2.0) / std::tan(camera.vertical_fov_rad / 2);
  k.cx = camera.width_px / 2.0 - 0.5;
  k.cy = camera.height_px / 2.0 - 0.5;
  return k;
}

namespace {

// ---- Procedural texture: a pure function of the surface point, so every view sees the same.

uint64_t Mix64(uint64_t x) {  // splitmix64's finaliser
  x += 0x9E3779B97F4A7C15ull;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ull;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBull;
  return x ^ (x >> 31);
}

uint64_t HashCell(int64_t i, int64_t j, uint64_t seed) {
  return Mix64(seed + static_cast<uint64_t>(i) * 0xD1B54A32D192ED03ull +
               static_cast<uint64_t>(j) * 0x8CB92BA72F3D8DD7ull);
}

double Unit(uint64_t h) { return static_cast<double>(h >> 11) * 0x1.0p-53; }  // [0, 1)

/// The k-th 16-bit field of h as a number in [0, 1).
double Unit16(uint64_t h, int k) { return static_cast<double>((h >> (16 * k)) & 0xFFFFu) * (1.0 / 65536.0); }

/// 0 below lo, 1 above hi, linear between.
double Ramp(double x, double lo, double hi) { return std::clamp((x - lo) / (hi - lo), 0.0, 1.0); }

/// Smoothly interpolated lattice noise in [0, 1), lattice spacing 1.
double ValueNoise(double x, double y, uint64_t seed) {
  const double fx = std::floor(x), fy = std::floor(y);
  const auto i = static_cast<int64_t>(fx), j = static_cast<int64_t>(fy);
  auto smooth = [](double f) { return f * f * (3.0 - 2.0 * f); };
  const double sx = smooth(x - fx), sy = smooth(y - fy);
  const double v00 = Unit(HashCell(i, j, seed)), v10 = Unit(HashCell(i + 1, j, seed));
  const double v01 = Unit(HashCell(i, j + 1, seed)), v11 = Unit(HashCell(i + 1, j + 1, seed));
  const double bottom = v00 + sx * (v10 - v00), top = v01 + sx * (v11 - v01);
  return bottom + sy * (top - bottom);
}

/// Sharp-edged patches: each cell of a square grid holds, with some probability, one rectangle or
/// disc with its own colour and its centre in the cell; half sizes at most half a cell, so a point is
/// covered only by patches of the cells within half a cell of it.
struct PatchLayer {
  double cell_m;
  double probability;
  double min_half_m;
  double max_half_m;
  uint64_t salt;
};
constexpr PatchLayer kPatchLayers[] = {
    {0.30, 0.85, 0.05, 0.14, 0x1A7E5ull},    // 10-28 cm
    {0.10, 0.70, 0.012, 0.045, 0x5B3ull},    // 2.4-9 cm
    {0.04, 0.55, 0.008, 0.018, 0x2C0F1ull},  // 1.6-3.6 cm, seen only from close by
};
static_assert(
    [] {
      for (const PatchLayer& layer : kPatchLayers) {
        if (layer.max_half_m > layer.cell_m / 2) return false;
      }
      return true;
    }(),
    "PatchesNear looks half a cell around a point");

struct ValueOctave {
  double scale_m;
  double weight;
};
constexpr ValueOctave kValueOctaves[] = {{0.50, 0.45}, {0.16, 0.33}, {0.05, 0.22}};

/// The smooth part of the texture at face coordinates (s, t) metres: base colour modulated by
/// value noise; octaves under ~3 pixels (footprint_m a pixel's size on the surface) fade to their mean.
Eigen::Vector3d SmoothTextureAt(double s, double t, uint64_t seed, const Eigen::Vector3d& base,
                                double footprint_m) {
  double n = 0.0;
  uint64_t octave_seed = seed;
  for (const ValueOctave& o : kValueOctaves) {
    octave_seed = Mix64(octave_seed);
    const double fade = Ramp(o.scale_m / footprint_m, 2.0, 4.0);
    n += o.weight * (fade > 0.0
                         ? fade * ValueNoise(s / o.scale_m, t / o.scale_m, octave_seed) + (1.0 - fade) * 0.5
                         : 0.5);
  }
  return base * (0.55 + 0.9 * n);
}

/// One patch of a layer: its box or disc in face coordinates, its colour and its rank (the hash:
/// where patches overlap, the highest is on top, so painting is order-free).
struct Patch {
  double x, y, half_x, half_y;
  bool disc;
  uint64_t rank;
  Eigen::Vector3d colour;

  [[nodiscard]] bool Covers(const Eigen::Vector2d& p) const {
    const double dx = p.x() - x, dy = p.y() - y;
    return disc ? dx * dx + dy * dy <= half_x * half_x : std::abs(dx) <= half_x && std::abs(dy) <= half_y;
  }
};

/// The patches of `layer` that may cover a point in [lo, hi] (face coordinates, metres): those of
/// the cells within half a cell of it.
void PatchesNear(const PatchLayer& layer, uint64_t seed, const Eigen::Vector2d& lo, const Eigen::Vector2d& hi,
                 std::vector<Patch>& out) {
  out.clear();
  const auto i0 = static_cast<int64_t>(std::floor(lo.x() / layer.cell_m - 0.5));
  const auto i1 = static_cast<int64_t>(std::floor(hi.x() / layer.cell_m + 0.5));
  const auto j0 = static_cast<int64_t>(std::floor(lo.y() / layer.cell_m - 0.5));
  const auto j1 = static_cast<int64_t>(std::floor(hi.y() / layer.cell_m + 0.5));
  for (int64_t i = i0; i <= i1; ++i) {
    for (int64_t j = j0; j <= j1; ++j) {
      const uint64_t h = HashCell(i, j, seed ^ layer.salt);
      if (Unit(h) >= layer.probability) continue;
      const uint64_t shape = Mix64(h), look = Mix64(h + 1);
      const double span_m = layer.max_half_m - layer.min_half_m;
      out.push_back({(i + Unit16(shape, 0)) * layer.cell_m, (j + Unit16(shape, 1)) * layer.cell_m,
                     layer.min_half_m + span_m * Unit16(shape, 2),
                     layer.min_half_m + span_m * Unit16(shape, 3), Unit16(look, 3) < 0.3, h,
                     Eigen::Vector3d(0.05 + 0.9 * Unit16(look, 0), 0.05 + 0.9 * Unit16(look, 1),
                                     0.05 + 0.9 * Unit16(look, 2))});
    }
  }
}

/// A pixel's sample points on one face (face coordinates, metres).
using PixelSamples = std::array<Eigen::Vector2d, 4>;

/// Paints the patches over colours[k] at samples[k]; detail under about two pixels (footprint_m a
/// pixel's size on the surface) fades out, as a lens would blur it, so that far surfaces do not alias.
void PaintPatches(const PixelSamples& samples, uint64_t seed, double footprint_m, std::vector<Patch>& scratch,
                  std::array<Eigen::Vector3d, 4>& colours) {
  Eigen::Vector2d lo = samples[0], hi = samples[0];
  for (const Eigen::Vector2d& p : samples) {
    lo = lo.cwiseMin(p);
    hi = hi.cwiseMax(p);
  }
  for (const PatchLayer& layer : kPatchLayers) {
    const double fade = Ramp(2.0 * layer.min_half_m / footprint_m, 1.5, 3.0);
    if (fade <= 0.0) continue;
    PatchesNear(layer, seed, lo, hi, scratch);
    for (size_t k = 0; k < samples.size(); ++k) {
      const Patch* top = nullptr;
      for (const Patch& patch : scratch) {
        if ((top == nullptr || patch.rank > top->rank) && patch.Covers(samples[k])) top = &patch;
      }
      if (top != nullptr) colours[k] += fade * (top->colour - colours[k]);
    }
  }
}

/// A box's look: its base colour and the seed of its pattern (per face: seed ^ Mix64(face)). Both
/// come from the box's corners, so a box keeps its look whatever else is in the room.
struct BoxLook {
  Eigen::Vector3d base;
  uint64_t seed;
};

BoxLook LookOf(const Box3d& b) {
  uint64_t h = 0xB0C5ull;
  for (int a = 0; a < 3; ++a) {
    h = Mix64(h ^ static_cast<uint64_t>(std::llround(b.min[a] * 1000.0)));
    h = Mix64(h ^ static_cast<uint64_t>(std::llround(b.max[a] * 1000.0)));
  }
  // A hue around the circle, moderate saturation and value (HSV to RGB).
  const double hue = 6.0 * Unit(Mix64(h + 1));
  const double sat = 0.25 + 0.45 * Unit(Mix64(h + 2));
  const double val = 0.55 + 0.3 * Unit(Mix64(h + 3));
  const double f = hue - std::floor(hue);
  const double p = val * (1 - sat), q = val * (1 - sat * f), r = val * (1 - sat * (1 - f));
  Eigen::Vector3d rgb;
  switch (static_cast<int>(hue) % 6) {
    case 0:
      rgb = {val, r, p};
      break;
    case 1:
      rgb = {q, val, p};
      break;
    case 2:
      rgb = {p, val, r};
      break;
    case 3:
      rgb = {p, q, val};
      break;
    case 4:
      rgb = {r, p, val};
      break;
    default:
      rgb = {val, p, q};
      break;
  }
  return {rgb, Mix64(h + 4)};
}

bool InAny(const std::vector<Box3d>& boxes, const Eigen::Vector3d& p) {
  constexpr double kSlack_m = 1e-6;  // a surface point on a region's boundary is in it
  for (const Box3d& b : boxes) {
    if ((p.array() >= b.min.array() - kSlack_m).all() && (p.array() <= b.max.array() + kSlack_m).all())
      return true;
  }
  return false;
}

}  // namespace

namespace {

/// What colouring a frame needs besides the hit: the boxes' looks, the camera and the light.
struct Painter {
  Painter(const RoomSpec& room, const Eigen::Isometry3d& T_map_camera, const DepthCameraSpec& camera,
          const std::vector<Box3d>& solids, const ColourOptions& colour)
      : room(room),
        T_map_camera(T_map_camera),
        k(CameraIntrinsics(camera)),
        light_map(colour.light_direction_map.normalized()),
        ambient(colour.ambient) {
    for (const Box3d& b : solids) looks.push_back(LookOf(b));
  }

  const RoomSpec& room;
  const Eigen::Isometry3d& T_map_camera;
  PinholeIntrinsics k;
  std::vector<BoxLook> looks;  // per solid
  Eigen::Vector3d light_map;
  double ambient;
  std::vector<Patch> scratch;  // PaintPatches' working space, kept to spare allocations

  /// The colour (0-255 per channel, before noise) of pixel (u, v) whose ray dir_map meets `hit`.
  Eigen::Vector3d Colour(int u, int v, const RayHit& hit, const Eigen::Vector3d& dir_map) {
    constexpr double kSubPixel[4][2] = {{-0.25, -0.25}, {0.25, -0.25}, {-0.25, 0.25}, {0.25, 0.25}};
    const Eigen::Vector3d origin = T_map_camera.translation();
    const int a = hit.axis, sa = (a + 1) % 3, ta = (a + 2) % 3;  // the face's normal and its plane's axes
    const double sign = dir_map[a] > 0.0 ? -1.0 : 1.0;           // the face looks back at the camera
    const BoxLook& look = looks[static_cast<size_t>(hit.box)];
    const uint64_t face_seed = look.seed ^ Mix64(static_cast<uint64_t>(2 * a + (sign > 0.0)));
    // A pixel's size on the face: the distance over fx, stretched by the incidence (a compromise
    // between the two directions of the footprint's ellipse).
    const double cos_incidence = std::max(std::abs(dir_map[a]) / dir_map.norm(), 0.05);
    const double footprint_m = hit.t * dir_map.norm() / k.fx / std::sqrt(cos_incidence);
    // 2 x 2 samples on the face's plane: exact for a plane, no further ray casts. A sample ray nearly
    // parallel to the face is held within ten pixels' width of the hit.
    const double plane = origin[a] + hit.t * dir_map[a];
    const Eigen::Vector3d p_room = origin + hit.t * dir_map - room.origin_m;
    const double max_offset_m = 10.0 * hit.t * dir_map.norm() / k.fx;
    PixelSamples samples;
    std::array<bool, 4> plain;
    bool all_plain = true;
    for (size_t i = 0; i < 4; ++i) {
      const Eigen::Vector3d sub =
          T_map_camera.linear() *
          Eigen::Vector3d((u + kSubPixel[i][0] - k.cx) / k.fx, (v + kSubPixel[i][1] - k.cy) / k.fy, 1.0);
      Eigen::Vector3d q_room =
          sub[a] * dir_map[a] > 0.0
              ? Eigen::Vector3d(origin + (plane - origin[a]) / sub[a] * sub - room.origin_m)
              : p_room;
      if (const double offset_m = (q_room - p_room).norm(); offset_m > max_offset_m) {
        q_room = p_room + (max_offset_m / offset_m) * (q_room - p_room);
      }
      samples[i] = {q_room[sa], q_room[ta]};
      plain[i] = InAny(room.textureless, q_room);
      all_plain = all_plain && plain[i];
    }
    Eigen::Vector3d c = 4.0 * look.base;
    if (!all_plain) {
      std::array<Eigen::Vector3d, 4> colours;
      colours.fill(SmoothTextureAt(p_room[sa], p_room[ta], face_seed, look.base, footprint_m));
      PaintPatches(samples, face_seed, footprint_m, scratch, colours);
      c.setZero();
      for (size_t i = 0; i < 4; ++i) c += plain[i] ? look.base : colours[i];
    }
    const double shade = ambient + (1.0 - ambient) * std::max(0.0, sign * light_map[a]);
    return (255.0 / 4.0 * shade) * c;
  }
};

}  // namespace

RgbdFrame RenderRgbdFrame(const RoomSpec& room, const Eigen::Isometry3d& T_map_camera,
                          const DepthCameraSpec& camera, uint64_t rng_seed, const ColourOptions& colour) {
  const std::vector<Box3d> solids = RenderedBoxes(room);
  Painter painter(room, T_map_camera, camera, solids, colour);
  std::mt19937_64 colour_rng(Mix64(rng_seed ^ 0xC0104EDull));  // apart from the depth's generator
  std::normal_distribution<double> gauss(0.0, 1.0);

  RgbdFrame frame;
  frame.width_px = camera.width_px;
  frame.height_px = camera.height_px;
  const size_t pixels = static_cast<size_t>(camera.width_px) * camera.height_px;
  frame.depth_m.assign(pixels, 0.0f);
  frame.rgb.assign(3 * pixels, 0);
  Noise noise(rng_seed);  // the draws RenderDepthImage makes, in its order
  CastPixels(
      solids, T_map_camera, camera, noise,
      [&](int u, int v, const RayHit& hit, const Eigen::Vector3d& dir_map, std::optional<double> depth) {
        const size_t pixel = static_cast<size_t>(v) * camera.width_px + u;
        if (depth) frame.depth_m[pixel] = static_cast<float>(*depth);
        const Eigen::Vector3d c = hit.box >= 0 ? painter.Colour(u, v, hit, dir_map) : Eigen::Vector3d::Zero();
        for (int ch = 0; ch < 3; ++ch) {
          double value = c[ch];
          if (colour.noise_sigma > 0.0) value += colour.noise_sigma * gauss(colour_rng);
          frame.rgb[3 * pixel + ch] = static_cast<uint8_t>(std::lround(std::clamp(value, 0.0, 255.0)));
        }
      });
  return frame;
}

namespace {

/// The camera pose RoomTrajectory builds: at (xy, z) looking along yaw, pitched down by pitch_rad.
Eigen::Isometry3d CameraPose(const Eigen::Vector2d& xy, double z, double yaw, double pitch_rad) {
  const double cp = std::cos(pitch_rad), sp = std::sin(pitch_rad);
  Eigen::Matrix3d R;
  R.col(2) = Eigen::Vector3d(std::cos(yaw) * cp, std::sin(yaw) * cp, -sp);
  R.col(0) = Eigen::Vector3d(std::sin(yaw), -std::cos(yaw), 0.0);
  R.col(1) = Eigen::Vector3d(-sp * std::cos(yaw), -sp * std::sin(yaw), -cp);
  Eigen::Isometry3d T_map_camera = Eigen::Isometry3d::Identity();
  T_map_camera.linear() = R;
  T_map_camera.translation() = Eigen::Vector3d(xy.x(), xy.y(), z);
  return T_map_camera;
}

/// A planar path of straight pieces and circular arcs (curvature 0: straight).
struct PathPiece {
  Eigen::Vector2d start;
  double heading = 0.0;
  double length = 0.0;
  double curvature = 0.0;
};

/// The polyline through `waypoints` with every corner rounded to an arc of radius_m.
std::vector<PathPiece> RoundedPath(const std::vector<Eigen::Vector2d>& waypoints, double radius_m) {
  std::vector<PathPiece> pieces;
  Eigen::Vector2d at = waypoints.front();
  for (size_t i = 1; i < waypoints.size(); ++i) {
    const Eigen::Vector2d in = (waypoints[i] - waypoints[i - 1]).normalized();
    double cut_m = 0.0, turn = 0.0;
    Eigen::Vector2d out = in;
    if (i + 1 < waypoints.size()) {
      out = (waypoints[i + 1] - waypoints[i]).normalized();
      turn = std::atan2(in.x() * out.y() - in.y() * out.x(), in.dot(out));
      cut_m = radius_m * std::tan(std::abs(turn) / 2);
    }
    const Eigen::Vector2d arc_start = waypoints[i] - cut_m * in;
    const double heading = std::atan2(in.y(), in.x());
    pieces.push_back({at, heading, (arc_start - at).norm(), 0.0});
    if (turn != 0.0)
      pieces.push_back({arc_start, heading, radius_m * std::abs(turn), (turn > 0 ? 1.0 : -1.0) / radius_m});
    at = waypoints[i] + cut_m * out;
  }
  return pieces;
}

double PathLength(const std::vector<PathPiece>& path) {
  double length_m = 0.0;
  for (const PathPiece& p : path) length_m += p.length;
  return length_m;
}

/// Position and heading s metres along the path (clamped to its ends).
std::pair<Eigen::Vector2d, double> PathAt(const std::vector<PathPiece>& path, double s) {
  for (size_t i = 0; i < path.size(); ++i) {
    const PathPiece& p = path[i];
    if (s > p.length && i + 1 < path.size()) {
      s -= p.length;
      continue;
    }
    s = std::clamp(s, 0.0, p.length);
    if (p.curvature == 0.0)
      return {p.start + s * Eigen::Vector2d(std::cos(p.heading), std::sin(p.heading)), p.heading};
    const double h = p.heading + p.curvature * s;
    return {p.start + Eigen::Vector2d(std::sin(h) - std::sin(p.heading), std::cos(p.heading) - std::cos(h)) /
                          p.curvature,
            h};
  }
  return {path.back().start, path.back().heading};
}

/// A closed door in a frame on a wall: jambs and lintel 8 cm wide standing out 6 cm, the leaf 3 cm.
/// `axis` is the wall's normal axis (0: x, 1: y), wall_m its face's coordinate, into = +1 or -1 the
/// side the corridor is on, [from_m, to_m] the opening along the wall, 2.1 m high.
void AppendFramedDoor(std::vector<Box3d>& boxes, int axis, double wall_m, double into, double from_m,
                      double to_m) {
  constexpr double kFrame_m = 0.08, kFrameDepth_m = 0.06, kLeafDepth_m = 0.03, kHeight_m = 2.1;
  auto box = [&](double along0, double along1, double depth_m, double z0, double z1) {
    const double n0 = std::min(wall_m, wall_m + into * depth_m),
                 n1 = std::max(wall_m, wall_m + into * depth_m);
    Box3d b;
    b.min[axis] = n0;
    b.max[axis] = n1;
    b.min[1 - axis] = along0;
    b.max[1 - axis] = along1;
    b.min.z() = z0;
    b.max.z() = z1;
    boxes.push_back(b);
  };
  box(from_m - kFrame_m, from_m, kFrameDepth_m, 0.0, kHeight_m);  // jambs
  box(to_m, to_m + kFrame_m, kFrameDepth_m, 0.0, kHeight_m);
  box(from_m - kFrame_m, to_m + kFrame_m, kFrameDepth_m, kHeight_m, kHeight_m + kFrame_m);  // lintel
  box(from_m, to_m, kLeafDepth_m, 0.0, kHeight_m);                                          // leaf
}

constexpr double kDegToRad = 3.14159265358979323846 / 180.0;

RgbdSequence RoomSequence(const RoomSpec& room) {
  RgbdSequence seq;
  seq.room = room;
  seq.camera.width_px = 640;
  seq.camera.height_px = 480;
  seq.colour.noise_sigma = 2.0;
  return seq;
}

}  // namespace

RgbdSequence MakeSlowRoomLoop() {
  RgbdSequence seq = RoomSequence(LargeFurnishedRoom());
  seq.lap_poses = 600;
  seq.poses = RoomTrajectory(seq.room, seq.lap_poses, 0, 1.2, 20.0 * kDegToRad);
  return seq;
}

RgbdSequence MakeFastRoomSweep() {
  RgbdSequence seq = RoomSequence(LargeFurnishedRoom());
  constexpr int kPoses = 180;
  constexpr double kSwing_rad = 25.0 * kDegToRad;
  constexpr int kSwingsPerLap = 6;
  constexpr double kTwoPi = 2.0 * 3.14159265358979323846;
  seq.lap_poses = kPoses;
  const Eigen::Vector2d centre = seq.room.origin_m.head<2>() + seq.room.size_m.head<2>() / 2;
  const Eigen::Vector2d radii = (centre.array() - 1.0).max(0.1).matrix();  // as RoomTrajectory
  for (int i = 0; i < kPoses; ++i) {
    const double a = kTwoPi * i / kPoses;
    seq.poses.push_back(CameraPose(centre + Eigen::Vector2d(radii.x() * std::cos(a), radii.y() * std::sin(a)),
                                   seq.room.origin_m.z() + 1.2, a + kSwing_rad * std::sin(kSwingsPerLap * a),
                                   20.0 * kDegToRad));
  }
  return seq;
}

RgbdSequence MakeTexturelessRoomLoop() {
  RgbdSequence seq = MakeSlowRoomLoop();
  seq.room.textureless = {{{2.1, -0.5, -0.5}, {7.5, 1.6, 4.5}}};
  return seq;
}

RoomSpec RingCorridor() {
  RoomSpec room;
  room.size_m = {20.0, 10.0, 2.6};
  room.door = {{6.0, -0.2, 0.0}, {7.0, 0.0, 2.1}};
  room.window = {{20.0, 4.0, 0.9}, {20.2, 6.0, 1.8}};
  room.furniture = {
      {{2.0, 2.0, 0.0}, {18.0, 8.0, 2.6}},    // the block the corridor runs around
      {{9.0, 0.0, 0.0}, {10.2, 0.45, 1.9}},   // a cabinet on the y = 0 side
      {{12.0, 1.6, 0.0}, {13.5, 2.0, 0.45}},  // a bench against the block
      {{19.55, 6.3, 0.0}, {20.0, 6.9, 0.7}},  // boxes on the x = 20 side
      {{5.0, 9.6, 0.0}, {7.0, 10.0, 2.0}},    // shelves on the y = 10 side
      {{14.0, 8.0, 0.0}, {14.8, 8.4, 0.8}},   // a low box against the block
      {{1.6, 3.8, 0.0}, {2.0, 4.3, 1.2}},     // a cabinet against the block, x = 0 side
  };
  AppendFramedDoor(room.furniture, 1, 2.0, -1.0, 14.5, 15.4);  // block, y = 2 face
  AppendFramedDoor(room.furniture, 0, 18.0, 1.0, 4.6, 5.5);    // block, x = 18 face
  AppendFramedDoor(room.furniture, 1, 8.0, 1.0, 11.0, 11.9);   // block, y = 8 face
  AppendFramedDoor(room.furniture, 0, 0.0, 1.0, 4.5, 5.4);     // outer x = 0 wall
  return room;
}

RgbdSequence MakeCorridorLoop(double step_m, double overlap_m) {
  RgbdSequence seq = RoomSequence(RingCorridor());
  const Eigen::Vector2d o = seq.room.origin_m.head<2>();
  // The centre line, 1 m from the outer walls, from the middle of the y = 1 side anticlockwise.
  const std::vector<PathPiece> path =
      RoundedPath({o + Eigen::Vector2d(10, 1), o + Eigen::Vector2d(19, 1), o + Eigen::Vector2d(19, 9),
                   o + Eigen::Vector2d(1, 9), o + Eigen::Vector2d(1, 1), o + Eigen::Vector2d(10, 1)},
                  1.5);
  const double lap_m = PathLength(path);
  seq.lap_poses = std::max(1, static_cast<int>(std::lround(lap_m / step_m)));
  const int overlap_poses = static_cast<int>(std::lround(overlap_m / (lap_m / seq.lap_poses)));
  for (int i = 0; i <= seq.lap_poses + overlap_poses; ++i) {
    const auto [xy, heading] = PathAt(path, lap_m * (i % seq.lap_poses) / seq.lap_poses);
    seq.poses.push_back(CameraPose(xy, seq.room.origin_m.z() + 1.2, heading, 10.0 * kDegToRad));
  }
  return seq;
}

TwoRobotSequence MakeTwoRobotRoomSequence() {
  const RgbdSequence a = MakeSlowRoomLoop();
  TwoRobotSequence seq;
  seq.room = a.room;
  seq.camera = a.camera;
  seq.colour = a.colour;
  seq.poses_a = a.poses;
  // Robot B: the same centre, 0.3 m further in, higher and steeper, clockwise from the x = 1 side.
  constexpr int kPosesB = 300;
  constexpr double kPi = 3.14159265358979323846;
  const Eigen::Vector2d centre = seq.room.origin_m.head<2>() + seq.room.size_m.head<2>() / 2;
  const Eigen::Vector2d radii = (centre.array() - 1.0).max(0.1).matrix() - Eigen::Vector2d::Constant(0.3);
  for (int i = 0; i < kPosesB; ++i) {
    const double angle = kPi * (1.0 - static_cast<double>(i) / (kPosesB - 1));
    seq.poses_b.push_back(
        CameraPose(centre + Eigen::Vector2d(radii.x() * std::cos(angle), radii.y() * std::sin(angle)),
                   seq.room.origin_m.z() + 1.5, angle, 30.0 * kDegToRad));
  }
  return seq;
}

}  // namespace mapfuse::testing
