// A small reader of CARMEN laser logs (FLASER lines only) for the RBPF's tests and bench. The client's
// full reader is tools/src/carmen.cpp; this one stays in the test tree so core tests never link tools.
#pragma once

#include <filesystem>
#include <vector>

#include "mapfuse/core/sensor.h"
#include "mapfuse/rbpf/rbpf.h"

namespace mapfuse::testing {

/// One FLASER line: its ranges and the (corrected) pose the log gives.
struct CarmenScan {
  std::vector<float> ranges_m;
  rbpf::Pose2 pose;
};

/// The FLASER lines of a plain or gzip-compressed CARMEN log, at most `max_scans` (0 = all). Other lines
/// are skipped. Throws std::runtime_error when the file cannot be read or a FLASER line is malformed.
[[nodiscard]] std::vector<CarmenScan> ReadCarmenScans(const std::filesystem::path& path,
                                                      size_t max_scans = 0);

/// The geometry the corrected logs imply (data/carmen-corrected/SOURCE.md): 180 degrees from -90 degrees,
/// n-1 steps for an odd count; ranges >= 81.8 m are no return (the logs write ~81.9 for it).
[[nodiscard]] core::LaserScan CarmenLaserScan(const CarmenScan& scan);

/// The log's poses as a reference trajectory: id = index, stamp = index * 0.1 s (the logs' own stamps
/// are unusable in several files).
[[nodiscard]] std::vector<rbpf::TrajectoryPose> CarmenReference(const std::vector<CarmenScan>& scans);

}  // namespace mapfuse::testing
