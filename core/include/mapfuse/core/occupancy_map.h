// A probabilistic occupancy map: an OctoMap OcTree plus the fast batch fusion, the change sets that
// version it, and the queries our users run (points, rays, wall crossings, boxes, 2D projections).
#pragma once

#include <cstdint>
#include <functional>
#include <iosfwd>
#include <memory>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "mapfuse/core/change_set.h"
#include "mapfuse/core/geometry.h"
#include "mapfuse/core/pose.h"
#include "mapfuse/core/relative_scan.h"
#include "mapfuse/core/sensor_model.h"

namespace octomap {
class OcTree;
}

namespace mapfuse::core {

/// Occupancy of one voxel as queries report it.
enum class VoxelState : uint8_t { kUnknown = 0, kFree = 1, kOccupied = 2 };

/// Lower-case name used on the wire ("unknown", "free", "occupied").
[[nodiscard]] const char* ToString(VoxelState state);

struct PointResult {
  VoxelState state = VoxelState::kUnknown;
  float probability = 0.5f;  ///< occupancy probability; 0.5 when unknown
};

struct RayQuery {
  Eigen::Vector3d origin_map = Eigen::Vector3d::Zero();
  Eigen::Vector3d direction_map = Eigen::Vector3d::UnitX();  ///< need not be normalised, non-zero
  double max_range_m = 100.0;                                ///< > 0
};

struct RayResult {
  bool hit = false;
  Eigen::Vector3d point_map = Eigen::Vector3d::Zero();  ///< centre of the hit voxel, or where the ray stopped
  double distance_m = 0.0;                              ///< origin to point_map
  VoxelState stopped_by = VoxelState::kUnknown;  ///< kOccupied on a hit; kUnknown or kFree (range) otherwise
};

struct SegmentResult {
  uint32_t occupied = 0;  ///< voxels crossed, by state
  uint32_t free = 0;
  uint32_t unknown = 0;
  uint32_t occupied_runs = 0;      ///< maximal runs of consecutive occupied voxels: walls crossed
  double occupied_length_m = 0.0;  ///< length of the segment inside occupied voxels
  double length_m = 0.0;
};

struct LeafInfo {
  Eigen::Vector3d center_map;
  double size_m = 0.0;
  float log_odds = 0.0f;
  uint8_t depth = kTreeDepth;
};

/// 2D projection of a z-slab, row 0 at the lowest y (flip for images).
struct Grid2d {
  uint32_t width = 0;
  uint32_t height = 0;
  double resolution_m = 0.0;
  Eigen::Vector2d origin_m = Eigen::Vector2d::Zero();  ///< world x,y of cell (0,0)'s lower-left corner
  std::vector<int8_t> cells;  ///< row-major, -1 unknown, 0 free, 100 occupied (nav_msgs convention)
};

/// One scan as the map records it for re-fusion (merge strategies, and later pose changes): the
/// Morton codes of its unique end-point voxels, the sensor origin and the range limit. Fusion
/// discretises end points to voxel centres before ray casting, so replaying a record on the same map
/// state gives exactly the update of the original scan.
struct RecordedScan {
  Eigen::Vector3f origin_map = Eigen::Vector3f::Zero();
  double max_range_m = -1.0;
  std::vector<uint64_t> endpoints;  ///< sorted, unique Morton codes of full-depth keys

