// A simulated room for the initial-guess evidence (issue 4): boxes for walls, floor, ceiling and
// furniture with a door and a window cut out, a Kinect-like depth camera rendered by ray casting,
// the ground-truth occupancy, and the initial-guess mesh of the bare room. Test tree only.
// Issue 13 adds colour: the same ray casts paint every hit with a procedural texture fixed to the
// surface (value noise plus sharp-edged rectangles and discs of 2-28 cm, so FAST/ORB corners are
// where the world puts them, the same from every view), Lambert-shaded by a fixed sun; and RGB-D
// sequences for visual SLAM (slow loop, fast sweep, ring corridor, textureless stretch, two robots).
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
  /// Regions in the room frame whose surfaces RenderRgbdFrame paints plain (the hit box's base colour,
  /// shaded, no texture): a surface point inside (or on) one of these boxes is plain. Empty: all
  /// textured. Only the colour rendering reads it; depth, laser and ground truth ignore it.
  std::vector<core::Box3d> textureless;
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

// ---- RGB-D (issue 13) ---------------------------------------------------------------------------

/// The exact pinhole RenderDepthImage casts (no distortion): pixel (u, v), integer indices with the
/// pixel's centre at (u, v) as in OpenCV (cv::KeyPoint::pt), looks along
/// ((u - cx) / fx, (v - cy) / fy, 1) in the optical frame, with fx = (width / 2) / tan(hfov / 2),
/// fy = (height / 2) / tan(vfov / 2), cx = width / 2 - 0.5, cy = height / 2 - 0.5 (pixels). The
/// default 58 x 45 degree field of view is not square-pixelled: at 640 x 480, fx = 577.29 and
/// fy = 579.41. Depth images hold z along the optical axis, so X = z ((u - cx) / fx, (v - cy) / fy, 1).
struct PinholeIntrinsics {
  double fx = 0.0;
  double fy = 0.0;
  double cx = 0.0;
  double cy = 0.0;
  /// K = [fx 0 cx; 0 fy cy; 0 0 1].
  [[nodiscard]] Eigen::Matrix3d Matrix() const;
};
[[nodiscard]] PinholeIntrinsics CameraIntrinsics(const DepthCameraSpec& camera);

/// How RenderRgbdFrame colours its rays.
struct ColourOptions {
  /// Gaussian noise per channel in 8-bit levels (0: none), from a generator seeded by rng_seed but
  /// apart from the depth's, so that depth stays RenderDepthImage's for the same seed.
  double noise_sigma = 0.0;
  /// Towards the sun (map frame, normalised inside): shade = ambient + (1 - ambient) max(0, n . l).
  Eigen::Vector3d light_direction_map{0.4, 0.3, 1.0};
  double ambient = 0.45;
};

/// A registered colour and depth image pair of one camera pose (the same rays; a Kinect after
/// registration). Colour is drawn for every ray that hits, also where depth dropped out or is out of
/// range; a pixel whose ray hits nothing is black.
struct RgbdFrame {
  int width_px = 0;
  int height_px = 0;
  std::vector<float> depth_m;  ///< RenderDepthImage's image for the same pose, camera and seed
  std::vector<uint8_t> rgb;    ///< row-major, 3 bytes (R, G, B) per pixel
};

/// Renders colour and depth from one set of ray casts against SolidBoxes and SurroundingBoxes.
/// Depth is bit-identical to RenderDepthImage(room, T_map_camera, camera, rng_seed). Colour = the
/// hit box face's texture at the hit point (room-frame coordinates of the face's plane; each box has
/// its own base colour and pattern; `room.textureless` regions plain) times Lambert shading,
/// supersampled 2 x 2 on the face plane and with patterns fading out below ~2 pixels (a lens's blur)
/// so that far surfaces do not alias. Deterministic for a given seed. About 0.2 s a 640 x 480 frame
/// on this machine's cores (half of it the depth cast RenderDepthImage does too).
[[nodiscard]] RgbdFrame RenderRgbdFrame(const RoomSpec& room, const Eigen::Isometry3d& T_map_camera,
                                        const DepthCameraSpec& camera, uint64_t rng_seed,
                                        const ColourOptions& colour = {});

