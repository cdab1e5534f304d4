// A frame recorded relative to the trajectory node it hangs from (docs/refusion.md), so that its
// map-frame end points can be recomputed for any later pose of that node: the end points in the
// sensor frame, thinned to one per `cell_m` cube and quantised to `quantum_m`, plus the sensor's
// mounting T_base_sensor. Fusion of a streamed frame always goes through PointsInMap of its record,
// at the pose it arrived with and at every corrected pose: a re-fusion is exactly a fresh fusion of
// the same records at the new poses.
#pragma once

#include <array>
#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

#include "mapfuse/core/geometry.h"
#include "mapfuse/core/pose.h"

namespace mapfuse::core {

struct RelativeScan {
  Pose3 T_base_sensor = Pose3::Identity();
  double max_range_m = -1.0;  ///< < 0: unlimited
  float quantum_m = 0.001f;   ///< end points are multiples of it, in the sensor frame
  /// End points in the sensor frame, in units of quantum_m; at most one per thinning cell (the
  /// cell of v is floor(v * (1 / cell_m)) per axis; the first point in sensor order stays), sorted
  /// by cell in z, y, x order.
  std::vector<std::array<int32_t, 3>> points;
};

struct RelativeScanOptions {
  /// Edge of the sensor-frame cube that keeps one end point (the first in sensor order); 0 keeps
  /// every distinct quantised point. Default in sessions: half the map resolution.
  double cell_m = 0.025;
  double quantum_m = 0.001;  ///< in [1e-4, 0.01]
};

/// Records points given in the sensor frame. Throws Error(kInvalidArgument, "invalid_points") for a
/// non-finite point, "out_of_bounds" for one beyond 2^31 quanta (~2 000 km at 1 mm).
[[nodiscard]] RelativeScan MakeRelativeScan(const Points3f& points_sensor, const Pose3& T_base_sensor,
                                            double max_range_m, const RelativeScanOptions& options);

/// The end points in the map frame for the node pose T_map_base (float, as fusion takes them).
[[nodiscard]] Points3f PointsInMap(const RelativeScan& scan, const Pose3& T_map_base);
/// The sensor origin in the map frame.
[[nodiscard]] Eigen::Vector3f OriginInMap(const RelativeScan& scan, const Pose3& T_map_base);

/// Stored form ("MFR1", core/src/relative_scan.cpp); exact: Decode(Encode(s)) equals s bit for bit. Decode throws Error(kInvalidArgument,
/// "invalid_measurement") on corrupt bytes (fuzzed by recorded_scan_fuzz).
[[nodiscard]] std::string EncodeRelativeScan(const RelativeScan& scan);
[[nodiscard]] RelativeScan DecodeRelativeScan(std::string_view bytes);
/// True if the bytes start with the relative form's magic.
[[nodiscard]] bool IsRelativeScan(std::string_view bytes);

}  // namespace mapfuse::core