  /// A streamed frame hangs from a trajectory node (docs/refusion.md): its session, node id, stamp
  /// and the node's pose T_map_base (as fused, or as stored now when read back from the log).
  struct Node {
    std::string session;
    uint64_t node = 0;
    int64_t stamp_ns = 0;
    Pose3 T_map_base = Pose3::Identity();
  };
  std::optional<Node> node;
  /// With `node`: the frame in its sensor frame, what the log stores. origin_map and endpoints are
  /// then those at node->T_map_base (OccupancyMap::Resolve computes them; empty when read back).
  std::shared_ptr<const RelativeScan> relative;
};

/// The stored form of a record (documented in core/src/recorded_scan.cpp); Decode throws
/// Error(kInvalidArgument, "invalid_measurement") on corrupt bytes.
[[nodiscard]] std::string EncodeRecordedScan(const RecordedScan& scan);
[[nodiscard]] RecordedScan DecodeRecordedScan(std::string_view bytes);

/// Log-odds added to a voxel by one update: `hit` where an end point falls, `miss` along a ray.
struct UpdateWeights {
  float hit = 0.0f;
  float miss = 0.0f;
};

/// Bounds on the work of one InsertPointCloud call, checked before the tree changes, so a refused
/// call leaves the map as it was. 0 means no limit.
struct FusionBudget {
  /// DDA steps summed over the rays (voxels crossed: the L1 key distance from the origin to each
  /// unique end point voxel, rays cut at max range). Over it: Error(kPayloadTooLarge,
  /// "scan_too_expensive").
  uint64_t max_ray_voxels = 0;
  /// Distinct voxels the scan updates (free and occupied): an upper bound of the leaves it creates
  /// at full depth. Over it: Error(kUnprocessable, "too_many_new_leaves").
  uint64_t max_updated_voxels = 0;
};

/// Which of OctoMap's two file formats a stream holds.
enum class OctomapFormat {
  kBinary,  ///< .bt: "# Octomap OcTree binary file", 2 bits per child, max-likelihood
  kFull,    ///< .ot: "# Octomap OcTree file", a float log-odds and a child byte per node
};

/// Bounds for reading an OctoMap file.
struct OctomapImportOptions {
  /// Nodes (the header's `size`) a file may declare; over it: Error(kUnprocessable,
  /// "map_too_large"), before any node is built.
  uint64_t max_nodes = 20'000'000;
};

/// Default bound of ProjectToGrid's cells (width x height).
inline constexpr uint64_t kDefaultMaxGridCells = 64'000'000;

class OccupancyMap;
/// Replays records onto `map` in order — exactly map.Replay(r) for each — in two stages: a helper
/// thread resolves and ray-casts the next records (Prepare, on its own empty map of the same
/// options) while this one updates the tree (ApplyPrepared). `produce` runs on the helper and calls
/// `emit` for each record in order; emit throws what Prepare throws (and stops the producer once the
/// tree update failed). An exception from either side is rethrown here (the tree update's first);
/// the map then holds a prefix of the replay.
using EmitRecord = std::function<void(const RecordedScan&)>;
void ReplayInOrder(OccupancyMap& map, const std::function<void(const EmitRecord& emit)>& produce);
/// The same over a list; `check` runs before each record and may throw to stop (e.g. at shutdown).
void ReplayInOrder(OccupancyMap& map, const std::vector<RecordedScan>& scans,
                   const std::function<void()>& check = {});

/// Threads that cast one scan's rays (InsertPointCloud, Replay, Prepare), process-wide; 0 = the
/// machine's cores, at most 8 (the default). Scans of fewer than 4 096 end-point voxels use one.
void SetFusionThreads(size_t threads);
[[nodiscard]] size_t FusionThreads();

/// Not thread safe: one writer or any number of concurrent const readers, synchronised by the owner
/// (SharedMap). Copy is explicit (Clone) because a map can hold millions of nodes.
class OccupancyMap {
 public:
  struct Options {
    double resolution_m = 0.05;  ///< voxel edge length, in [0.001, 10]
    SensorModel sensor_model;
  };

  explicit OccupancyMap(const Options& options);
  ~OccupancyMap();
  OccupancyMap(OccupancyMap&&) noexcept;
  OccupancyMap& operator=(OccupancyMap&&) noexcept;
  OccupancyMap(const OccupancyMap&) = delete;
  OccupancyMap& operator=(const OccupancyMap&) = delete;

  /// Deep copy.
  [[nodiscard]] OccupancyMap Clone() const;

  [[nodiscard]] const Options& options() const { return options_; }

  /// Ray-casting insertion of one scan: free space along every ray, end points occupied. Gives
  /// exactly the tree of octomap's insertPointCloud(points, origin, max_range, lazy_eval=false,
  /// discretize=true). Points must be finite; max_range_m < 0 means unlimited. Returns what changed.
  /// If `record` is given it receives the scan as the map recorded it (see RecordedScan).
  /// `budget` bounds the work (see FusionBudget); a refused call changes nothing.
  ChangeSet InsertPointCloud(const Points3f& points_map, const Eigen::Vector3f& origin_map,
                             double max_range_m = -1.0, RecordedScan* record = nullptr,
                             const FusionBudget& budget = {});

  /// The record InsertPointCloud would produce, without inserting. Same validation.
  [[nodiscard]] RecordedScan Record(const Points3f& points_map, const Eigen::Vector3f& origin_map,
                                    double max_range_m = -1.0) const;

  /// Inserts a recorded scan again: the same update as the original InsertPointCloud, with the map's
  /// sensor model or the given weights. A relative record is fused at its node's pose (Resolve).
  ChangeSet Replay(const RecordedScan& scan, std::optional<UpdateWeights> weights = std::nullopt);

  /// Replay in two halves, so that the ray casting of the next record (const: it reads only the
  /// map's resolution and sensor model, so it may run on another thread, or on another map of the
  /// same options) overlaps the tree update of this one. ApplyPrepared(Prepare(s)) is Replay(s).
  struct PreparedUpdate {
    std::vector<uint64_t> codes;  ///< flagged voxel codes, sorted, one per voxel
    UpdateWeights weights;
  };
  [[nodiscard]] PreparedUpdate Prepare(const RecordedScan& scan, std::optional<UpdateWeights> weights = std::nullopt) const;
  ChangeSet ApplyPrepared(const PreparedUpdate& update);

