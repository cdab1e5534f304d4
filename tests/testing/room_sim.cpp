#include "testing/room_sim.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <map>
#include <random>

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

/// Slab test: the entry distance of the ray into the box, if it enters at t > 0.
std::optional<double> Intersect(const Box3d& b, const Eigen::Vector3d& origin, const Eigen::Vector3d& dir) {
  double t_near = -std::numeric_limits<double>::infinity();
  double t_far = std::numeric_limits<double>::infinity();
  for (int a = 0; a < 3; ++a) {
    if (dir[a] == 0.0) {
      if (origin[a] < b.min[a] || origin[a] > b.max[a]) return std::nullopt;
      continue;
    }
    double t0 = (b.min[a] - origin[a]) / dir[a];
    double t1 = (b.max[a] - origin[a]) / dir[a];
    if (t0 > t1) std::swap(t0, t1);
    t_near = std::max(t_near, t0);
    t_far = std::min(t_far, t1);
  }
  if (t_near > t_far || t_near <= 0.0) return std::nullopt;
  return t_near;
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

// Ray casts every pixel of one pose against `solids`, drawing a drop-out and a noise number per
// pixel (both for every pixel, so the sequence does not depend on what is hit), and calls
// on_return(u, v, depth, dir_map) for each return kept (depth along the optical axis; the point is
// origin + depth * dir_map).
template <class OnReturn>
void RenderPose(const std::vector<Box3d>& solids, const Eigen::Isometry3d& T_map_camera,
                const DepthCameraSpec& camera, Noise& noise, OnReturn&& on_return) {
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
      double depth = std::numeric_limits<double>::infinity();
      for (const Box3d& b : solids) {
        if (const std::optional<double> t = Intersect(b, origin, dir_map)) depth = std::min(depth, *t);
      }
      if (!std::isfinite(depth) || drop < camera.missing_fraction) continue;
      if (camera.noise) depth += n * (0.0012 + 0.0019 * (depth - 0.4) * (depth - 0.4));
      if (depth < camera.min_depth_m || depth > camera.max_depth_m) continue;
      on_return(u, v, depth, dir_map);
    }
  }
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

}  // namespace mapfuse::testing
