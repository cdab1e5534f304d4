// A simulated room for the initial-guess evidence (issue 4): boxes for walls, floor, ceiling and
// furniture with a door and a window cut out, a Kinect-like depth camera rendered by ray casting,
// the ground-truth occupancy, and the initial-guess mesh of the bare room. Test tree only.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cstdint>
#include <vector>

#include "mapfuse/core/geometry.h"
#include "mapfuse/core/mesh.h"
#include "mapfuse/core/occupancy_map.h"
#include "mapfuse/core/sensor.h"

namespace mapfuse::testing {

/// The room, described in its own frame: interior [0, size_m], walls/floor/ceiling of
/// wall_thickness_m outside it. Openings are boxes through the shell (free in the ground truth);
/// furniture is solid. The room frame sits at origin_m in the map frame, deliberately off the voxel
/// grid so that no surface lies on a voxel boundary (where float rounding decides the voxel).
/// Beyond the openings, a closed outer shell surroundings_gap_m away (0: none) gives the camera
/// returns through the door and window, as a corridor and a facade would.
struct RoomSpec {
  Eigen::Vector3d origin_m{0.013, 0.027, 0.011};
  double surroundings_gap_m = 1.5;
  Eigen::Vector3d size_m{5.0, 4.0, 2.6};
  double wall_thickness_m = 0.2;
  core::Box3d door{{1.0, -0.2, 0.0}, {1.9, 0.0, 2.0}};   ///< through the y = 0 wall
  core::Box3d window{{5.0, 1.4, 0.9}, {5.2, 2.6, 2.0}};  ///< through the x = 5 wall
  std::vector<core::Box3d> furniture{
      {{0.0, 2.8, 0.0}, {0.5, 3.8, 1.8}},   ///< a cabinet against the x = 0 wall
      {{3.0, 2.6, 0.0}, {4.0, 3.4, 0.75}},  ///< a table
      {{1.6, 3.3, 0.0}, {3.0, 4.0, 0.8}},   ///< a sofa against the y = 4 wall
  };
};

/// A furnished room of about 7 x 7 x 3.8 m (issue 11's room-scale sequence): a door, two windows,
/// shelves, a desk row, a table with chairs, a sofa, a pillar; ranges up to ~7 m from its middle.
[[nodiscard]] RoomSpec LargeFurnishedRoom();

/// All boxes below are in the map frame.

/// The interior box (for the unknown-share metric).
[[nodiscard]] core::Box3d Interior(const RoomSpec& room);

/// Door and window boxes (for the openings metric).
[[nodiscard]] std::vector<core::Box3d> Openings(const RoomSpec& room);

/// Solid boxes of the room: the shell split around the openings, then the furniture.
[[nodiscard]] std::vector<core::Box3d> SolidBoxes(const RoomSpec& room);

/// The outer shell around the room (empty if surroundings_gap_m is 0); rendered, not part of the
/// room's ground truth unless asked.
[[nodiscard]] std::vector<core::Box3d> SurroundingBoxes(const RoomSpec& room);

/// The initial guess: the shell (walls, floor, ceiling, openings cut out; no furniture) as a mesh in
/// the map frame, shifted by offset_error_m along (0.8, 0.6, 0) to be realistically off.
[[nodiscard]] core::TriangleMesh RoomMesh(const RoomSpec& room, double offset_error_m);

/// A Kinect-like depth camera. Optical frame: x right, y down, z forward.
struct DepthCameraSpec {
  int width_px = 64;
  int height_px = 48;
  double horizontal_fov_rad = 58.0 * 3.14159265358979323846 / 180.0;
  double vertical_fov_rad = 45.0 * 3.14159265358979323846 / 180.0;
  double min_depth_m = 0.5;
  double max_depth_m = 7.0;
  double missing_fraction = 0.05;  ///< returns dropped at random
  bool noise = true;               ///< sigma(z) = 0.0012 + 0.0019 (z - 0.4)^2 m along the ray
  uint64_t seed = 1;
};

/// One rendered frame: points in the map frame and the camera origin.
struct SimulatedFrame {
  Eigen::Isometry3d T_map_camera = Eigen::Isometry3d::Identity();
  Eigen::Vector3f origin_map = Eigen::Vector3f::Zero();
  core::Points3f points_map;
};

/// The trajectory: `loop_poses` on an ellipse 1 m inside the walls at height_m looking outwards,
/// then `turn_poses` at the room's centre turning through 360 degrees. `pitch_rad` > 0 tilts the
/// camera down (a robot's camera looking at the floor ahead).
[[nodiscard]] std::vector<Eigen::Isometry3d> RoomTrajectory(const RoomSpec& room, int loop_poses,
                                                            int turn_poses, double height_m = 1.2,
                                                            double pitch_rad = 0.0);

/// Issue 11's room-scale sequence (stream_bench room, fusion_peers_bench replay): LargeFurnishedRoom,
/// a loop of 144 poses and a 360-degree turn of 72 (216 frames), camera 1.2 m high pitched down 20
/// degrees, 640 x 480, ranges to 7 m.
struct RoomScaleSequence {
  RoomSpec room;
  DepthCameraSpec camera;
  std::vector<Eigen::Isometry3d> poses;
};
[[nodiscard]] RoomScaleSequence MakeRoomScaleSequence();

/// One depth image (metres along the optical axis, row-major, 0 = no return) of the camera at a pose,
/// with the same noise and drop-outs RenderDepth draws from `rng_seed`.
[[nodiscard]] std::vector<float> RenderDepthImage(const RoomSpec& room, const Eigen::Isometry3d& T_map_camera,
                                                  const DepthCameraSpec& camera, uint64_t rng_seed);

/// Ray casts every pixel of every pose against SolidBoxes and SurroundingBoxes. Depth noise is drawn
/// per pixel from one seeded generator: deterministic for a given seed.
[[nodiscard]] std::vector<SimulatedFrame> RenderDepth(const RoomSpec& room,
                                                      const std::vector<Eigen::Isometry3d>& T_map_camera,
                                                      const DepthCameraSpec& camera);

/// A planar laser (a 2D lidar on a robot) at T_map_laser, scanning in its own x-y plane: `beams`
/// beams from -fov_rad/2 counter-clockwise to +fov_rad/2 (angle_increment fov / (beams - 1)), each
/// the range to the nearest SolidBoxes / SurroundingBoxes face plus N(0, sigma_m) noise drawn per
/// beam from `seed`; no hit within range_max gives range_max (no return).
[[nodiscard]] core::LaserScan RenderLaserScan(const RoomSpec& room, const Eigen::Isometry3d& T_map_laser, int beams,
                                              double fov_rad, float range_max_m, double sigma_m, uint64_t seed);

/// What the ground truth holds.
struct GroundTruthOptions {
  double resolution_m = 0.05;
  /// Also the outer shell; off by default: it is outside the room the metrics are about, and no
  /// initial guess models it.
  bool include_surroundings = false;
  /// Only the solid voxels with a face on a non-solid voxel (what sensors and a surface-sampled
  /// mesh can reach); off = the whole volume of walls and furniture.
  bool surfaces_only = false;
  /// Only the furniture's surface voxels (its inside left unknown): what is inside a cabinet or
  /// under a sofa's cover no sensor and no room model can know. Walls, floor and ceiling keep their
  /// whole volume.
  bool furniture_interior_unknown = false;
};

/// Ground truth: occupied = every voxel a (closed) solid box reaches, i.e. the voxels a perfect
/// sensor's end points on its surface would mark, and the volume inside; free = voxels whose centre
/// is in the interior or an opening and that no solid reaches; the rest unknown.
[[nodiscard]] core::OccupancyMap GroundTruth(const RoomSpec& room, const GroundTruthOptions& options);

}  // namespace mapfuse::testing