  /// The map-frame form of a record: a relative one's end points at its node's pose, discretised as
  /// InsertPointCloud does; any other record as it is. Throws like Record (out_of_bounds).
  [[nodiscard]] RecordedScan Resolve(const RecordedScan& scan) const;

  /// Inserts several scans as one cloud, as when the accumulated cloud of a whole SLAM run is
  /// inserted at once: every voxel is updated at most once, occupied if any scan ends in it, else
  /// free if any ray crosses it.
  ChangeSet InsertAsOneCloud(const std::vector<RecordedScan>& scans,
                             std::optional<UpdateWeights> weights = std::nullopt);

  /// Adds occupied_log_odds once to every voxel containing a point of occupied_map, and free_log_odds
  /// once to every other voxel containing a point of free_map (clamped like any update). On an
  /// empty map this sets those voxels to exactly these values: a prior.
  ChangeSet UpdateVoxels(const Points3f& occupied_map, float occupied_log_odds, const Points3f& free_map,
                         float free_log_odds);

  /// Morton codes of the voxels containing the points (sorted, unique). Throws like InsertPointCloud.
  [[nodiscard]] std::vector<uint64_t> VoxelCodes(const Points3f& points_map) const;
  /// Centre of the full-depth voxel with this Morton code.
  [[nodiscard]] Eigen::Vector3f VoxelCentre(uint64_t morton) const;

  /// Applies a change set whose `before` states match this map. Inner nodes are recomputed.
  void Apply(const ChangeSet& changes);

  /// The change set from the empty map to this one (a snapshot).
  [[nodiscard]] ChangeSet Snapshot() const;

  /// The change set that turns this map into `other` (same resolution). Walks both trees.
  [[nodiscard]] ChangeSet DiffTo(const OccupancyMap& other) const;

  /// Reads a whole .bt or .ot file strictly (core/src/octomap_io.cpp): the header, every node to
  /// depth 16 at most, the node count the header declares, no trailing bytes; .ot log-odds must be
  /// finite and are clamped to this map's sensor model bounds. Throws Error(kInvalidArgument,
  /// "invalid_octomap" with the byte offset, or "resolution_mismatch") or Error(kUnprocessable,
  /// "map_too_large"). Returns the change set that replaces this map's content by the file's.
  [[nodiscard]] ChangeSet ChangesToReplaceWith(std::string_view file, OctomapFormat format,
                                               const OctomapImportOptions& options = {}) const;
  /// The same, reading the stream to its end first.
  [[nodiscard]] ChangeSet ChangesToReplaceWith(std::istream& in, bool binary_bt) const;

  // ---- queries (const, safe to run concurrently with other const calls) ----
  [[nodiscard]] PointResult QueryPoint(const Eigen::Vector3d& point_map) const;
  /// Batch form over xyz triples; out must hold n results.
  void QueryPoints(const float* xyz, size_t n, PointResult* out) const;
  [[nodiscard]] RayResult CastRay(const RayQuery& query, bool ignore_unknown) const;
  [[nodiscard]] SegmentResult QuerySegment(const Eigen::Vector3d& from_map,
                                           const Eigen::Vector3d& to_map) const;
  /// Leaves intersecting the box; stops after `limit` and returns false if more remained.
  bool LeavesInBox(const Box3d& box_map, std::optional<VoxelState> state, size_t limit,
                   std::vector<LeafInfo>& out) const;
  /// Projects voxels with z in [z_min, z_max] onto the xy plane: occupied if any occupied voxel in the
  /// column, free if any free and none occupied. Covers the map's known extent, whose cells are
  /// counted from the keys before anything is allocated: over `max_cells`, Error(kPayloadTooLarge,
  /// "grid_too_large") naming the limit. `percent`: each known cell holds the occupancy probability
  /// of its column's most occupied leaf in the slab, in percent (0..100, rounded; occupied where it is
  /// above the map's occupancy threshold), instead of 0 / 100.
  [[nodiscard]] Grid2d ProjectToGrid(double z_min_m, double z_max_m,
                                     uint64_t max_cells = kDefaultMaxGridCells, bool percent = false) const;

  [[nodiscard]] size_t NumLeaves() const;
  [[nodiscard]] size_t NumNodes() const;
  /// Bounds of the known space; nullopt when empty.
  [[nodiscard]] std::optional<Box3d> KnownBounds() const;
  [[nodiscard]] size_t MemoryUsageBytes() const;

  /// OctoMap's compact binary .bt (max-likelihood) and full .ot formats.
  void WriteBinary(std::ostream& out) const;
  void WriteFull(std::ostream& out) const;

  /// The underlying tree, for tests and tools that talk to liboctomap directly.
  [[nodiscard]] const octomap::OcTree& tree() const;

 private:
  class Tree;
  Options options_;
  std::unique_ptr<Tree> tree_;
};

}  // namespace mapfuse::core