/// A visual-SLAM sequence: render frame i with RenderRgbdFrame(room, poses[i], camera, seed + i, colour)
/// (any per-frame seed; the sequences fix none). All are 640 x 480 with the Kinect depth noise and
/// drop-outs of DepthCameraSpec and colour noise sigma 2 levels, meant to be played at 30 Hz.
struct RgbdSequence {
  RoomSpec room;
  DepthCameraSpec camera;
  ColourOptions colour;
  std::vector<Eigen::Isometry3d> poses;
  /// Poses per lap: poses[lap_poses] (if there) is poses[0] again; the frames from there on revisit
  /// the start, where a loop can close.
  int lap_poses = 0;
};

/// Slow loop (issue 13's 7 m room target): LargeFurnishedRoom, RoomTrajectory(room, 600, 0, 1.2 m,
/// pitched down 20 degrees): 600 poses on an ellipse of radii 2.51 x 2.53 m (RoomTrajectory's radii
/// are centre_map - 1, so the room's origin_m adds to them) looking outwards, 2.65 cm and 0.6
/// degrees apart (15.9 m, 20 s at 30 Hz); pose 600 would be pose 0.
[[nodiscard]] RgbdSequence MakeSlowRoomLoop();

/// Fast sweep: the same room and ellipse in 180 poses (8.82 cm apart, 6 s at 30 Hz) with the
/// heading swinging +-25 degrees about the outward direction six times a lap: up to 7.2 degrees
/// between frames (the swing plus the loop's own 2 degrees).
[[nodiscard]] RgbdSequence MakeFastRoomSweep();

/// Textureless stretch: the slow loop with `textureless` = room-frame box (2.1, -0.5, -0.5) to
/// (7.5, 1.6, 4.5): the y = 0 wall right of the door, the x = 7 wall for y < 1.6 m, the corner
/// cabinet and the floor and ceiling along them are plain. Poses 430-530 (of 600, 3.3 s) see almost
/// nothing else: at most about 25 ORB keypoints (0 at 440-480), against 1000 elsewhere.
[[nodiscard]] RgbdSequence MakeTexturelessRoomLoop();

/// A ring corridor, 20 x 10 m outside, 2 m wide, 2.6 m high: a 16 x 6 m solid block fills the
/// middle of a 20 x 10 m room. Along it: a door to the outside (y = 0 wall, x 6-7 m) and a window
/// (x = 20 wall, y 4-6 m) onto the textured surroundings, three closed doors in frames on the block's
/// walls, a door frame on the x = 0 wall, cabinets, shelves, a bench and low boxes against the walls.
[[nodiscard]] RoomSpec RingCorridor();

/// Long corridor loop: RingCorridor, the camera 1.2 m high pitched down 10 degrees, looking along
/// the corridor's centre line (a rounded rectangle 1 m from the outer walls, corner radius 1.5 m,
/// 49.42 m long) once around anticlockwise from the middle of the y = 1 m side, then on over its
/// start for overlap_m. At the defaults: lap_poses = 988 (5.00 cm apart, at most 1.9 degrees at the
/// corners), 1049 poses in all (52.4 m, 35 s at 30 Hz); poses[988] is poses[0].
[[nodiscard]] RgbdSequence MakeCorridorLoop(double step_m = 0.05, double overlap_m = 3.0);

/// Two robots in the same room (relocalisation, one common frame): robot A runs MakeSlowRoomLoop's
/// 600 poses; robot B's camera, higher and steeper (1.5 m, pitched down 30 degrees) on an ellipse
/// 0.3 m further in (radii 2.21 x 2.23 m), looks outwards too and drives half a lap clockwise from
/// the x = 1.3 m side through the y = 7 m side (desks, sofa) to the x = 5.7 m side: 300 poses,
/// 2.33 cm and 0.6 degrees apart. B's frame at angle a overlaps A's at the same angle (A's pose
/// 600 a / 2 pi): about 90-300 ORB matches, most within 3 px of the true geometry.
struct TwoRobotSequence {
  RoomSpec room;
  DepthCameraSpec camera;
  ColourOptions colour;
  std::vector<Eigen::Isometry3d> poses_a;
  std::vector<Eigen::Isometry3d> poses_b;
};
[[nodiscard]] TwoRobotSequence MakeTwoRobotRoomSequence();

}  // namespace mapfuse::testing
